"""Long fuzz runs of the file readers: mutate valid and broken files, feed them to a reader, count.

    python bench/fuzz_readers.py --reader bvh --minutes 10 [--seed 0] [--crashes DIR]
    python bench/fuzz_readers.py --reader all --minutes 2

Each reader runs in-process inside a child process (so a segfault or a hang is caught and the input that
caused it kept): inputs are the valid file of the format and the broken corpus of tests/data/make_broken.py,
mutated by `make_broken.mutate` (bit flips, byte changes, insertions, deletions, truncation, duplicated or
swapped runs, edge-case tokens) from a seeded `random.Random`. Inputs whose error message is new (its text
with numbers and quoted parts removed: a rough proxy for a new code path) join the pool, so mutations build
on them. An exception other than `MocapError` is a failure; a child killed by a signal is a crash; no
progress for 10 s is a hang. Failing inputs are saved under ``--crashes`` (default fuzz-crashes/READER/) with
the traceback. Prints one line per reader: executions, rate, failures, crashes, hangs, distinct messages.
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import os
import random
import re
import select
import shutil
import signal
import subprocess
import sys
import tempfile
import time
import traceback
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
HANG_SECONDS = 10.0


def _make_broken():
    if "make_broken" in sys.modules:
        return sys.modules["make_broken"]
    spec = importlib.util.spec_from_file_location("make_broken", ROOT / "tests" / "data" / "make_broken.py")
    mod = importlib.util.module_from_spec(spec)
    sys.modules["make_broken"] = mod
    spec.loader.exec_module(mod)
    return mod


_SHAPE = re.compile(r"'[^']*'|\"[^\"]*\"|\d+(?:\.\d+)?(?:e[-+]?\d+)?|fuzz\.\w+|/\S+")


def _shape(msg: str) -> str:
    return _SHAPE.sub("#", msg)[:160]


def worker(reader: str, seed: int, deadline: float, crash_dir: Path, current: Path) -> None:
    """The child: loop until ``deadline`` (time.time()), one JSON progress line per second on stdout."""
    from mocap.errors import MocapError

    mb = _make_broken()
    read = mb.READERS[reader]
    pool = [mb.valid_files()[reader]] + [c.data for c in mb.broken_cases() if c.fmt == reader and c.data]
    rng = random.Random(seed)
    execs = failures = 0
    shapes: set[str] = set()
    kinds: dict[str, int] = {}  # failure signature (exception type, innermost mocap frame) -> count
    last = time.time()
    scratch = Path(tempfile.mkdtemp(prefix=f"fuzz-{reader}-"))
    try:
        while time.time() < deadline:
            base = pool[0] if rng.random() < 0.3 else rng.choice(pool)
            data = mb.mutate(base, mb.random_ops(rng))
            current.write_bytes(data)
            try:
                read(data, scratch)
            except MocapError as e:
                msg = str(e)
                bad_msg = "\n" in msg or "\r" in msg or len(msg) > 600
                if bad_msg and reader in mb.ONE_LINE:
                    failures += 1
                    _save(crash_dir, f"message-{failures}", data, f"multi-line or long message:\n{msg!r}\n")
                s = _shape(msg)
                if s not in shapes:
                    shapes.add(s)
                    if len(pool) < 2000:
                        pool.append(data)
            except Exception as e:
                failures += 1
                sig = _signature(e)
                kinds[sig] = kinds.get(sig, 0) + 1
                if kinds[sig] <= 5:
                    _save(crash_dir, f"exception-{failures}", data, traceback.format_exc())
            execs += 1
            now = time.time()
            if now - last >= 1.0:
                print(json.dumps({"execs": execs, "failures": failures, "shapes": len(shapes)}), flush=True)
                last = now
    finally:
        shutil.rmtree(scratch, ignore_errors=True)
    print(json.dumps({"execs": execs, "failures": failures, "shapes": len(shapes), "kinds": kinds,
                      "done": True}), flush=True)


def _signature(e: BaseException) -> str:
    """'ExceptionType at file:line' of the innermost frame inside mocap/ (else the innermost)."""
    frames = traceback.extract_tb(e.__traceback__)
    ours = [f for f in frames if "/mocap/" in f.filename] or frames
    f = ours[-1] if ours else None
    where = f"{Path(f.filename).name}:{f.lineno}" if f else "?"
    return f"{type(e).__name__} at {where}"


def _save(crash_dir: Path, stem: str, data: bytes, text: str) -> None:
    crash_dir.mkdir(parents=True, exist_ok=True)
    (crash_dir / f"{stem}.bin").write_bytes(data)
    (crash_dir / f"{stem}.txt").write_text(text, encoding="utf-8")


def run_reader(reader: str, minutes: float, seed: int, crash_root: Path) -> dict:
    """Drive child workers for ``minutes``; restart after a crash or hang (with the next seed)."""
    crash_dir = crash_root / reader
    end = time.time() + 60.0 * minutes
    totals = {"reader": reader, "execs": 0, "failures": 0, "crashes": 0, "hangs": 0, "shapes": 0,
              "seconds": 0.0, "seed": seed, "kinds": {}}
    t0 = time.time()
    child_seed = seed
    work = Path(tempfile.mkdtemp(prefix="fuzz-work-"))
    try:
        while time.time() < end - 1.0:
            current = work / "current.bin"
            cmd = [sys.executable, __file__, "--worker", reader, "--seed", str(child_seed), "--deadline",
                   repr(end), "--crashes", str(crash_dir), "--current", str(current)]
            p = subprocess.Popen(cmd, stdout=subprocess.PIPE, text=True, cwd=ROOT)
            last = {"execs": 0, "failures": 0, "shapes": 0}
            seen = time.time()
            hung = False
            try:
                while True:
                    r, _, _ = select.select([p.stdout], [], [], 1.0)
                    if r:
                        line = p.stdout.readline()
                        if not line:
                            break
                        last = json.loads(line)
                        seen = time.time()
                    elif time.time() - seen > HANG_SECONDS + 2.0:
                        hung = True
                        p.kill()
                        break
            finally:
                if p.poll() is None and not hung:  # interrupted: take the worker down too
                    p.kill()
            rc = p.wait()
            for k, n in last.get("kinds", {}).items():
                totals["kinds"][k] = totals["kinds"].get(k, 0) + n
            for k in ("execs", "failures"):
                totals[k] += last[k]
            totals["shapes"] = max(totals["shapes"], last.get("shapes", 0))
            if hung or rc != 0:
                kind = "hang" if hung else f"signal{-rc}" if rc < 0 else f"exit{rc}"
                totals["hangs" if hung else "crashes"] += 1
                n = totals["hangs"] + totals["crashes"]
                if current.exists():
                    _save(crash_dir, f"{kind}-{n}", current.read_bytes(), f"child ended: {kind}\n")
                child_seed += 1000003
                continue
            break
    finally:
        shutil.rmtree(work, ignore_errors=True)
    totals["seconds"] = round(time.time() - t0, 1)
    return totals


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--reader", default="all", help="one of the readers, or 'all' (each for --minutes)")
    ap.add_argument("--minutes", type=float, default=10.0, help="per reader (default 10)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--crashes", default="fuzz-crashes", help="folder for failing inputs")
    ap.add_argument("--json", help="also append the result lines (JSON) to this file")
    ap.add_argument("--worker", help=argparse.SUPPRESS)
    ap.add_argument("--deadline", type=float, help=argparse.SUPPRESS)
    ap.add_argument("--current", help=argparse.SUPPRESS)
    a = ap.parse_args(argv)
    if a.worker:
        worker(a.worker, a.seed, a.deadline, Path(a.crashes), Path(a.current))
        return 0
    signal.signal(signal.SIGTERM, lambda *_: sys.exit(143))
    mb = _make_broken()
    readers = list(mb.READERS) if a.reader == "all" else a.reader.split(",")
    for r in readers:
        if r not in mb.READERS:
            ap.error(f"unknown reader {r!r}; expected one of {', '.join(mb.READERS)} or all")
    print(f"{'reader':<12} {'execs':>9} {'exec/s':>7} {'failures':>8} {'crashes':>7} {'hangs':>5} "
          f"{'messages':>8} {'seconds':>7}  (seed {a.seed}, pid {os.getpid()})", flush=True)
    bad = 0
    for r in readers:
        t = run_reader(r, a.minutes, a.seed, Path(a.crashes))
        rate = t["execs"] / t["seconds"] if t["seconds"] else 0.0
        print(f"{r:<12} {t['execs']:>9} {rate:>7.0f} {t['failures']:>8} {t['crashes']:>7} {t['hangs']:>5} "
              f"{t['shapes']:>8} {t['seconds']:>7}", flush=True)
        for k, n in sorted(t["kinds"].items(), key=lambda kv: -kv[1]):
            print(f"{'':<12} {n:>9} x {k}", flush=True)
        if a.json:
            with open(a.json, "a", encoding="utf-8") as f:
                f.write(json.dumps(t) + "\n")
        bad += t["failures"] + t["crashes"] + t["hangs"]
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())

"""Benchmark: `mocap batch` with 2 workers against the same sessions one by one (issue 8: at most 60 %).

Four synthetic sessions (walk, jumping-jacks, rom window and walk with another seed; 8 cameras, the truth
calibration, so every stage after calibrate runs: reconstruct, solve, export) are processed with
``run_batch(workers=1)`` and ``run_batch(workers=2)``, forced each time so nothing comes from the cache.

    python bench/bench_batch.py [--duration 4] [--repeats 2] [--out docs/benchmarks.md]
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "bench"))

from _report import machine, versions, write_section  # noqa: E402


def make_sessions(folder: Path, duration: float) -> list[Path]:
    from mocap.synth.session import SynthOptions, make_session

    out = []
    for i, motion in enumerate(("walk", "jumping-jacks", "walk", "jumping-jacks")):
        root = folder / f"s{i}-{motion}"
        make_session(root, SynthOptions(motion=motion, duration=duration, calibration=False, seed=i))
        with open(root / "session.toml", "a", encoding="utf-8") as f:
            f.write('\n[calibration]\nuse = "truth"\n')
        out.append(root)
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--duration", type=float, default=4.0, help="seconds per session (default 4)")
    ap.add_argument("--repeats", type=int, default=2)
    ap.add_argument("--out", default=str(ROOT / "docs" / "benchmarks.md"))
    args = ap.parse_args(argv)
    from mocap.pipeline.batch import run_batch

    with tempfile.TemporaryDirectory(prefix="bench_batch_") as tmp:
        sessions = make_sessions(Path(tmp), args.duration)
        run_batch(sessions, workers=2, force=True, progress=False, evaluate=False)  # warm the JAX cache
        times = {1: [], 2: []}
        for _ in range(args.repeats):
            for w in (1, 2):
                t0 = time.perf_counter()
                res = run_batch(sessions, workers=w, force=True, progress=False, evaluate=False)
                times[w].append(time.perf_counter() - t0)
                bad = [s for s in res["sessions"] if s.get("status") != "ok"]
                if bad:
                    raise SystemExit(f"a session failed: {bad[0]}")
    one, two = statistics.median(times[1]), statistics.median(times[2])
    load = os.getloadavg()[0]
    lines = [f"Machine: {machine()}; {versions('numpy', 'jax')}; load average at the end {load:.1f}.",
             f"4 synthetic sessions of {args.duration:g} s (8 cameras, truth calibration: reconstruct, "
             f"solve, export), forced; median of {args.repeats} runs each.", "",
             "| workers | seconds | ratio to one by one | bar |", "| --- | ---: | ---: | --- |",
             f"| 1 | {one:.1f} | 1.00 | |",
             f"| 2 | {two:.1f} | {two / one:.2f} | <= 0.60 |"]
    print("\n".join(lines))
    write_section(Path(args.out), "## Batch: 2 workers against one by one", lines)
    return 0


if __name__ == "__main__":
    sys.exit(main())

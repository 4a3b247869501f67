"""``mocap run``: the stages of a session in order, each skipped when its cached result is up to date.

The runner is generic over a table of `Stage` objects (the real one is `mocap.pipeline.stages`); each
stage says which settings it takes from ``session.toml``, which files it reads and which it writes under
``SESSION/output/``. A stage runs when its key (settings, input contents, code version; see
`mocap.pipeline.cache`) differs from the one recorded in the manifest, or when an output it recorded has
gone; otherwise it is "up to date". An output that was changed by hand since the run wrote it, or that
the runner did not write, is never overwritten without ``force``.

Progress goes to stderr, one line per stage (begun when it starts, ended when it ends). Every run
appends to its own log file ``SESSION/output/logs/run-YYYYMMDD-HHMMSS-PID.log``.
"""

from __future__ import annotations

import json
import logging
import os
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

from mocap.errors import MocapError, UsageError
from mocap.pipeline.cache import FileHasher, Manifest, code_version, stage_key
from mocap.pipeline.session import Session, load_session

__all__ = ["Stage", "StageContext", "run_session", "format_run", "OUTPUT_DIR"]

OUTPUT_DIR = "output"


@dataclass
class StageContext:
    """What a stage's ``run`` gets: the session, its checked settings, the output folder, a logger."""

    session: Session
    settings: dict
    out: Path
    log: logging.Logger
    options: object = None


@dataclass(frozen=True)
class Stage:
    """name; settings(session) -> JSON-able dict (checked; raises FormatError for unknown keys);
    inputs(session, settings) -> [(path, what it is)]; outputs(settings) -> paths relative to output/;
    run(ctx) -> (report dict, timings dict); code: source paths (``mocap/solve``) in the code version."""

    name: str
    settings: Callable[[Session], dict]
    inputs: Callable[[Session, dict], list[tuple[Path, str]]]
    outputs: Callable[[dict], list[str]]
    run: Callable[[StageContext], tuple[dict, dict]]
    code: tuple[str, ...] = ()
    options: Callable[[dict], object] | None = field(default=None)
    tables: tuple[str, ...] | None = None  # session.toml tables read by settings(): unchanged tables and code
    # reuse the settings checked by the last run (no import of the stage's package on an up-to-date rerun)


def _settings(st: Stage, session: Session, entry: dict | None, code: str) -> tuple[dict, str | None]:
    """(settings, raw) of a stage: the ones recorded by the last complete run when the tables it reads
    and its code are unchanged, else freshly checked."""
    raw = None
    if st.tables is not None:
        raw = json.dumps({t: session.data.get(t) for t in st.tables}, sort_keys=True, default=str)
        if entry and not entry.get("incomplete") and entry.get("raw") == raw and entry.get("code") == code \
                and "settings" in entry:
            return entry["settings"], raw
    return st.settings(session), raw


class _Lock:
    """An exclusive lock on the session's output folder, so two runs never write it at once."""

    def __init__(self, path: Path):
        self.path = path
        self.fd = None

    def __enter__(self):
        import fcntl

        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.fd = os.open(self.path, os.O_RDWR | os.O_CREAT, 0o666)
        try:
            fcntl.flock(self.fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            os.close(self.fd)
            raise MocapError(f"{self.path.parents[2]}: another 'mocap run' is working on this "
                             "session") from None
        return self

    def __exit__(self, *exc):
        import fcntl

        fcntl.flock(self.fd, fcntl.LOCK_UN)
        os.close(self.fd)


class _Progress:
    """stderr progress, one line per stage: begun when the stage starts ("[2/5] reconstruct ...") and
    ended when it ends (status, time, headline numbers), so a log shows what is running and never floods;
    on a terminal an up-to-date stage's line is rewritten in place. No thread: the stages fork worker
    processes, and a thread holding a lock at fork time would deadlock them.
    ``callback(event, stage, info)`` for other observers (``mocap batch``)."""

    def __init__(self, mode, n: int, callback=None):
        self.mode = mode
        self.tty = mode == "auto" and sys.stderr.isatty()
        self.n = n
        self.callback = callback
        self._started = False

    def start(self, i: int, stage: str) -> None:
        if self.callback:
            self.callback("start", stage, {"index": i, "of": self.n})
        if self.mode is not None:
            sys.stderr.write(f"[{i}/{self.n}] {stage} ...")
            sys.stderr.flush()
            self._started = True

    def end(self, i: int, stage: str, status: str, seconds: float, note: str = "") -> None:
        if self.callback:
            self.callback("end", stage, {"index": i, "of": self.n, "status": status, "seconds": seconds})
        started, self._started = self._started, False
        if self.mode is None:
            return
        tail = status + (f" in {seconds:.1f} s" if status == "done" else "") + (f" ({note})" if note else "")
        if started:
            sys.stderr.write(f" {tail}\n")
        else:
            sys.stderr.write(f"[{i}/{self.n}] {stage}: {tail}\n")
        sys.stderr.flush()


def _open_log(out: Path) -> tuple[logging.Logger, logging.Handler, Path]:
    logs = out / "logs"
    logs.mkdir(parents=True, exist_ok=True)
    base = f"run-{time.strftime('%Y%m%d-%H%M%S')}-{os.getpid()}"
    path = logs / f"{base}.log"
    k = 1
    while path.exists():  # two runs in the same second of one process
        k += 1
        path = logs / f"{base}-{k}.log"
    handler = logging.FileHandler(path, encoding="utf-8")
    handler.setFormatter(logging.Formatter("%(asctime)s %(levelname)s %(name)s: %(message)s"))
    log = logging.getLogger("mocap")  # the stages' own loggers (mocap.*) end up in the file too
    log.addHandler(handler)
    if log.level == logging.NOTSET or log.level > logging.INFO:
        log.setLevel(logging.INFO)
    return logging.getLogger("mocap.pipeline"), handler, path


_KEY_WORDS = ("rms", "error", "residual", "complete", "label", "ghost", "gap", "flagged", "per_s")


def _headline(report: dict, limit: int = 4) -> dict:
    """A few scalar numbers of a report for the run summary: accuracy-like keys (rms, error, ...) first,
    then the others, each group in the report's order."""
    nums = [(k, v) for k, v in (report or {}).items()
            if isinstance(v, int | float) and not isinstance(v, bool)
            and not (k.endswith("_s") and not k.endswith("per_s"))]
    first = [kv for kv in nums if any(w in kv[0] for w in _KEY_WORDS)]
    rest = [kv for kv in nums if kv not in first]
    return dict((first + rest)[:limit])


def _select(names: list[str], from_stage, to_stage) -> tuple[int, int]:
    for s in (from_stage, to_stage):
        if s is not None and s not in names:
            raise UsageError(f"unknown stage {s!r}; the stages are {', '.join(names)}")
    i0 = names.index(from_stage) if from_stage else 0
    i1 = names.index(to_stage) if to_stage else len(names) - 1
    if i0 > i1:
        raise UsageError(f"--from {from_stage} comes after --to {to_stage}")
    return i0, i1


def run_session(session_dir, *, from_stage: str | None = None, to_stage: str | None = None,
                force: bool = False, progress="auto", stages: list[Stage] | None = None,
                callback=None) -> dict:
    """Run the selected stages of the session in ``session_dir``; returns the run summary (JSON-able):
    {"session", "output", "log", "seconds", "stages": [{"name", "status", "seconds", "report",
    "headline"}]} with status "done", "up to date" or "not selected".

    progress: "auto" or "lines" (stderr, one line per stage) or None (silent)."""
    t_start = time.perf_counter()
    session = load_session(session_dir)
    if stages is None:
        from mocap.pipeline.stages import default_stages

        stages = default_stages()
    names = [s.name for s in stages]
    i0, i1 = _select(names, from_stage, to_stage)
    out = session.root / OUTPUT_DIR
    out.mkdir(exist_ok=True)
    with _Lock(out / ".cache" / "lock"):
        manifest = Manifest(out / ".cache" / "manifest.json")
        hasher = FileHasher(manifest.data.get("files"))
        log, handler, log_path = _open_log(out)
        prog = _Progress(progress, i1 - i0 + 1, callback)
        results = []
        try:
            log.info("mocap run %s: stages %s to %s%s", session.root, names[i0], names[i1],
                     " (force)" if force else "")
            # every selected stage's settings are checked before any stage runs
            checked = {st.name: _settings(st, session, manifest.stage(st.name), code_version(st.code))
                       for st in stages[i0:i1 + 1]}
            for k, st in enumerate(stages):
                if k < i0 or k > i1:
                    if k < i0:  # taken as they are: their outputs must exist
                        try:
                            settings, _ = _settings(st, session, manifest.stage(st.name),
                                                    code_version(st.code))
                        except MocapError:  # not checked here: only its outputs are used
                            settings = (manifest.stage(st.name) or {}).get("settings") or {}
                        for rel in st.outputs(settings):
                            if not (out / rel).exists():
                                raise MocapError(f"{out / rel}: missing; --from {names[i0]} uses the outputs "
                                                 f"of the {st.name} stage as they are (run it first)")
                    entry = manifest.stage(st.name) or {}
                    results.append({"name": st.name, "status": "not selected", "seconds": 0.0,
                                    "report": entry.get("report"),
                                    "headline": _headline(entry.get("report"))})
                    continue
                results.append(_run_stage(st, k - i0 + 1, session, out, manifest, hasher, force, log, prog,
                                          checked[st.name]))
                manifest.save({**manifest.data.get("files", {}), **hasher.used})
        except BaseException as e:
            log.error("run failed: %s", e)
            raise
        finally:
            files = dict(manifest.data.get("files") or {})
            files.update(hasher.used)
            manifest.save(files)
            log.info("run finished in %.2f s", time.perf_counter() - t_start)
            logging.getLogger("mocap").removeHandler(handler)
            handler.close()
    return {"session": str(session.root), "output": str(out), "log": str(log_path),
            "seconds": time.perf_counter() - t_start, "stages": results}


def _check_outputs(st: Stage, outs: list[str], out: Path, entry: dict | None, hasher: FileHasher,
                   force: bool) -> bool:
    """True when every output is there with the bytes the last run recorded. Raises when an output was
    changed by hand or not written by the runner (unless ``force``)."""
    recorded = (entry or {}).get("outputs") or {}
    owned = set(recorded) | set((entry or {}).get("owned") or [])
    same = entry is not None and not entry.get("incomplete")
    for rel in outs:
        p = out / rel
        if not p.exists():
            same = False
            continue
        if rel not in owned:
            if not force:
                raise MocapError(f"{p}: exists and was not written by 'mocap run'; use --force to replace "
                                 "it, or --from with a later stage to use it as it is")
            same = False
            continue
        if rel in recorded and hasher.file(p) != recorded[rel]:
            if not force and not entry.get("incomplete"):
                raise MocapError(f"{p}: changed since 'mocap run' wrote it; use --force to recompute it, or "
                                 f"--from with a later stage than {st.name} to keep it")
            same = False
        elif rel not in recorded:
            same = False
    return same


def _run_stage(st: Stage, i: int, session: Session, out: Path, manifest: Manifest, hasher: FileHasher,
               force: bool, log: logging.Logger, prog: _Progress, checked: tuple[dict, str | None]) -> dict:
    code = code_version(st.code)
    entry = manifest.stage(st.name)
    settings, raw = checked
    inputs = st.inputs(session, settings)
    hashes = {}
    for path, what in inputs:
        if not Path(path).exists():
            raise MocapError(f"{path}: missing; the {st.name} stage needs it ({what})")
        try:
            rel = Path(path).resolve().relative_to(session.root.resolve()).as_posix()
        except ValueError:
            rel = str(Path(path).resolve())
        hashes[rel] = hasher.path(Path(path))
    key = stage_key(st.name, settings, hashes, code)
    outs = st.outputs(settings)
    same = _check_outputs(st, outs, out, entry, hasher, force)
    if not force and same and entry.get("key") == key:
        log.info("%s: up to date (key %s)", st.name, key[:12])
        prog.end(i, st.name, "up to date", 0.0)
        return {"name": st.name, "status": "up to date", "seconds": 0.0, "report": entry.get("report"),
                "headline": _headline(entry.get("report"))}
    why = _why(entry, settings, hashes, code, same, force)
    # from here the outputs are this run's to (over)write, even if the stage fails half-way
    manifest.set_stage(st.name, {"key": key, "incomplete": True, "owned": outs})
    manifest.save()
    log.info("%s: running because %s (key %s; settings %s)", st.name, why, key[:12],
             json.dumps(settings, sort_keys=True))
    prog.start(i, st.name)
    t0 = time.perf_counter()
    options = st.options(settings) if st.options else None
    try:
        report, timings = st.run(StageContext(session, settings, out, log, options))
    except BaseException as e:
        prog.end(i, st.name, "failed", time.perf_counter() - t0, str(e)[:200])
        log.error("%s failed: %s", st.name, e)
        if isinstance(e, MocapError | KeyboardInterrupt):
            raise
        raise MocapError(f"{st.name} stage failed: {type(e).__name__}: {e}") from e
    seconds = time.perf_counter() - t0
    from mocap.io.atomic import write_bytes_atomic

    # plain JSON from here on (numpy scalars and arrays in a stage's report become numbers and lists)
    report = json.loads(json.dumps(report or {}, default=_json))
    timings = json.loads(json.dumps(timings or {}, default=_json))
    (out / "reports").mkdir(exist_ok=True)
    rep = {"stage": st.name, "seconds": seconds, "timings": timings or {}, "report": report or {},
           "settings": settings}
    write_bytes_atomic(out / "reports" / f"{st.name}.json", json.dumps(rep, indent=2, default=_json).encode())
    hashes_out = {}
    for rel in outs + [f"reports/{st.name}.json"]:
        if not (out / rel).exists():
            raise MocapError(f"{st.name} stage did not write {out / rel}")
        hashes_out[rel] = hasher.file(out / rel)
    manifest.set_stage(st.name, {"key": key, "outputs": hashes_out, "report": report or {}, "raw": raw,
                                 "inputs": hashes,
                                 "code": code, "settings": settings,
                                 "timings": timings or {}, "seconds": seconds,
                                 "finished": time.strftime("%Y-%m-%dT%H:%M:%S")})
    log.info("%s: done in %.2f s; report %s", st.name, seconds, json.dumps(report, default=_json)[:2000])
    head = _headline(report)
    prog.end(i, st.name, "done", seconds, ", ".join(f"{k} {_fmt(v)}" for k, v in head.items()))
    return {"name": st.name, "status": "done", "seconds": seconds, "report": report, "headline": head,
            "why": why}


def _why(entry: dict | None, settings: dict, hashes: dict, code: str, same: bool, force: bool) -> str:
    """Why a stage runs, for the log: forced, first run, or what changed since the last run."""
    if force:
        return "--force"
    if not entry or entry.get("incomplete"):
        return "it has not run to completion before"
    reasons = []
    if entry.get("settings") != settings:
        reasons.append("its settings changed")
    old = entry.get("inputs") or {}
    changed = sorted(k for k in set(old) | set(hashes) if old.get(k) != hashes.get(k))
    if changed:
        reasons.append("input " + ", ".join(changed[:5]) + (" ..." if len(changed) > 5 else "") + " changed")
    if entry.get("code") != code:
        reasons.append("its code changed")
    if not same:
        reasons.append("an output is missing")
    return " and ".join(reasons) or "its key changed"


def _json(v):
    try:
        import numpy as np

        if isinstance(v, np.generic):
            return v.item()
        if isinstance(v, np.ndarray):
            return v.tolist()
    except ImportError:  # pragma: no cover
        pass
    return str(v)


def _fmt(v) -> str:
    return f"{v:.4g}" if isinstance(v, float) else str(v)


def format_run(res: dict) -> str:
    """The run summary as text: one line per stage, then where the outputs and the log are."""
    lines = [f"{res['session']}: {res['seconds']:.1f} s"]
    for s in res["stages"]:
        head = ", ".join(f"{k} {_fmt(v)}" for k, v in (s.get("headline") or {}).items())
        t = f"{s['seconds']:.1f} s" if s["status"] == "done" else ""
        lines.append(f"  {s['name']:<12} {s['status']:<13} {t:>8}  {head}")
    lines.append(f"outputs in {res['output']}, log {res['log']}")
    return "\n".join(lines)

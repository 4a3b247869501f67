"""``mocap batch``: many sessions through `run_session`, in parallel processes or on a Dask cluster.

Each session runs in its own worker process (``concurrent.futures.ProcessPoolExecutor``, spawned, so a
worker starts clean of the parent's threads) or as a task on a ``dask.distributed`` cluster
(``scheduler=ADDRESS``; the optional ``distributed`` extra). A failing session is reported with its
one-line error and the others go on. Every session keeps its own run cache, so an interrupted batch run
again only does what is left. On a terminal the progress is a live bar (tqdm) with the stage each running
session is in; otherwise one line per stage and per finished session.
"""

from __future__ import annotations

import importlib
import os
import sys
import threading
import time
from pathlib import Path

__all__ = ["run_batch", "run_one", "format_batch"]

_METRICS = (("marker_rmse_mm", "3D RMSE mm", 3), ("completeness", "complete %", 100),
            ("label_accuracy", "labels %", 100), ("joint_position_mm", "joint mm", 3),
            ("joint_angle_rmse_deg", "angle deg", 3), ("marker_rms_mm", "solve RMS mm", 3))


def _stages(spec: str | None):
    """The stage table: None for the real one, or "module:function" returning one (tests)."""
    if spec is None:
        return None
    mod, _, fn = spec.partition(":")
    return getattr(importlib.import_module(mod), fn)()


def run_one(session: str, *, to_stage: str | None = None, force: bool = False, stages: str | None = None,
            queue=None, evaluate: bool = True) -> dict:
    """Run one session (in a worker); never raises: failures come back as status "failed" and the error."""
    from mocap.errors import MocapError
    from mocap.pipeline.runner import run_session

    t0 = time.perf_counter()
    name = Path(session).name or str(session)
    out = {"session": str(session), "name": name, "status": "ok", "seconds": 0.0, "error": None,
           "stages": {}, "metrics": {}}

    def callback(event, stage, info):
        if queue is not None:
            try:
                queue.put((str(session), event, stage, info))
            except Exception:  # a closed progress queue must not fail the run
                pass

    try:
        res = run_session(session, to_stage=to_stage, force=force, progress=None, stages=_stages(stages),
                          callback=callback)
        out["stages"] = {s["name"]: s["status"] for s in res["stages"]}
        out["log"] = res["log"]
        if evaluate:
            out["metrics"] = _metrics(Path(session))
    except (MocapError, Exception) as e:
        out["status"] = "failed"
        out["error"] = str(e) if isinstance(e, MocapError) else f"{type(e).__name__}: {e}"
    out["seconds"] = time.perf_counter() - t0
    return out


def _metrics(session: Path) -> dict:
    """The evaluation summary against the session's own truth (synthetic sessions), else {}."""
    try:
        from mocap.pipeline.evaluate import evaluate
        from mocap.pipeline.session import load_session

        s = load_session(session)
        if not s.table("truth"):
            return {}
        return evaluate(session / "output", session)["summary"]
    except Exception as e:  # metrics are a bonus: a failure to evaluate is not a failed session
        return {"error": f"{type(e).__name__}: {e}"}


class _Display:
    """Live progress: a tqdm bar of finished sessions with each running session's stage (terminal), or
    one line per event (not a terminal). Thread-safe: events come from the queue's listener thread."""

    def __init__(self, n: int, enabled: bool):
        self.enabled = enabled
        self.tty = enabled and sys.stderr.isatty()
        self.lock = threading.Lock()
        self.running: dict[str, str] = {}
        self.bar = None
        if self.tty:
            from tqdm import tqdm

            self.bar = tqdm(total=n, unit="session", file=sys.stderr, dynamic_ncols=True)

    def stage(self, session: str, event: str, stage: str, info: dict) -> None:
        if not self.enabled:
            return
        name = Path(session).name
        with self.lock:
            if self.tty:
                if event == "start":
                    self.running[name] = stage
                    self.bar.set_postfix_str(", ".join(f"{k}: {v}" for k, v in self.running.items()))
            elif event == "end":
                extra = f" in {info['seconds']:.1f} s" if info.get("status") == "done" else ""
                print(f"{name}: {stage} {info.get('status')}{extra}", file=sys.stderr, flush=True)

    def finished(self, r: dict) -> None:
        if not self.enabled:
            return
        with self.lock:
            self.running.pop(r["name"], None)
            line = f"{r['name']}: {r['status']} in {r['seconds']:.1f} s" + (f" ({r['error']})" if r["error"]
                                                                             else "")
            if self.tty:
                self.bar.write(line, file=sys.stderr)
                self.bar.update(1)
                self.bar.set_postfix_str(", ".join(f"{k}: {v}" for k, v in self.running.items()))
            else:
                print(line, file=sys.stderr, flush=True)

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()


def run_batch(sessions, *, workers: int = 2, scheduler: str | None = None, to_stage: str | None = None,
              force: bool = False, progress: bool = True, stages: str | None = None,
              evaluate: bool = True) -> dict:
    """Run every session; returns {"sessions": [per-session results in the given order], "seconds",
    "workers", "scheduler"}. ``stages``: "module:function" giving a stage table (tests), None for the real
    stages."""
    from mocap.errors import UsageError

    sessions = [str(s) for s in sessions]
    if not sessions:
        raise UsageError("no sessions given")
    if len(set(map(lambda s: str(Path(s).resolve()), sessions))) != len(sessions):
        raise UsageError("a session is named twice")
    if workers < 1:
        raise UsageError(f"workers must be at least 1, not {workers}")
    t0 = time.perf_counter()
    display = _Display(len(sessions), progress)
    kw = {"to_stage": to_stage, "force": force, "stages": stages, "evaluate": evaluate}
    try:
        if scheduler:
            results = _dask(sessions, scheduler, kw, display)
        else:
            results = _local(sessions, workers, kw, display)
    finally:
        display.close()
    return {"sessions": [results[s] for s in sessions], "seconds": time.perf_counter() - t0,
            "workers": workers, "scheduler": scheduler}


def _local(sessions, workers, kw, display) -> dict:
    import multiprocessing as mp
    from concurrent.futures import ProcessPoolExecutor, as_completed

    ctx = mp.get_context("spawn")
    manager = ctx.Manager()
    queue = manager.Queue()

    def listen():
        while True:
            item = queue.get()
            if item is None:
                return
            display.stage(*item)

    listener = threading.Thread(target=listen, daemon=True)
    listener.start()
    results = {}
    # a fresh process per session: a stage that forks (calibration's detection) must not fork a process
    # whose OpenCV or BLAS threads ran an earlier session (a lock held at fork time never comes free)
    n_proc = min(workers, len(sessions))
    saved_env = _share_cores(n_proc)
    pool = ProcessPoolExecutor(max_workers=n_proc, mp_context=ctx, max_tasks_per_child=1)
    try:
        futures = {pool.submit(run_one, s, queue=queue, **kw): s for s in sessions}
        for fut in as_completed(futures):
            s = futures[fut]
            try:
                r = fut.result()
            except Exception as e:  # the worker process itself died (killed, out of memory)
                r = {"session": s, "name": Path(s).name, "status": "failed", "seconds": 0.0,
                     "error": f"worker process failed: {type(e).__name__}: {e}", "stages": {}, "metrics": {}}
            results[s] = r
            display.finished(r)
    except BaseException:
        pool.shutdown(wait=False, cancel_futures=True)
        raise
    else:
        pool.shutdown(wait=True)
    finally:
        queue.put(None)
        listener.join(timeout=5)
        manager.shutdown()
        os.environ.clear()
        os.environ.update(saved_env)
    return results


_THREAD_VARS = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "OPENCV_FOR_THREADS_NUM")


def _share_cores(n_proc: int) -> dict:
    """Give each of ``n_proc`` worker processes its share of the cores (the environment they are spawned
    with): numpy's BLAS, OpenCV and XLA otherwise each start a thread per core in every worker, and the
    oversubscribed workers slow each other down. Variables the user set are kept. Returns the old
    environment, to restore."""
    saved = dict(os.environ)
    if n_proc <= 1:
        return saved
    share = max(1, (os.cpu_count() or 1) // n_proc)
    for var in _THREAD_VARS:
        os.environ.setdefault(var, str(share))
    if share == 1 and "xla_cpu_multi_thread_eigen" not in os.environ.get("XLA_FLAGS", ""):
        flags = " --xla_cpu_multi_thread_eigen=false"
        os.environ["XLA_FLAGS"] = (os.environ.get("XLA_FLAGS", "") + flags).strip()
    return saved


def _dask(sessions, address, kw, display) -> dict:
    from mocap.errors import MocapError

    try:
        from dask.distributed import Client, as_completed
    except ImportError:
        raise MocapError("--scheduler needs Dask: pip install 'mocap-pipeline[distributed]' "
                         "(dask[distributed])") from None
    try:
        client = Client(address, timeout="10s")
    except OSError as e:
        raise MocapError(f"cannot reach the Dask scheduler at {address}: {e}") from None
    results = {}
    try:
        futures = {client.submit(run_one, s, pure=False, **kw): s for s in sessions}
        rev = {f.key: s for f, s in futures.items()}
        for fut in as_completed(list(futures)):
            s = rev[fut.key]
            try:
                r = fut.result()
            except Exception as e:
                r = {"session": s, "name": Path(s).name, "status": "failed", "seconds": 0.0,
                     "error": f"dask task failed: {type(e).__name__}: {e}", "stages": {}, "metrics": {}}
            results[s] = r
            display.finished(r)
    finally:
        client.close()
    return results


def format_batch(res: dict) -> str:
    """The summary table: one row per session (status, time, stages run, key metrics), then the errors."""
    cols = [m for m in _METRICS if any(r["metrics"].get(m[0]) is not None for r in res["sessions"])]
    width = max(7, *(len(r["name"]) for r in res["sessions"]))
    head = f"{'session':<{width}}  {'status':<6} {'time s':>7}  {'stages run':<10}" + "".join(
        f"  {label:>12}" for _, label, _ in cols)
    lines = [head, "-" * len(head)]
    for r in res["sessions"]:
        ran = sum(1 for v in r["stages"].values() if v == "done")
        row = f"{r['name']:<{width}}  {r['status']:<6} {r['seconds']:>7.1f}  {ran:<10}"
        for key, _, scale in cols:
            v = r["metrics"].get(key)
            if v is None:
                row += f"  {'-':>12}"
            elif scale == 100:
                row += f"  {100 * v:>12.2f}"
            else:
                row += f"  {v:>12.{scale}f}"
        lines.append(row)
    failed = [r for r in res["sessions"] if r["status"] != "ok"]
    ok = len(res["sessions"]) - len(failed)
    where = f"scheduler {res['scheduler']}" if res.get("scheduler") else f"{res['workers']} workers"
    lines.append(f"{ok} of {len(res['sessions'])} sessions ok in {res['seconds']:.1f} s ({where})")
    for r in failed:
        lines.append(f"failed: {r['session']}: {r['error']}")
    return "\n".join(lines)

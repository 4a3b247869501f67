"""`mocap batch`: sessions in parallel processes and on a Dask LocalCluster, a failing session reported
while the others finish, resumption from the run cache. The stages are small fakes (sleep, write)."""

from __future__ import annotations

import json
import time
from pathlib import Path

import pytest

from mocap.pipeline.batch import format_batch, run_batch
from mocap.pipeline.runner import Stage
from mocap.pipeline.session import check_keys

SPEC = "test_pipeline_batch:batch_stages"


def _work(ctx):
    """Sleep [solve] sleep seconds, record when; fail when [solve] fail = true."""
    st = ctx.settings
    t0 = time.time()
    time.sleep(float(st.get("sleep", 0.0)))
    if st.get("fail"):
        raise RuntimeError("this take is broken")
    (ctx.out / "work.json").write_text(json.dumps({"start": t0, "end": time.time()}))
    return {"slept": float(st.get("sleep", 0.0))}, {}


def _settings(s):
    check_keys(s, "solve", s.table("solve"), ("sleep", "fail"))
    return dict(s.table("solve"))


def batch_stages():
    return [Stage("work", _settings, lambda s, st: [], lambda st: ["work.json"], _work),
            Stage("done", lambda s: {}, lambda s, st: [(s.root / "output" / "work.json", "work")],
                  lambda st: ["done.txt"],
                  lambda ctx: ((ctx.out / "done.txt").write_text("ok") and {}, {}))]


def _sessions(tmp_path: Path, n: int, sleep: float, fail: int | None = None) -> list[Path]:
    out = []
    for i in range(n):
        root = tmp_path / f"take{i}"
        root.mkdir()
        bad = "\nfail = true" if i == fail else ""
        (root / "session.toml").write_text(f"[session]\nname = \"take{i}\"\n\n[solve]\n"
                                           f"sleep = {sleep}{bad}\n")
        out.append(root)
    return out


def _intervals(sessions):
    return [json.loads((s / "output" / "work.json").read_text()) for s in sessions]


def test_parallel_processes_failure_and_resume(tmp_path, capsys):
    sessions = _sessions(tmp_path, 4, 1.0, fail=2)
    res = run_batch(sessions, workers=2, stages=SPEC, progress=True)
    status = [r["status"] for r in res["sessions"]]
    assert status == ["ok", "ok", "failed", "ok"]
    assert "work stage failed: RuntimeError: this take is broken" in res["sessions"][2]["error"]
    ok = [s for i, s in enumerate(sessions) if i != 2]
    assert all((s / "output" / "done.txt").read_text() == "ok" for s in ok)
    iv = sorted(_intervals(ok), key=lambda d: d["start"])
    # two workers: some sessions' work overlapped in time
    assert any(iv[k + 1]["start"] < iv[k]["end"] for k in range(len(iv) - 1))
    err = capsys.readouterr().err
    assert "take2: failed" in err and "take0: work done" in err  # one line per stage, not a terminal
    text = format_batch(res)
    assert "3 of 4 sessions ok" in text and "failed: " in text and "this take is broken" in text
    # resumed: the done sessions are up to date, the fixed one runs
    (sessions[2] / "session.toml").write_text("[session]\nname = \"take2\"\n\n[solve]\nsleep = 0.0\n")
    res = run_batch(sessions, workers=2, stages=SPEC, progress=False)
    assert [r["status"] for r in res["sessions"]] == ["ok"] * 4
    assert [r["stages"]["work"] for r in res["sessions"]] == ["up to date", "up to date", "done",
                                                             "up to date"]


def test_cli_exit_code_and_errors(tmp_path, monkeypatch, capsys):
    from cli.main import main
    from mocap.pipeline import batch

    sessions = _sessions(tmp_path, 2, 0.0, fail=1)
    real = batch.run_batch
    monkeypatch.setattr(batch, "run_batch", lambda *a, **k: real(*a, **{**k, "stages": SPEC}))
    assert main(["batch", *map(str, sessions), "--workers", "1", "--quiet"]) == 1
    out = capsys.readouterr().out
    assert "1 of 2 sessions ok" in out
    assert main(["batch", str(sessions[0]), "--workers", "0"]) == 2
    assert main(["batch", str(sessions[0]), str(sessions[0])]) == 2
    assert "named twice" in capsys.readouterr().err


def test_dask_local_cluster(tmp_path):
    distributed = pytest.importorskip("dask.distributed")
    sessions = _sessions(tmp_path, 3, 0.5, fail=0)
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                                  dashboard_address=None) as cluster:
        res = run_batch(sessions, scheduler=cluster.scheduler_address, stages=SPEC, progress=False)
    assert [r["status"] for r in res["sessions"]] == ["failed", "ok", "ok"]
    assert "this take is broken" in res["sessions"][0]["error"]
    assert all((s / "output" / "done.txt").is_file() for s in sessions[1:])
    assert "scheduler tcp://" in format_batch(res)


def test_dask_missing_or_unreachable(tmp_path, monkeypatch):
    import builtins

    from mocap.errors import MocapError

    sessions = _sessions(tmp_path, 1, 0.0)
    real_import = builtins.__import__

    def no_dask(name, *a, **k):
        if name.startswith("dask"):
            raise ImportError("No module named 'dask'")
        return real_import(name, *a, **k)

    monkeypatch.setattr(builtins, "__import__", no_dask)
    with pytest.raises(MocapError, match=r"--scheduler needs Dask: pip install 'mocap-pipeline\[distrib"):
        run_batch(sessions, scheduler="tcp://127.0.0.1:1", stages=SPEC, progress=False)

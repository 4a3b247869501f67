"""Regression: a synthetic `walk` session end to end (`mocap run` + `mocap eval`), judged by the
stage issues' bars with margin (`mocap.pipeline.regression`); the full-length take with `-m slow`."""

from __future__ import annotations

import pytest

from mocap.pipeline.regression import CASES, SLOW_CASES, missing_stages, run_case


def _need(*stages):
    missing = missing_stages(*stages)
    if missing:
        pytest.xfail("stage not available yet: " + "; ".join(missing))


def test_walk(tmp_path):
    _need()
    r = run_case(CASES["walk"], tmp_path / "walk")
    assert not r["failures"], f"walk misses its bars: {r['failures']}; summary {r['summary']}"
    # issue 8's bar: a second run of an unchanged session reruns nothing (measured: 0.6-0.8 s on the
    # loaded 2-core machine from the command line)
    from mocap.pipeline.runner import run_session

    res = run_session(tmp_path / "walk", progress=None)
    assert [s["status"] for s in res["stages"]] == ["up to date"] * 5


@pytest.mark.slow
def test_walk_full(tmp_path):
    _need("calibrate", "reconstruct", "solve")  # calibrated from rendered board images and a wand
    r = run_case(SLOW_CASES["walk-full"], tmp_path / "walk")
    assert not r["failures"], f"walk (full) misses its bars: {r['failures']}; summary {r['summary']}"


# solve settings are runtime arguments of the compiled solver, so the changed setting compiles nothing new
def test_rerun_is_cached_and_one_setting_reruns_only_what_follows(tmp_path):
    """Issue 8's bars: an unchanged session reruns nothing; one [solve] setting reruns solve, edit, export."""
    import time

    from mocap.pipeline.regression import Case
    from mocap.pipeline.runner import run_session

    _need()
    folder = tmp_path / "short"
    run_case(Case("short", "walk", 1.0, (), cameras=6, resolution=(1024, 544), seed=4), folder)
    t0 = time.perf_counter()
    res = run_session(folder, progress=None)
    took = time.perf_counter() - t0
    assert [s["status"] for s in res["stages"]] == ["up to date"] * 5, took
    with open(folder / "session.toml", "a", encoding="utf-8") as f:
        f.write("\n[solve]\nrest_prior = 0.002\n")
    res = run_session(folder, progress=None)
    # (a solve setting that changes the motion: edit and export follow; one that did not would stop there)
    assert [s["status"] for s in res["stages"]] == ["up to date", "up to date", "done", "done", "done"]
    assert res["stages"][2]["why"] == "its settings changed"

"""Regression: a synthetic `rom` session end to end (`mocap run` + `mocap eval`), judged by the
stage issues' bars with margin (`mocap.pipeline.regression`); the full-length take with `-m slow`."""

from __future__ import annotations

import pytest

from mocap.pipeline.regression import CASES, SLOW_CASES, missing_stages, run_case


def _need(*stages):
    missing = missing_stages(*stages)
    if missing:
        pytest.xfail("stage not available yet: " + "; ".join(missing))


# The default case is 3 s of the 40 s routine at its own pace (`Case.window`): the whole routine squeezed
# into 1 s moved markers at up to 132 m/s (1.1 m between frames), which no tracker links.
def test_rom(tmp_path):
    _need()
    r = run_case(CASES["rom"], tmp_path / "rom")
    assert not r["failures"], f"rom misses its bars: {r['failures']}; summary {r['summary']}"


@pytest.mark.slow
def test_rom_full(tmp_path):
    _need()
    r = run_case(SLOW_CASES["rom-full"], tmp_path / "rom")
    assert not r["failures"], f"rom (full) misses its bars: {r['failures']}; summary {r['summary']}"

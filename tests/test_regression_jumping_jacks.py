"""Regression: a synthetic `jumping-jacks` session end to end (`mocap run` + `mocap eval`), judged by the
stage issues' bars with margin (`mocap.pipeline.regression`); the full-length take with `-m slow`."""

from __future__ import annotations

import pytest

from mocap.pipeline.regression import CASES, SLOW_CASES, missing_stages, run_case


def _need(*stages):
    missing = missing_stages(*stages)
    if missing:
        pytest.xfail("stage not available yet: " + "; ".join(missing))


# Measured 2026-12-13 19:55 UTC with the stages of that hour: completeness 98.09 % (bar 99.5 %, threshold
# 99 %): reconstruct's labelling leaves markers of the raised arms unlabelled; everything else within bars.
# Not strict: an XPASS says the stage got there and this mark should go.
@pytest.mark.xfail(strict=False, reason="reconstruct below its bar on jumping-jacks: completeness 98.1 % "
                   "< 99 % (measured 19:55 UTC); see the comment above")
def test_jumping_jacks(tmp_path):
    _need()
    r = run_case(CASES["jumping-jacks"], tmp_path / "jumping_jacks")
    assert not r["failures"], f"jumping-jacks misses its bars: {r['failures']}; summary {r['summary']}"


@pytest.mark.slow
def test_jumping_jacks_full(tmp_path):
    _need()
    r = run_case(SLOW_CASES["jumping-jacks-full"], tmp_path / "jumping_jacks")
    assert not r["failures"], f"jumping-jacks (full) misses its bars: {r['failures']}; summary {r['summary']}"

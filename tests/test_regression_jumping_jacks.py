"""Regression: a synthetic `jumping-jacks` session end to end (`mocap run` + `mocap eval`), judged by the
stage issues' bars with margin (`mocap.pipeline.regression`); the full-length take with `-m slow`."""

from __future__ import annotations

import pytest

from mocap.pipeline.regression import CASES, SLOW_CASES, missing_stages, run_case


def _need(*stages):
    missing = missing_stages(*stages)
    if missing:
        pytest.xfail("stage not available yet: " + "; ".join(missing))


# Was an xfail (completeness 98.09 % at 19:55 UTC; labels were all right, the samples missing were in no
# trajectory): LBHD was reconstructed twice at frame 63 and the tracker lost it for the rest of the take
# (58 frames), and RUPA / RELB, seen by two cameras only, lost 17 / 15 frames to a stray blob on their
# epipolar lines. Fixed in tracking and in the two-camera pairing; measured 20:14 UTC: completeness 100 %,
# labels 100 %, ghosts 0, marker RMSE 0.62 mm, joint position 0.37 mm, joint angle RMSE 0.55 deg.
def test_jumping_jacks(tmp_path):
    _need()
    r = run_case(CASES["jumping-jacks"], tmp_path / "jumping_jacks")
    assert not r["failures"], f"jumping-jacks misses its bars: {r['failures']}; summary {r['summary']}"


@pytest.mark.slow
def test_jumping_jacks_full(tmp_path):
    _need()
    r = run_case(SLOW_CASES["jumping-jacks-full"], tmp_path / "jumping_jacks")
    assert not r["failures"], f"jumping-jacks (full) misses its bars: {r['failures']}; summary {r['summary']}"

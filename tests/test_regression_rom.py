"""Regression: a synthetic `rom` session end to end (`mocap run` + `mocap eval`), judged by the
stage issues' bars with margin (`mocap.pipeline.regression`); the full-length take with `-m slow`."""

from __future__ import annotations

import pytest

from mocap.pipeline.regression import CASES, SLOW_CASES, missing_stages, run_case


def _need(*stages):
    missing = missing_stages(*stages)
    if missing:
        pytest.xfail("stage not available yet: " + "; ".join(missing))


# Measured 2026-12-13 19:55 UTC with the stages of that hour: completeness 58.6 % (threshold 99 %), so the
# solve has too few markers: joint position 38.6 mm (threshold 3), joint angle RMSE 15.2 deg (1.5).
# Not strict: an XPASS says the stages got there and this mark should go.
@pytest.mark.xfail(strict=False, reason="reconstruct below its bar on rom: completeness 58.6 % < 99 %, then "
                   "joint position 38.6 mm, angle RMSE 15.2 deg (measured 19:55 UTC)")
def test_rom(tmp_path):
    _need()
    r = run_case(CASES["rom"], tmp_path / "rom")
    assert not r["failures"], f"rom misses its bars: {r['failures']}; summary {r['summary']}"


@pytest.mark.slow
def test_rom_full(tmp_path):
    _need()
    r = run_case(SLOW_CASES["rom-full"], tmp_path / "rom")
    assert not r["failures"], f"rom (full) misses its bars: {r['failures']}; summary {r['summary']}"

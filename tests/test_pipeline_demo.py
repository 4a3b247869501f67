"""`mocap demo`: the whole pipeline on a fresh synthetic session, its accuracy table and its outputs."""

from __future__ import annotations

import pytest

from cli.main import main
from mocap.pipeline import demo
from mocap.pipeline.regression import missing_stages


def test_accuracy_table_marks_the_bars():
    text = demo._table({"marker_rmse_mm": 0.3, "completeness": 0.99, "joint_angle_rmse_deg": 0.5,
                        "centre_mm_max": None})
    lines = text.splitlines()
    assert "3D marker RMSE" in lines[1] and "0.300 mm" in lines[1] and "<= 0.5  ok" in lines[1]
    assert "99.000 %" in lines[2] and ">= 99.5  MISSED" in lines[2]
    assert "camera centre" not in text  # not evaluated: not shown
    assert "after similarity" not in text
    both = demo._table({"centre_mm_max": 50.0, "aligned_centre_mm_max": 1.0, "aligned_marker_rmse_mm": 0.4})
    assert "after similarity: 3D marker RMSE" in both and "MISSED" in both  # the world frame is 50 mm off


def test_demo_small(tmp_path, capsys, monkeypatch):
    missing = missing_stages()
    if missing:
        pytest.xfail("stage not available yet: " + "; ".join(missing))
    out = tmp_path / "demo"
    small = {"duration": 1.0, "cameras": 5, "resolution": (800, 600), "calibration": False}
    assert demo.run_demo(out, overrides=small, report=False) == 0  # (the report has its own tests)
    text = capsys.readouterr().out
    assert "accuracy against the ground truth" in text and "joint position error, mean" in text
    assert f"motion (BVH): {out / 'output' / 'motion.bvh'}" in text and "report (HTML)" not in text
    assert (out / "output" / "motion.bvh").is_file()
    assert main(["demo", str(out)]) == 1  # kept unless --force
    assert "already exists" in capsys.readouterr().err


@pytest.mark.slow
def test_demo_command(tmp_path):
    """The README's first command, as a user runs it (calibration from images included)."""
    missing = missing_stages("calibrate", "reconstruct", "solve")
    if missing:
        pytest.xfail("stage not available yet: " + "; ".join(missing))
    import subprocess
    import sys
    from pathlib import Path

    # in its own process, as a user runs it (calibration forks workers: not from pytest's, where JAX runs)
    r = subprocess.run([sys.executable, "-m", "cli.main", "demo", str(tmp_path / "d")], capture_output=True,
                       text=True, cwd=Path(__file__).resolve().parents[1])
    assert r.returncode == 0, r.stderr
    assert "accuracy against the ground truth" in r.stdout and "report (HTML)" in r.stdout
    assert "MISSED" not in r.stdout, r.stdout

"""``mocap solve`` end to end: TRC in mm + BVH in cm, BVH out, report, angle CSV, bad input."""

from __future__ import annotations

import json

import numpy as np
import pytest

from cli.main import main
from mocap.synth.markers import marker_trajectories
from mocap.synth.motions import make_motion
from mocap.synth.subject import DATA_DIR, subject_markerset


@pytest.fixture(scope="module")
def take(tmp_path_factory):
    from mocap.io.trc import write_trc
    from mocap.markerset import Markers

    d = tmp_path_factory.mktemp("solve")
    motion = make_motion("walk", duration=0.5)
    tr = marker_trajectories(motion, subject_markerset())
    rng = np.random.default_rng(0)
    pos = tr.positions + rng.normal(0, 0.001, tr.positions.shape)
    pos[10:14, 3] = np.nan
    names = tr.names + ("STRAY",)
    pos = np.concatenate([pos, pos[:, :1] + 0.2], axis=1)
    write_trc(d / "walk.trc", Markers(names, pos, tr.rate), units="mm")
    return d, motion


def run(args, capsys):
    code = main(args)
    out = capsys.readouterr()
    return code, out.out, out.err


def test_solve_writes_bvh_and_says_the_units(take, capsys):
    from mocap.io.bvh import read_bvh

    d, motion = take
    out = d / "walk.bvh"
    code, stdout, err = run(["solve", str(d / "walk.trc"), "--skeleton", str(DATA_DIR / "skeleton.bvh"),
                             "--markerset", str(DATA_DIR / "markerset.toml"), "-o", str(out),
                             "--angles-csv", str(d / "angles.csv")], capsys)
    assert code == 0, err
    assert "in mm (file header), converted to metres" in err and "in cm (--bvh-units)" in err
    assert "STRAY" in err and "ignored" in err
    assert "solved 61 frames" in stdout
    solved = read_bvh(out)
    assert solved.n_frames == motion.n_frames
    assert solved.skeleton.channels == motion.skeleton.channels  # the skeleton's channel layout
    err_m = np.linalg.norm(solved.world_positions() - motion.world_positions(), axis=-1)
    assert err_m.mean() < 2e-3
    header = (d / "angles.csv").read_text().splitlines()[0].split(",")
    assert header[:3] == ["frame", "time_s", "Hips.Xposition"] and "LeftLeg.Xrotation" in header
    rows = np.loadtxt(d / "angles.csv", delimiter=",", skiprows=1)
    assert rows.shape == (motion.n_frames, 2 + motion.skeleton.n_channels)


def test_json_report_and_existing_output(take, capsys):
    d, _ = take
    args = ["solve", str(d / "walk.trc"), "--skeleton", str(DATA_DIR / "skeleton.bvh"), "--markerset",
            str(DATA_DIR / "markerset.toml"), "-o", str(d / "j.bvh"), "--json"]
    code, stdout, err = run(args, capsys)
    assert code == 0, err
    rep = json.loads(stdout)
    assert rep["units"]["markers_file"] == "mm" and rep["units"]["skeleton_file"] == "cm"
    assert rep["ignored_markers"] == ["STRAY"] and rep["frames"] == 61
    assert {"marker_rms_m", "per_frame", "per_marker", "frames_flagged", "iterations", "compile_s",
            "solve_s"} <= set(rep)
    code, _, err = run(args, capsys)  # the output exists now: kept without --force
    assert code == 1 and "exists" in err
    code, _, err = run(args + ["--force"], capsys)
    assert code == 0


def test_bad_input(take, capsys, tmp_path):
    from mocap.io.markerset_toml import write_markerset
    from mocap.markerset import MarkerSet

    d, _ = take
    ms = subject_markerset()
    bad = MarkerSet(ms.names, ms.joints[:-1] + ("LeftPinky",), ms.offsets, ms.weights, ms.name)
    write_markerset(bad, tmp_path / "bad.toml")
    base = ["solve", str(d / "walk.trc"), "--skeleton", str(DATA_DIR / "skeleton.bvh"), "-o",
            str(tmp_path / "o.bvh")]
    code, _, err = run(base + ["--markerset", str(tmp_path / "bad.toml")], capsys)
    assert code == 1 and "LeftPinky" in err and "Traceback" not in err
    # A skeleton read in the wrong units (mm instead of cm): said, not silently mixed.
    code, _, err = run(base + ["--markerset", str(DATA_DIR / "markerset.toml"), "--bvh-units", "mm"], capsys)
    assert code == 1 and "units" in err
    code, _, err = run(base + ["--markerset", str(DATA_DIR / "markerset.toml"), "--static",
                               str(d / "walk.trc")], capsys)
    assert code == 2 and "--fit-skeleton" in err
    code, _, err = run(["solve", str(tmp_path / "x.txt"), "--skeleton", "s.bvh", "--markerset", "m.toml",
                        "-o", str(tmp_path / "o.bvh")], capsys)
    assert code == 2 and ".trc or .c3d" in err


@pytest.mark.slow
def test_fit_skeleton_writes_the_calibrated_files(take, capsys):
    from mocap.io.bvh import read_bvh
    from mocap.io.markerset_toml import read_markerset

    d, motion = take
    out = d / "fit.bvh"
    code, _, err = run(["solve", str(d / "walk.trc"), "--skeleton", str(DATA_DIR / "skeleton.bvh"),
                        "--markerset", str(DATA_DIR / "markerset.toml"), "-o", str(out), "--fit-skeleton"],
                       capsys)
    assert code == 0, err
    sk = read_bvh(d / "fit.skeleton.bvh").skeleton
    assert sk.names == motion.skeleton.names
    assert len(read_markerset(d / "fit.markerset.toml")) == 39
    assert read_bvh(out).n_frames == motion.n_frames

"""``mocap reconstruct`` on the command line: files, sessions, --images, --json, errors and exit codes."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest

from cli.main import main
from mocap.io.trc import read_trc
from mocap.synth.session import SynthOptions, make_session


@pytest.fixture(scope="module")
def session(tmp_path_factory):
    root = tmp_path_factory.mktemp("cli") / "take"
    make_session(root, SynthOptions(duration=0.5, calibration=False, seed=3, images=True, image_frames=3,
                                    resolution=(1024, 544), cameras=6))
    return root


def run(capsys, *argv):
    code = main([str(a) for a in argv])
    out, err = capsys.readouterr()
    return code, out, err


def test_detections_file_to_trc(session, tmp_path, capsys):
    out = tmp_path / "m.trc"
    code, text, err = run(capsys, "reconstruct", session / "capture" / "detections.csv", "--calibration",
                          session / "truth" / "calibration.toml", "-o", out, "--fps", 120)
    assert code == 0, err
    assert "points" in text and "cameras" in text and f"wrote {out}" in err
    m = read_trc(out)
    assert m.rate == 120.0 and m.names[0] == "M001" and m.n_frames == 61
    # existing output kept without --force
    code, _, err = run(capsys, "reconstruct", session / "capture" / "detections.csv", "--calibration",
                       session / "truth" / "calibration.toml", "-o", out, "--fps", 120)
    assert code == 1 and "already exists" in err
    code, text, err = run(capsys, "reconstruct", session / "capture" / "detections.csv", "--calibration",
                          session / "truth" / "calibration.toml", "-o", out, "--fps", 120, "--force",
                          "--json", "--max-spline-gap", 4)
    assert code == 0, err
    rep = json.loads(text)
    assert rep["options"]["max_spline_gap"] == 4 and rep["output"] == str(out)
    for k in ("markers", "residuals_per_camera", "gaps_filled", "ghosts_rejected", "points"):
        assert k in rep


def test_with_template_and_c3d(session, tmp_path, capsys):
    pytest.importorskip("mocap.io.c3d")
    out = tmp_path / "m.c3d"
    code, text, err = run(capsys, "reconstruct", session / "capture" / "detections.csv", "--calibration",
                          session / "truth" / "calibration.toml", "-o", out, "--fps", 120,
                          "--markerset", session / "truth" / "markerset.toml",
                          "--skeleton", session / "truth" / "skeleton.bvh")
    assert code == 0, err
    from mocap.io.markers_file import read_markers

    assert read_markers(out).n_frames == 61 and "labelling" in text


def test_session_folder(session, tmp_path, capsys):
    s = tmp_path / "take"
    shutil.copytree(session, s)
    code, _, err = run(capsys, "reconstruct", s)
    assert code == 1 and "calibration not found" in err
    (s / "output").mkdir()
    shutil.copy(s / "truth" / "calibration.toml", s / "output" / "calibration.toml")
    code, _, err = run(capsys, "reconstruct", s)
    assert code == 0, err
    assert (s / "output" / "markers.trc").exists()
    tr = read_trc(s / "truth" / "markers.trc")
    m = read_trc(s / "output" / "markers.trc")
    assert set(m.names) <= set(tr.names) | {n for n in m.names if n.startswith("M")}


def test_images(session, tmp_path, capsys):
    out = tmp_path / "img.trc"
    code, text, err = run(capsys, "reconstruct", "--images", session / "capture" / "images", "--calibration",
                          session / "truth" / "calibration.toml", "-o", out, "--fps", 120, "--json",
                          "--no-fill")
    assert code == 0, err
    rep = json.loads(text)
    assert rep["input"]["frames"] == 3
    m = read_trc(out)
    tr = read_trc(session / "truth" / "markers.trc")
    d = np.linalg.norm(m.positions[:, :, None] - tr.positions[:3, None], axis=3)
    d = np.where(np.isnan(d), np.inf, d).min(axis=2)
    seen = np.isfinite(d)
    assert seen.sum() >= 0.8 * 3 * len(tr.names) and np.all(d[seen] < 0.01)  # (tracks of 3 frames)


@pytest.mark.parametrize("argv, code, message", [
    (["--calibration", "{s}/truth/calibration.toml", "-o", "{t}/o.trc"], 1, "frame rate missing"),
    (["--calibration", "{s}/truth/calibration.toml", "--fps", "120"], 2, "-o OUTPUT"),
    (["-o", "{t}/o.trc", "--fps", "120"], 2, "--calibration"),
    (["--calibration", "{s}/truth/calibration.toml", "-o", "{t}/o.txt", "--fps", "120"], 2, ".trc or .c3d"),
    (["--calibration", "{s}/truth/calibration.toml", "-o", "{t}/o.trc", "--fps", "-5"], 1, "frame rate"),
    (["--calibration", "{s}/truth/calibration.toml", "-o", "{t}/o.trc", "--fps", "120", "--markerset",
      "{s}/truth/markerset.toml"], 2, "--skeleton"),
    (["--calibration", "{s}/truth/calibration.toml", "-o", "{t}/o.trc", "--fps", "120", "--max-spline-gap",
      "-1"], 2, "--max-spline-gap"),
])
def test_usage_errors(session, tmp_path, capsys, argv, code, message):
    argv = [a.format(s=session, t=tmp_path) for a in argv]
    got, _, err = run(capsys, "reconstruct", session / "capture" / "detections.csv", *argv)
    assert got == code and message in err and "Traceback" not in err
    assert len(err.strip().splitlines()) == 1


def test_bad_detections(session, tmp_path, capsys):
    lines = (session / "capture" / "detections.csv").read_text().splitlines()
    bad = list(lines)
    bad[3] = bad[3].replace(bad[3].split(",")[1], "cam77")
    (tmp_path / "cam.csv").write_text("\n".join(bad) + "\n")
    code, _, err = run(capsys, "reconstruct", tmp_path / "cam.csv", "--calibration",
                       session / "truth" / "calibration.toml", "-o", tmp_path / "o.trc", "--fps", 120)
    assert code == 1 and "cam.csv:4" in err and "cam77" in err
    bad = list(lines)
    bad[7] = "0,cam01,12.5,"
    (tmp_path / "num.csv").write_text("\n".join(bad) + "\n")
    code, _, err = run(capsys, "reconstruct", tmp_path / "num.csv", "--calibration",
                       session / "truth" / "calibration.toml", "-o", tmp_path / "o.trc", "--fps", 120)
    assert code == 1 and "num.csv:8: y: expected a number" in err
    assert not (tmp_path / "o.trc").exists()


def test_max_frames_guard(session, tmp_path, capsys):
    """A lying frame index fails at once (before any per-frame allocation), one line naming the file, the
    value and the flag; --max-frames raises the limit, and a limit below the capture refuses it."""
    lines = (session / "capture" / "detections.csv").read_text().splitlines()
    lines[-1] = ",".join(["1000000000000"] + lines[-1].split(",")[1:])
    (tmp_path / "huge.csv").write_text("\n".join(lines) + "\n")
    calib = session / "truth" / "calibration.toml"
    out = tmp_path / "o.trc"
    code, _, err = run(capsys, "reconstruct", tmp_path / "huge.csv", "--calibration", calib, "-o", out,
                       "--fps", 120)
    assert code == 1 and len(err.strip().splitlines()) == 1, err
    assert str(tmp_path / "huge.csv") in err and "1000000000000" in err and "--max-frames" in err, err
    assert "10000000" in err and not out.exists()
    code, _, err = run(capsys, "reconstruct", session / "capture" / "detections.csv", "--calibration", calib,
                       "-o", out, "--fps", 120, "--max-frames", 60)
    assert code == 1 and "makes 61 frames" in err and "limit of 60" in err and not out.exists(), err
    code, _, err = run(capsys, "reconstruct", session / "capture" / "detections.csv", "--calibration", calib,
                       "-o", out, "--fps", 120, "--max-frames", 61)
    assert code == 0 and read_trc(out).n_frames == 61, err


def test_max_detections_guard(session, tmp_path, capsys):
    det = session / "capture" / "detections.csv"
    from mocap.io.detections import read_detections

    worst = int(np.bincount(read_detections(det).frame).max())
    calib = session / "truth" / "calibration.toml"
    out = tmp_path / "o.trc"
    code, _, err = run(capsys, "reconstruct", det, "--calibration", calib, "-o", out, "--fps", 120,
                       "--max-detections", worst - 1)
    assert code == 1 and len(err.strip().splitlines()) == 1 and str(det) in err, err
    assert f"has {worst} detections" in err and f"limit of {worst - 1}" in err and "--max-detections" in err
    assert not out.exists()
    code, _, err = run(capsys, "reconstruct", det, "--calibration", calib, "-o", out, "--fps", 120,
                       "--max-detections", worst)
    assert code == 0, err


@pytest.mark.parametrize("flag", ["--max-frames", "--max-detections"])
def test_size_limits_must_be_positive(session, tmp_path, capsys, flag):
    code, _, err = run(capsys, "reconstruct", session / "capture" / "detections.csv", "--calibration",
                       session / "truth" / "calibration.toml", "-o", tmp_path / "o.trc", "--fps", 120, flag,
                       0)
    assert code == 2 and flag in err and len(err.strip().splitlines()) == 1, err


def test_size_guard_in_the_library():
    """`reconstruct` itself checks the limits (a Detections built in memory, no file to name)."""
    from mocap.detections import Detections
    from mocap.errors import MocapError
    from mocap.reconstruct.options import ReconstructOptions
    from mocap.reconstruct.pipeline import check_size

    det = Detections(np.array([0, 0, 0, 5]), np.zeros(4, np.int64), np.zeros((4, 2)), ("cam01",))
    check_size(det, ReconstructOptions(max_frames=6, max_detections_per_frame=3))
    with pytest.raises(MocapError, match=r"^detections: frame index 5 makes 6 frames"):
        check_size(det, ReconstructOptions(max_frames=5))
    with pytest.raises(MocapError, match=r"^x.csv: frame 0 has 3 detections, more than the limit of 2"):
        check_size(det, ReconstructOptions(max_detections_per_frame=2), "x.csv")


def test_session_with_a_value_for_a_table(session, tmp_path, capsys):
    """``capture = 3`` in session.toml: one line naming session.toml and its line (was AttributeError)."""
    root = tmp_path / "take"
    root.mkdir()
    (root / "session.toml").write_text("capture = 3\n[session]\nfps = 120.0\n")
    code, _, err = run(capsys, "reconstruct", root, "-o", tmp_path / "o.trc")
    assert code == 1 and len(err.strip().splitlines()) == 1, err
    assert f"{root / 'session.toml'}:1: capture: expected a table [capture]" in err, err

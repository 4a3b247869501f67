"""``mocap calibrate`` on a small rendered session: session mode, folder mode, --json, --check, errors."""

from __future__ import annotations

import json

import numpy as np
import pytest

from cli.main import main
from mocap.io.calibration_toml import read_calibration


@pytest.fixture(scope="module")
def session(tmp_path_factory):
    from mocap.synth.session import SynthOptions, make_session

    root = tmp_path_factory.mktemp("calib") / "take"
    make_session(root, SynthOptions(cameras=3, resolution=(1280, 720), duration=1.0, calib_poses=16,
                                    wand_duration=3.0, seed=2))
    return root


def test_session_json_and_check(session, capsys):
    assert main(["calibrate", str(session), "--json", "--workers", "1", "--no-progress"]) == 0
    out = capsys.readouterr()
    report = json.loads(out.out)
    path = session / "output" / "calibration.toml"
    assert report["output"] == str(path) and path.is_file()
    assert [c["name"] for c in report["cameras"]] == ["cam01", "cam02", "cam03"]
    assert report["floor"] is True and report["wand_frames"] > 100
    assert report["error_px"] < 0.5
    rig, meta = read_calibration(path)
    truth, _ = read_calibration(session / "truth" / "calibration.toml")
    assert np.linalg.norm(rig.centers - truth.centers, axis=1).max() < 0.05
    assert abs(meta["error"] - report["error_px"]) < 1e-12 and meta["units"] == "m"
    # an existing output is kept unless --force
    assert main(["calibrate", str(session), "--workers", "1"]) == 1
    assert "already exists" in capsys.readouterr().err
    # --check re-reads the file
    assert main(["calibrate", "--check", str(path)]) == 0
    text = capsys.readouterr().out
    assert "3 cameras" in text and "cam02" in text and "overall reprojection error" in text
    assert main(["calibrate", "--check", str(path), "--json"]) == 0
    info = json.loads(capsys.readouterr().out)
    assert info["error_px"] == meta["error"] and len(info["cameras"]) == 3


def test_folder_mode_text_report(session, tmp_path, capsys):
    out = tmp_path / "cal.toml"
    code = main(["calibrate", str(session / "calibration" / "images"), "--board",
                 "charuco:7x5:0.16:0.12:DICT_4X4_50", "--wand", str(session / "calibration" / "wand.csv"),
                 "--wand-spacing", "0,0.2,0.5", "-o", str(out), "--workers", "1", "--distortion", "k1k2p1p2"])
    assert code == 0
    text = capsys.readouterr().out
    assert "overall reprojection error" in text and "no floor board" in text
    rig, meta = read_calibration(out)
    assert np.all(rig.dist[:, 4] == 0.0) and meta["distortion"] == "k1k2p1p2"


def test_usage_errors(tmp_path, capsys):
    assert main(["calibrate"]) == 2
    assert main(["calibrate", str(tmp_path), "-o", str(tmp_path / "c.toml")]) == 2
    assert "--board" in capsys.readouterr().err
    assert main(["calibrate", str(tmp_path), "--board", "charuco:7x5", "-o", str(tmp_path / "c.toml")]) == 2
    assert "board spec" in capsys.readouterr().err
    assert main(["calibrate", str(tmp_path), "--board", "checkerboard:4x7:0.06", "-o",
                 str(tmp_path / "c.toml")]) == 1
    assert "no camera folders" in capsys.readouterr().err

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


def test_videos_one_per_camera(session, tmp_path):
    """One video per camera (frame k = board pose k in every camera), read and sampled by the detector."""
    import cv2

    from mocap.calibrate import CalibrateOptions, calibrate

    images = session / "calibration" / "images"
    for cam in sorted(p.name for p in images.iterdir()):
        vw = cv2.VideoWriter(str(tmp_path / f"{cam}.avi"), cv2.VideoWriter_fourcc(*"MJPG"), 10, (1280, 720),
                             False)
        assert vw.isOpened()
        vw.set(cv2.VIDEOWRITER_PROP_QUALITY, 100)
        for k in range(16):
            p = images / cam / f"{k:04d}.png"
            img = cv2.imread(str(p), cv2.IMREAD_GRAYSCALE) if p.exists() else np.full((720, 1280), 110,
                                                                                     np.uint8)
            vw.write(img)
        vw.release()
    from mocap.calibrate.boards import parse_board
    from mocap.calibrate.detect import detect_all

    spec = "charuco:7x5:0.16:0.12:DICT_4X4_50"
    from_images = detect_all(images, parse_board(spec), workers=1)
    r = calibrate(tmp_path, spec, intrinsics_only=True, options=CalibrateOptions(workers=1, min_views=3))
    for c in r.report["cameras"]:
        assert c["images"] == 16  # every frame sampled (fewer than video_frames)
        # JPEG-compressed frames: at most one view lost to the compression
        assert c["views_detected"] >= len(from_images[c["name"]].views) - 1
    truth, _ = read_calibration(session / "truth" / "calibration.toml")
    assert np.abs(r.rig.K[:, 0, 0] / truth.K[:, 0, 0] - 1).max() < 0.05


def test_usage_errors(tmp_path, capsys):
    assert main(["calibrate"]) == 2
    assert main(["calibrate", str(tmp_path), "-o", str(tmp_path / "c.toml")]) == 2
    assert "--board" in capsys.readouterr().err
    assert main(["calibrate", str(tmp_path), "--board", "charuco:7x5", "-o", str(tmp_path / "c.toml")]) == 2
    assert "board spec" in capsys.readouterr().err
    assert main(["calibrate", str(tmp_path), "--board", "checkerboard:4x7:0.06", "-o",
                 str(tmp_path / "c.toml")]) == 1
    assert "no camera folders" in capsys.readouterr().err


def test_session_toml_not_utf8_is_one_line_error(tmp_path, capsys):
    from mocap.calibrate import calibrate_session
    from mocap.errors import FormatError

    (tmp_path / "session.toml").write_bytes(b'[calibration]\nboard = "caf\xe9"\n')
    with pytest.raises(FormatError, match="not UTF-8") as e:
        calibrate_session(tmp_path)
    assert str(tmp_path / "session.toml") in str(e.value)
    assert main(["calibrate", str(tmp_path)]) == 1
    err = capsys.readouterr().err
    assert "session.toml" in err and "UTF-8" in err and "Traceback" not in err
    assert len(err.strip().splitlines()) == 1


def test_folder_mode_floor_mat_sets_the_world_frame(session, tmp_path, capsys):
    """Folder mode with the session's floor mat (not the calibration board): --floor-board names it; the
    estimated world frame (floor placements) puts the cameras near their true places."""
    import tomllib

    floor_board = tomllib.loads((session / "session.toml").read_text())["calibration"]["floor_board"]
    out = tmp_path / "cal.toml"
    cal = session / "calibration"
    args = ["calibrate", str(cal / "images"), "--board", "charuco:7x5:0.16:0.12:DICT_4X4_50",
            "--floor", str(cal / "floor"), "--wand", str(cal / "wand.csv"),
            "--wand-spacing", "0,0.2,0.5", "-o", str(out), "--workers", "1"]
    assert main(args + ["--floor-board", floor_board, "--json"]) == 0
    report = json.loads(capsys.readouterr().out)
    assert report["floor"] is True
    rig, _ = read_calibration(out)
    truth, _ = read_calibration(session / "truth" / "calibration.toml")
    assert np.linalg.norm(rig.centers - truth.centers, axis=1).max() < 0.02  # raw: in the floor's frame
    # a bad spec is a usage error naming the option
    assert main(args + ["--floor-board", "charuco:nonsense", "--force"]) == 2
    assert "floor" in capsys.readouterr().err


def test_session_rejects_input_flags(session, capsys):
    assert main(["calibrate", str(session), "--board", "checkerboard:4x7:0.06", "-o", "x.toml"]) == 2
    assert "session.toml" in capsys.readouterr().err
    assert main(["calibrate", str(session), "--floor-board", "checkerboard:4x7:0.06"]) == 2
    assert "--floor-board" in capsys.readouterr().err


def test_bundled_sample_session_few_board_views():
    """sample_data/session (6 cameras, 1024x544): most cameras see the board in only 2-3 images, so their
    intrinsics start coarse (focal and k1) and the wand refines them. Every 3rd wand frame, for speed."""
    from pathlib import Path

    from mocap.calibrate import CalibrateOptions, calibrate_session

    sample = Path(__file__).resolve().parents[1] / "sample_data" / "session"
    r = calibrate_session(sample, CalibrateOptions(workers=1, wand_stride=3))
    assert r.report["initialised_from"] == "wand" and len(r.report["coarse_intrinsics"]) >= 3
    assert r.report["wand_rms_px"] < 1.2 * np.sqrt(2) * 0.2  # the session's wand noise: 0.2 px per axis
    truth, _ = read_calibration(sample / "truth" / "calibration.toml")
    assert np.abs(r.rig.K[:, 0, 0] / truth.K[:, 0, 0] - 1).max() < 0.005
    assert np.linalg.norm(r.rig.centers - truth.centers, axis=1).max() < 0.03
    assert not (sample / "output").exists()  # the library call writes nothing


@pytest.mark.slow
def test_default_session_accuracy(tmp_path):
    """The issue's setting: `mocap synth` defaults (8 cameras, 2048x1088, board wave and close views, wand,
    the floor board at three places), a 1 s capture: every bar is met here, raw (docs/calibration.md,
    "Measured accuracy", for the numbers of this and of the 10 s sessions of seeds 0 and 1). Then the wand
    alone with nominal intrinsics 3 % off (the truth's focal lengths x 1.03): centres within 2 mm after
    the best rigid alignment (without a floor the world frame is arbitrary; the wand gives the scale)."""
    from mocap.calibrate import calibrate, calibrate_session
    from mocap.calibrate.extrinsics import rotation_angle
    from mocap.cameras import CameraRig
    from mocap.io.calibration_toml import write_calibration
    from mocap.pipeline.evaluate import umeyama
    from mocap.synth.session import SynthOptions, make_session

    make_session(tmp_path / "s", SynthOptions(duration=1.0))
    r = calibrate_session(tmp_path / "s")
    truth, _ = read_calibration(tmp_path / "s" / "truth" / "calibration.toml")
    rig = r.rig
    assert r.report["floor_board"]["placements"] == 3
    assert np.abs(rig.K[:, 0, 0] / truth.K[:, 0, 0] - 1).max() < 1e-3  # the bar: 0.1 %
    assert r.report["wand_rms_px"] < 1.2 * np.sqrt(2) * 0.2  # the bar: 1.2 x the injected noise
    assert np.linalg.norm(rig.K[:, :2, 2] - truth.K[:, :2, 2], axis=1).max() < 1.0  # the bar
    assert np.linalg.norm(rig.centers - truth.centers, axis=1).max() < 0.001  # the bar, raw
    assert np.degrees(rotation_angle(rig.R, truth.R)).max() < 0.02  # the bar, raw

    K = truth.K.copy()
    K[:, 0, 0] *= 1.03
    K[:, 1, 1] *= 1.03
    write_calibration(tmp_path / "nominal.toml", CameraRig(truth.names, truth.sizes, K, truth.dist,
                                                           np.zeros((8, 3)), np.zeros((8, 3))))
    w = calibrate(None, None, wand=tmp_path / "s" / "calibration" / "wand.csv", wand_spacing=(0.0, 0.2, 0.5),
                  intrinsics=tmp_path / "nominal.toml")
    assert w.report["initialised_from"] == "wand" and w.report["intrinsics_refined"]
    _, Q, t = umeyama(w.rig.centers, truth.centers, scale=False)
    aligned = w.rig.centers @ Q.T + t
    assert np.linalg.norm(aligned - truth.centers, axis=1).max() < 0.002  # the bar
    assert np.abs(w.rig.K[:, 0, 0] / truth.K[:, 0, 0] - 1).max() < 1e-3  # from 3 % off


def test_damaged_images_are_named_and_the_decoders_stay_quiet(tmp_path):
    """Damaged PNGs: the decoders' own messages (libpng's) never reach the terminal; the one-line error
    says how many images could not be read and names them."""
    import subprocess
    import sys
    from pathlib import Path

    import cv2

    cam = tmp_path / "imgs" / "cam01"
    cam.mkdir(parents=True)
    img = np.random.default_rng(0).integers(0, 256, (120, 160), dtype=np.uint8)
    data = bytearray(cv2.imencode(".png", img)[1].tobytes())
    bad = bytearray(data)
    bad[40] ^= 0xFF  # inside the first IDAT chunk: libpng complains on stderr
    (cam / "a.png").write_bytes(bytes(bad))
    (cam / "b.png").write_bytes(bytes(data[: len(data) // 2]))
    (cam / "c.png").write_bytes(bytes(data))  # readable, no board
    r = subprocess.run([sys.executable, "-m", "cli.main", "calibrate", str(tmp_path / "imgs"), "--board",
                        "checkerboard:9x6:0.1", "-o", str(tmp_path / "cal.toml"), "--intrinsics-only",
                        "--workers", "1"], capture_output=True, text=True,
                       cwd=Path(__file__).resolve().parents[1])
    assert r.returncode == 1
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1, r.stderr
    assert "libpng" not in r.stderr and "2 of them unreadable" in lines[0] and "cam01/a" in lines[0]
    assert not (tmp_path / "cal.toml").exists()

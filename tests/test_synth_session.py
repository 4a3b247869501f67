"""`mocap synth`: the session layout, every file reads back, determinism, and one-line errors."""

from __future__ import annotations

import hashlib
import subprocess
import sys
import tomllib
from pathlib import Path

import numpy as np
import pytest

from cli.main import main

ROOT = Path(__file__).resolve().parents[1]
SMALL = ["--cameras", "3", "--resolution", "640x360", "--duration", "0.5", "--calib-poses", "4",
         "--wand-duration", "1", "--quiet"]


def _digest(folder: Path) -> dict[str, str]:
    return {str(p.relative_to(folder)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(folder.rglob("*")) if p.is_file()}


@pytest.fixture(scope="module")
def session(tmp_path_factory):
    d = tmp_path_factory.mktemp("synth") / "take"
    assert main(["synth", str(d), *SMALL, "--labelled", "--images", "--image-frames", "2"]) == 0
    return d


def test_layout_and_every_file_reads_back(session):
    from mocap.io.bvh import read_bvh
    from mocap.io.calibration_toml import read_calibration
    from mocap.io.detections import read_detections
    from mocap.io.markerset_toml import read_markerset
    from mocap.io.trc import read_trc
    from mocap.io.wand_csv import read_wand_csv

    meta = tomllib.loads((session / "session.toml").read_text())
    assert meta["session"]["name"] == "take"
    assert meta["session"]["units"] == "m" and meta["session"]["up"] == "z"
    rig, calib_meta = read_calibration(session / meta["truth"]["calibration"])
    assert rig.n_cameras == 3 and tuple(meta["session"]["cameras"]) == rig.names
    assert calib_meta["units"] == "m" and calib_meta["up"] == "z"
    det = read_detections(session / meta["capture"]["detections"], camera_names=rig.names)
    assert det.frame.size > 0 and det.frame.max() < meta["session"]["frames"]
    assert np.all((det.xy >= -0.5) & (det.xy <= np.array(rig.sizes)[det.camera] - 0.5))
    markers = read_trc(session / meta["truth"]["markers"])
    ms = read_markerset(session / meta["truth"]["markerset"])
    assert markers.names == ms.names and markers.positions.shape[0] == meta["session"]["frames"]
    motion = read_bvh(session / meta["truth"]["motion"])
    assert motion.n_frames == meta["session"]["frames"] and motion.fps == pytest.approx(120.0)
    rest = read_bvh(session / meta["truth"]["skeleton"])
    assert rest.n_frames == 1 and rest.skeleton.names == motion.skeleton.names
    ms.check(motion.skeleton)
    wand = read_wand_csv(session / meta["calibration"]["wand"], rig.names)
    assert len(wand) > 0
    for key in ("images", "floor"):
        pngs = list((session / meta["calibration"][key]).rglob("*.png"))
        assert pngs, key
    assert len(list((session / "capture" / "images").rglob("*.png"))) == 2 * 3
    # The truth markers are the true 3D positions: projecting them reproduces labelled detections.
    from mocap.camera_model import project_points

    f0 = det.frame == 0
    lab = det.label[f0]
    real = lab >= 0
    uv = project_points(rig, markers.positions[0])  # (M, C, 2)
    marker_of_label = np.array([markers.names.index(n) for n in det.label_names])
    pred = uv[marker_of_label[lab[real]], det.camera[f0][real]]
    err = np.linalg.norm(pred - det.xy[f0][real], axis=-1)
    assert np.median(err) < 1.0  # noise 0.2 px; merged blobs move a few centroids


def test_same_seed_gives_identical_files(session, tmp_path):
    again = tmp_path / "take"
    assert main(["synth", str(again), *SMALL, "--labelled", "--images", "--image-frames", "2"]) == 0
    assert _digest(again) == _digest(session)
    other = tmp_path / "other"
    assert main(["synth", str(other), *SMALL, "--labelled", "--seed", "1"]) == 0
    assert _digest(other)["capture/detections.csv"] != _digest(session)["capture/detections.csv"]


def test_existing_session_kept_unless_force(session, tmp_path, capsys):
    d = tmp_path / "s"
    assert main(["synth", str(d), *SMALL]) == 0
    before = _digest(d)
    assert main(["synth", str(d), *SMALL, "--seed", "3"]) == 1
    assert "already exists" in capsys.readouterr().err
    assert _digest(d) == before
    assert main(["synth", str(d), *SMALL, "--seed", "3", "--force"]) == 0
    assert _digest(d) != before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["s"]  # no temporary folders left


def run(*args):
    return subprocess.run([sys.executable, "-m", "cli.main", *map(str, args)], capture_output=True, text=True,
                          cwd=ROOT)


@pytest.mark.parametrize("extra,code,needle", [
    (["--cameras", "0"], 2, "--cameras"),
    (["--cameras", "33"], 2, "--cameras"),
    (["--resolution", "big"], 2, "--resolution"),
    (["--board", "charuco:1x1"], 2, "--board"),
    (["--motion", "dance"], 2, "--motion"),
    (["--floor-board", "charuco:2x2"], 2, "floor_board"),
    (["--floor-positions", "0"], 2, "floor_positions"),
    (["--motion", "{bad}"], 1, "bad.bvh:1"),
    (["--markerset", "{ms}"], 1, "Nope"),
])
def test_bad_arguments_one_line_and_nothing_written(extra, code, needle, tmp_path):
    bad = tmp_path / "bad.bvh"
    bad.write_text("HIERARCH\n")
    ms = tmp_path / "ms.toml"
    ms.write_text('name = "x"\nunits = "m"\n[[markers]]\nname = "A"\njoint = "Nope"\noffset = [0, 0, 0.1]\n')
    out = tmp_path / "out"
    r = run("synth", out, *SMALL, *[a.format(bad=bad, ms=ms) for a in extra])
    assert r.returncode == code, r.stderr
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and needle in lines[0] and "Traceback" not in r.stderr, r.stderr
    assert sorted(p.name for p in tmp_path.iterdir()) == ["bad.bvh", "ms.toml"]


def test_bvh_motion_gets_markers_placed_and_resampled(tmp_path):
    from mocap.io.bvh import read_bvh
    from mocap.io.markerset_toml import read_markerset

    d = tmp_path / "bvh"
    walk = ROOT / "sample_data" / "walk.bvh"
    assert main(["synth", str(d), "--motion", str(walk), "--fps", "120", "--duration", "0.5",
                 "--cameras", "3", "--resolution", "640x360", "--no-calibration", "--quiet"]) == 0
    meta = tomllib.loads((d / "session.toml").read_text())
    assert meta["session"]["fps"] == 120.0 and meta["session"]["frames"] == 61
    assert "calibration" not in meta
    ms = read_markerset(d / "truth" / "markerset.toml")
    sk = read_bvh(d / "truth" / "skeleton.bvh").skeleton
    joints = ms.check(sk)
    assert np.all(np.bincount(joints)[np.bincount(joints) > 0] >= 3)  # three or more per segment


def test_sample_session_is_what_its_command_makes(tmp_path):
    sample = ROOT / "sample_data" / "session"
    if not sample.is_dir():
        pytest.skip("sample_data/session is absent")
    cmd = (ROOT / "sample_data" / "README.md").read_text().split("```sh\nmocap synth sample_data/session ")[1]
    args = cmd.split("\n")[0].split()
    out = tmp_path / "session"
    assert main(["synth", str(out), *args, "--quiet"]) == 0
    assert _digest(out) == _digest(sample)

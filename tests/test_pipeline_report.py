"""`mocap report`: one self-contained HTML page (every image embedded), its sections and the animation."""

from __future__ import annotations

import base64
import io
import json
import re
import shutil

import numpy as np
import pytest

from cli.main import main
from mocap.pipeline.report import _frustum_lines, animation_gif, build_report
from mocap.pipeline.runner import run_session


@pytest.fixture(scope="module")
def processed(tmp_path_factory):
    """A synthetic session whose outputs up to solve are the truth; edit and export run for real."""
    from mocap.synth.session import SynthOptions, make_session

    root = tmp_path_factory.mktemp("report") / "take"
    make_session(root, SynthOptions(motion="jumping-jacks", duration=1.0, cameras=4, resolution=(800, 600),
                                    calibration=False, seed=2))
    with open(root / "session.toml", "a") as f:
        f.write('\n[calibration]\nuse = "truth"\n')
    out, t = root / "output", root / "truth"
    (out / "stages").mkdir(parents=True)
    shutil.copy(t / "markers.trc", out / "markers.trc")
    shutil.copy(t / "motion.bvh", out / "stages" / "solved.bvh")
    shutil.copy(t / "markerset.toml", out / "markerset.toml")
    shutil.copy(t / "skeleton.bvh", out / "skeleton.bvh")
    run_session(root, to_stage="calibrate", progress=None)
    run_session(root, from_stage="edit", progress=None)
    rep = {"stage": "calibrate", "report": {"cameras": [{"name": f"cam0{i}", "rms_px": 0.2 + 0.01 * i}
                                                        for i in range(1, 5)], "error_px": 0.21}}
    (out / "reports" / "calibrate.json").write_text(json.dumps(rep))
    return root


def test_report_is_self_contained(processed, capsys):
    assert main(["report", str(processed)]) == 0
    path = processed / "output" / "report.html"
    assert "wrote" in capsys.readouterr().err
    text = path.read_text()
    for section in ("Stages", "Accuracy against the ground truth", "Camera layout",
                    "Reprojection error per camera", "Marker coverage and gaps", "Solve residuals",
                    "Joint angles", "Animation"):
        assert f"<h2>{section}</h2>" in text, section
    srcs = re.findall(r'src="([^"]*)"', text)
    assert len(srcs) == 6 and all(s.startswith("data:image/") for s in srcs)  # nothing outside the file
    assert "http://" not in text and "https://" not in text and "<script" not in text
    for s in srcs:
        base64.b64decode(s.split(",", 1)[1], validate=True)
    assert "joint position error, mean" in text and "0.000 mm" in text
    # a chosen file name is not overwritten without --force
    other = processed / "r.html"
    assert main(["report", str(processed), "-o", str(other), "--no-animation"]) == 0
    assert "<h2>Animation</h2>" not in other.read_text()
    assert main(["report", str(processed), "-o", str(other)]) == 1
    assert "already exists" in capsys.readouterr().err


def test_animation_gif(processed):
    from PIL import Image

    from mocap.io.bvh import read_bvh
    from mocap.io.trc import read_trc

    motion = read_bvh(processed / "output" / "motion.bvh")
    markers = read_trc(processed / "output" / "markers.trc")
    gif = animation_gif(motion, markers, max_frames=20, size=200)
    im = Image.open(io.BytesIO(gif))
    assert im.format == "GIF" and im.size == (400, 200) and 15 <= im.n_frames <= 20
    # something is drawn: bones (blue) and markers (red) on the light background
    rgb = np.asarray(im.convert("RGB"))
    assert (rgb.sum(-1) < 600).mean() > 0.005


def test_frustum_geometry():
    from mocap.cameras import CameraRig

    rig = CameraRig(("c",), [[640, 480]], [[[500, 0, 319.5], [0, 500, 239.5], [0, 0, 1]]], [[0] * 5],
                    [[0.0, 0.0, 0.0]], [[0.0, 0.0, 0.0]])
    segs = _frustum_lines(rig, 0, 2.0)
    assert segs.shape == (8, 2, 3)
    assert np.allclose(segs[:4, 0], 0) and np.allclose(segs[:4, 1, 2], 2.0)  # from the centre to z = 2
    assert np.allclose(segs[0, 1, :2], [-319.5 / 500 * 2, -239.5 / 500 * 2])


def test_report_needs_outputs(tmp_path):
    from mocap.errors import MocapError

    (tmp_path / "s").mkdir()
    (tmp_path / "s" / "session.toml").write_text("[session]\nname = \"s\"\n")
    with pytest.raises(MocapError, match="no output folder"):
        build_report(tmp_path / "s")

"""The real stage table of `mocap run` on a synthetic session: a known calibration (use = "truth"), edits
and export; settings checked against session.toml; the command line."""

from __future__ import annotations

import shutil

import numpy as np
import pytest

from cli.main import main
from mocap.errors import FormatError
from mocap.io.bvh import read_bvh
from mocap.io.calibration_toml import read_calibration
from mocap.pipeline.runner import run_session


@pytest.fixture(scope="module")
def made(tmp_path_factory):
    from mocap.synth.session import SynthOptions, make_session

    root = tmp_path_factory.mktemp("stages") / "take"
    make_session(root, SynthOptions(motion="walk", duration=1.0, cameras=4, resolution=(1024, 544),
                                    calibration=False, seed=5))
    return root


@pytest.fixture
def session(made, tmp_path):
    root = tmp_path / "take"
    shutil.copytree(made, root)
    return root


def _append(root, text):
    with open(root / "session.toml", "a") as f:
        f.write("\n" + text + "\n")


def test_calibrate_with_the_truth(session, capsys):
    _append(session, '[calibration]\nuse = "truth"')
    res = run_session(session, to_stage="calibrate", progress=None)
    assert [s["status"] for s in res["stages"]][:2] == ["done", "not selected"]
    out = session / "output" / "calibration.toml"
    assert out.read_bytes() == (session / "truth" / "calibration.toml").read_bytes()
    assert res["stages"][0]["report"]["cameras"] == 4
    assert main(["run", str(session), "--to", "calibrate"]) == 0
    assert "up to date" in capsys.readouterr().out
    rig, _ = read_calibration(out)
    assert rig.n_cameras == 4


def _fake_solve_outputs(session):
    """What calibrate, reconstruct and solve leave behind, taken from the truth (to test edit and export
    apart from the stages before them)."""
    out = session / "output"
    (out / "stages").mkdir(parents=True)
    t = session / "truth"
    shutil.copy(t / "calibration.toml", out / "calibration.toml")
    shutil.copy(t / "markers.trc", out / "markers.trc")
    shutil.copy(t / "motion.bvh", out / "stages" / "solved.bvh")
    shutil.copy(t / "markerset.toml", out / "markerset.toml")
    shutil.copy(t / "skeleton.bvh", out / "skeleton.bvh")


def test_edit_and_export(session):
    _append(session, '[calibration]\nuse = "truth"\n\n[[edit]]\nop = "cut"\nstart = 10\nend = 69\n\n'
                     '[[edit]]\nop = "translate"\noffset = [0.0, 0.0, 0.01]\n\n'
                     '[export]\nbvh_units = "mm"\nprecision = 4\nmarkers = "both"')
    _fake_solve_outputs(session)
    res = run_session(session, from_stage="edit", progress=None)
    assert [s["status"] for s in res["stages"]] == ["not selected"] * 3 + ["done", "done"]
    assert res["stages"][3]["report"] == {"operations": 2, "frames_in": 121, "frames_out": 60,
                                          "fps": pytest.approx(120.0)}
    out = session / "output"
    motion = read_bvh(out / "motion.bvh", units="mm")
    truth = read_bvh(session / "truth" / "motion.bvh")
    assert motion.n_frames == 60
    wp, wt = motion.world_positions(), truth.world_positions()[10:70]
    assert np.allclose(wp - wt, [0, 0, 0.01], atol=2e-6)  # mm with 4 decimals
    assert "OFFSET" in (out / "motion.bvh").read_text()
    assert (out / "markers.c3d").is_file()
    from mocap.io.markers_file import read_markers

    m = read_markers(out / "markers.c3d")
    assert m.n_frames == 121 and m.n_markers == 39
    # eval reads motion.bvh in the units export wrote (mm here): the cut and the 1 cm lift are all it sees
    from mocap.pipeline.evaluate import evaluate

    ev = evaluate(out, session)
    assert ev["motion"]["frames"] == 60 and 10 < ev["motion"]["joint_position_mm"] < 200  # not 10x off
    # a changed export setting reruns export only
    text = (session / "session.toml").read_text().replace("precision = 4", "precision = 5")
    (session / "session.toml").write_text(text)
    res = run_session(session, from_stage="edit", progress=None)
    assert [s["status"] for s in res["stages"]][3:] == ["up to date", "done"]


def test_settings_errors(session, capsys):
    _append(session, '[calibration]\nuse = "truth"\n\n[export]\nbvh_unit = "mm"')
    _fake_solve_outputs(session)
    with pytest.raises(FormatError, match=r"\[export\]: unknown key 'bvh_unit'; did you mean 'bvh_units'"):
        run_session(session, from_stage="edit", progress=None)
    assert main(["run", str(session), "--from", "edit"]) == 1
    err = capsys.readouterr().err
    assert err.startswith("error: ") and "session.toml:" in err and "bvh_units" in err
    assert len(err.strip().splitlines()) == 1
    text = (session / "session.toml").read_text().replace('bvh_unit = "mm"', "")
    (session / "session.toml").write_text(text + '\n[[edit]]\nop = "cutt"\n')
    with pytest.raises(FormatError, match=r"\[\[edit\]\] 1: op must be one of cut"):
        run_session(session, from_stage="edit", progress=None)
    text = (session / "session.toml").read_text().replace('op = "cutt"', 'op = "cut"\nstrat = 3')
    (session / "session.toml").write_text(text)
    with pytest.raises(FormatError, match=r"\[\[edit\]\] 1: unknown key 'strat'; did you mean 'start'"):
        run_session(session, from_stage="edit", progress=None)


def test_missing_calibration_file(session, capsys):
    _append(session, '[calibration]\nuse = "calib/nothere.toml"')
    assert main(["run", str(session), "--to", "calibrate"]) == 1
    err = capsys.readouterr().err
    assert "nothere.toml: missing; the calibrate stage needs it ([calibration] use)" in err
    assert main(["run", str(session / "nope")]) == 1
    assert "not a session folder" in capsys.readouterr().err

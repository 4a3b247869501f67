"""`mocap eval` metrics against known perturbations of a synthetic session's truth (not just identity)."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest

from cli.main import main
from mocap.cameras import CameraRig
from mocap.io.bvh import read_bvh, write_bvh
from mocap.io.calibration_toml import read_calibration, write_calibration
from mocap.io.markerset_toml import read_markerset
from mocap.io.trc import read_trc, write_trc
from mocap.markerset import Markers
from mocap.pipeline import evaluate as ev
from mocap.rotations import (
    quat_from_axis_angle,
    quat_from_matrix,
    quat_from_rotvec,
    quat_mul,
    quat_to_matrix,
    quat_to_rotvec,
)


@pytest.fixture(scope="module")
def session(tmp_path_factory):
    from mocap.synth.session import SynthOptions, make_session

    root = tmp_path_factory.mktemp("eval") / "take"
    make_session(root, SynthOptions(motion="walk", duration=1.0, cameras=5, resolution=(1024, 544),
                                    calibration=False, seed=3))
    return root


@pytest.fixture(scope="module")
def truth(session):
    t = session / "truth"
    return {"rig": read_calibration(t / "calibration.toml")[0], "markers": read_trc(t / "markers.trc"),
            "motion": read_bvh(t / "motion.bvh"), "markerset": read_markerset(t / "markerset.toml")}


def _rig(rig, R=None, tvec=None, K=None):
    rvec = rig.rvec if R is None else quat_to_rotvec(quat_from_matrix(R))
    return CameraRig(rig.names, rig.sizes, rig.K if K is None else K, rig.dist, rvec,
                     rig.tvec if tvec is None else tvec)


def test_umeyama_recovers_a_similarity():
    rng = np.random.default_rng(0)
    X = rng.normal(size=(8, 3))
    R = quat_to_matrix(quat_from_rotvec(np.array([0.3, -0.2, 0.9])))
    Y = 1.07 * X @ R.T + np.array([0.5, -1.0, 2.0])
    s, Q, t = ev.umeyama(X, Y)
    assert s == pytest.approx(1.07, rel=1e-12)
    assert np.allclose(Q, R, atol=1e-12) and np.allclose(t, [0.5, -1.0, 2.0], atol=1e-12)
    with pytest.raises(ValueError):
        ev.umeyama(X[:2], Y[:2])


def test_calibration_identity_and_known_errors(truth):
    rig = truth["rig"]
    e = ev.calibration_errors(rig, rig)
    assert e["max"]["centre_mm"] < 1e-9 and e["max"]["angle_deg"] < 1e-6 and e["max"]["focal_pct"] == 0
    # camera 1 moved by 2 mm along a direction, camera 2 turned by 0.5 degrees about its optical axis,
    # camera 3's fx 0.1 % longer and principal point 1 px to the right
    d = np.array([0.0012, -0.0016, 0.0])  # 2 mm
    R = rig.R.copy()
    tvec = rig.tvec.copy()
    tvec[1] = tvec[1] - R[1] @ d  # centre C' = C + d  (t = -R C)
    C2 = rig.centers[2]
    turn = quat_to_matrix(quat_from_axis_angle([0, 0, 1], 0.5, degrees=True))
    R[2] = turn @ R[2]
    tvec[2] = -R[2] @ C2  # same centre
    K = rig.K.copy()
    K[3, 0, 0] *= 1.001
    K[3, 0, 2] += 1.0
    e = ev.calibration_errors(_rig(rig, R, tvec, K), rig)
    cams = {c["name"]: c for c in e["cameras"]}
    n = rig.names
    assert cams[n[1]]["centre_mm"] == pytest.approx(2.0, abs=1e-9)
    assert cams[n[0]]["centre_mm"] < 1e-9 and cams[n[2]]["centre_mm"] < 1e-9
    assert cams[n[2]]["angle_deg"] == pytest.approx(0.5, abs=1e-9)
    assert cams[n[1]]["angle_deg"] < 1e-6
    assert cams[n[3]]["focal_pct"] == pytest.approx(0.1, abs=1e-9)
    assert cams[n[3]]["principal_px"] == pytest.approx(1.0, abs=1e-9)
    assert e["max"]["centre_mm"] == pytest.approx(2.0, abs=1e-9)


def test_calibration_in_another_world_frame_is_aligned(truth):
    """A calibration without a floor: the world turned 20 degrees, moved and scaled by 1.02. Raw errors are
    large, after the best-fit similarity they vanish; the similarity is reported."""
    rig = truth["rig"]
    Q = quat_to_matrix(quat_from_axis_angle([0.2, 0.1, 1.0], 20.0, degrees=True))
    s, t = 1.02, np.array([0.3, -0.4, 0.1])
    # world_est = (Q^T (world_true - t)) / s: a camera R_est = R Q, C_est = Q^T (C - t) / s
    R_est = rig.R @ Q
    C_est = ((rig.centers - t) @ Q) / s
    tv = -np.einsum("cij,cj->ci", R_est, C_est)
    e = ev.calibration_errors(_rig(rig, R_est, tv), rig)
    assert e["max"]["centre_mm"] > 100 and e["max"]["angle_deg"] > 19
    assert e["max"]["aligned_centre_mm"] < 1e-6 and e["max"]["aligned_angle_deg"] < 1e-6
    assert e["alignment"]["scale"] == pytest.approx(1.02, rel=1e-9)
    assert e["alignment"]["rotation_deg"] == pytest.approx(20.0, abs=1e-6)


def _markers_like(m: Markers, pos, names=None, filled=None):
    return Markers(names or m.names, pos, m.rate, frames=m.frames, filled=filled)


def test_marker_metrics_known_errors(truth):
    tm = truth["markers"]
    e = ev.marker_errors(tm, tm)
    assert e["rmse_mm"] == 0 and e["completeness"] == 1 and e["label_accuracy"] == 1 and e["ghosts"] == 0
    rng = np.random.default_rng(1)
    pos = np.array(tm.positions)
    F, M = pos.shape[:2]
    # a 1 mm offset along z: RMSE exactly 1 mm
    e = ev.marker_errors(_markers_like(tm, pos + [0, 0, 0.001]), tm)
    assert e["rmse_mm"] == pytest.approx(1.0, abs=1e-9) and e["max_mm"] == pytest.approx(1.0, abs=1e-9)
    # 10 % of the samples missing: completeness 0.9
    gone = rng.random((F, M)) < 0.1
    p2 = pos.copy()
    p2[gone] = np.nan
    e = ev.marker_errors(_markers_like(tm, p2), tm)
    assert e["completeness"] == pytest.approx(1 - gone.mean(), abs=1e-12)
    # ...but those missing samples do not count when the truth says no camera saw them
    e = ev.marker_errors(_markers_like(tm, p2), tm, seen=~gone)
    assert e["completeness"] == 1.0 and e["seen_marker_frames"] == int((~gone).sum())
    # two markers' labels swapped in half of the frames: those samples are wrong
    p3 = pos.copy()
    h = F // 2
    p3[:h, [0, 1]] = pos[:h, [1, 0]]
    e = ev.marker_errors(_markers_like(tm, p3), tm)
    assert e["label_accuracy"] == pytest.approx(1 - 2 * h / (F * M), abs=1e-12)
    assert e["rmse_mm"] == 0  # the points themselves are right
    # a ghost: an extra trajectory 1 m above the head in every frame
    p4 = np.concatenate([pos, pos[:, :1] + [0, 0, 1.0]], axis=1)
    e = ev.marker_errors(_markers_like(tm, p4, names=tm.names + ("M999",)), tm)
    assert e["ghosts"] == F and e["ghost_fraction"] == pytest.approx(1 / (M + 1))
    assert e["rmse_mm"] == 0 and e["completeness"] == 1
    # unlabelled output (M001...): errors and completeness without labels
    e = ev.marker_errors(_markers_like(tm, pos[:, ::-1], names=tuple(f"M{i:03d}" for i in range(M))), tm)
    assert e["rmse_mm"] == 0 and e["completeness"] == 1 and e["label_accuracy"] is None
    # filled samples reported apart
    fil = np.zeros((F, M), bool)
    fil[::4, 2] = True
    p5 = pos.copy()
    p5[fil] += [0.002, 0, 0]
    e = ev.marker_errors(_markers_like(tm, p5, filled=fil), tm)
    assert e["rmse_filled_mm"] == pytest.approx(2.0, abs=1e-9) and e["rmse_measured_mm"] == 0
    assert e["filled"] == int(fil.sum())


def test_marker_frames_aligned_on_time(truth):
    tm = truth["markers"]
    part = Markers(tm.names, tm.positions[10:50], tm.rate, frames=tm.frames[10:50],
                   times=tm.times[10:50])
    e = ev.marker_errors(part, tm)
    assert e["frames"] == 40 and e["rmse_mm"] == 0
    with pytest.raises(ValueError, match="frame rates"):
        ev.marker_errors(Markers(tm.names, tm.positions, tm.rate * 2), tm)


def test_seen_counts_follow_the_capture_model(session, truth):
    counts = ev.seen_counts(truth["rig"], truth["markers"], truth["motion"])
    assert counts.shape == truth["markers"].positions.shape[:2]
    assert counts.max() <= truth["rig"].n_cameras
    no_body = ev.seen_counts(truth["rig"], truth["markers"])
    assert (counts <= no_body).all() and (counts < no_body).any()  # the body hides some markers


def test_motion_metrics_known_errors(truth):
    m = truth["motion"]
    e = ev.motion_errors(m, m)
    assert e["joint_position_mm"] == 0 and e["joint_angle_rmse_deg"] < 1e-9
    sk = m.skeleton
    j = sk.index("LeftUpLeg")
    rot = np.array(m.rotations)
    rot[:, j] = quat_mul(rot[:, j], quat_from_axis_angle([1.0, 0, 0], 1.0, degrees=True))
    e = ev.motion_errors(m.replace(rotations=rot), m)
    per = {p["name"]: p for p in e["per_joint"]}
    assert per["LeftUpLeg"]["angle_rmse_deg"] == pytest.approx(1.0, abs=1e-9)
    assert per["RightUpLeg"]["angle_rmse_deg"] < 1e-9 and per["LeftLeg"]["angle_rmse_deg"] < 1e-9
    assert e["joint_angle_rmse_all_deg"] == pytest.approx(np.sqrt(1 / sk.n_joints), rel=1e-9)
    assert per["LeftUpLeg"]["position_mm"] < 1e-9 and per["LeftLeg"]["position_mm"] > 1
    # knee about 0.4-0.5 m below the hip: a 1 degree turn moves it by ~7-9 mm
    assert 5 < per["LeftLeg"]["position_mm"] < 10
    # the root moved by 5 mm: every joint 5 mm off, no angle error
    pos = np.array(m.positions)
    pos[:, 0] += [0.0, 0.0, 5.0 * (0.1 if sk.units == "cm" else 0.001)]
    e = ev.motion_errors(m.replace(positions=pos), m)
    assert e["joint_position_mm"] == pytest.approx(5.0, abs=1e-6) and e["joint_angle_rmse_deg"] < 1e-9


def test_solve_marker_rms(truth):
    m, ms = truth["motion"], truth["markerset"]
    model = ev.model_markers(m, ms)
    # the model's markers are the truth markers the session was made from
    assert np.nanmax(np.abs(model - truth["markers"].positions)) < 1e-7
    obs = Markers(ms.names, model + [0.0, 0.001, 0.0], m.fps)
    r = ev.solve_marker_rms(m, ms, obs)
    assert r["marker_rms_mm"] == pytest.approx(1.0, abs=1e-9)
    p = np.array(obs.positions)
    p[:, 0] = np.nan  # gaps are skipped
    r = ev.solve_marker_rms(m, ms, Markers(ms.names, p, m.fps))
    assert r["marker_rms_mm"] == pytest.approx(1.0, abs=1e-9) and r["per_marker"][0]["rms_mm"] is None


def _output_from_truth(session, out):
    out.mkdir()
    t = session / "truth"
    shutil.copy(t / "calibration.toml", out / "calibration.toml")
    shutil.copy(t / "markers.trc", out / "markers.trc")
    shutil.copy(t / "motion.bvh", out / "motion.bvh")


def test_evaluate_files_and_cli(session, tmp_path, capsys, truth):
    out = tmp_path / "output"
    _output_from_truth(session, out)
    # perturb: camera centres all moved by 3 mm along x; markers 0.5 mm off
    rig = truth["rig"]
    d = np.array([0.003, 0.0, 0.0])
    tv = rig.tvec - np.einsum("cij,j->ci", rig.R, d)
    write_calibration(out / "calibration.toml", _rig(rig, tvec=tv), {"units": "m", "up": "z"}, overwrite=True)
    tm = truth["markers"]
    write_trc(out / "markers.trc", _markers_like(tm, np.array(tm.positions) + [0, 0.0005, 0]), overwrite=True)
    r = ev.evaluate(out, session / "truth")
    s = r["summary"]
    assert s["centre_mm_max"] == pytest.approx(3.0, abs=1e-6)
    assert s["aligned_centre_mm_max"] < 1e-6  # a pure translation of the world
    assert s["marker_rmse_mm"] == pytest.approx(0.5, abs=1e-4)
    assert s["completeness"] == 1.0 and s["label_accuracy"] == 1.0
    assert s["joint_position_mm"] < 1e-4 and s["joint_angle_rmse_deg"] < 1e-3
    assert s["marker_rms_mm"] == pytest.approx(0.5, abs=2e-4)  # solve RMS vs the output markers
    assert r["markers"]["completeness_basis"] == "seen by >= 2 cameras"
    # the session folder as TRUTH_DIR, and text / JSON output
    assert main(["eval", str(out), "--truth", str(session)]) == 0
    text = capsys.readouterr().out
    assert "camera centre error" in text and "3D marker RMSE" in text
    assert main(["eval", str(out), "--truth", str(session / "truth"), "--json"]) == 0
    js = json.loads(capsys.readouterr().out)
    assert js["summary"]["centre_mm_max"] == pytest.approx(3.0, abs=1e-6)


def test_evaluate_partial_output_and_errors(session, tmp_path, capsys):
    out = tmp_path / "output"
    out.mkdir()
    shutil.copy(session / "truth" / "calibration.toml", out / "calibration.toml")
    r = ev.evaluate(out, session / "truth")
    assert r["calibration"] is not None and r["markers"] is None and "markers" in r["skipped"]
    assert main(["eval", str(tmp_path / "nope"), "--truth", str(session)]) == 1
    assert "no such output folder" in capsys.readouterr().err
    assert main(["eval", str(out), "--truth", str(tmp_path)]) == 1
    assert "no truth files" in capsys.readouterr().err


def test_outputs_in_another_world_frame_are_also_judged_aligned(session, tmp_path, truth):
    """Calibration, markers and motion all in a world turned 5 degrees and moved 12 cm (a floor frame
    found wrong): the raw numbers say so, the aligned ones show the reconstruction and solve are exact."""
    from mocap.motion import Motion

    rig, tm, m = truth["rig"], truth["markers"], truth["motion"]
    Q = quat_to_matrix(quat_from_axis_angle([0, 0, 1], 5.0, degrees=True))
    t = np.array([0.1, -0.05, 0.07])
    R_est = rig.R @ Q
    C_est = (rig.centers - t) @ Q
    out = tmp_path / "output"
    out.mkdir()
    write_calibration(out / "calibration.toml", _rig(rig, R_est, -np.einsum("cij,cj->ci", R_est, C_est)),
                      {"units": "m", "up": "z"})
    write_trc(out / "markers.trc", _markers_like(tm, (np.array(tm.positions) - t) @ Q))
    sk = m.skeleton
    assert list(sk.position_joints) == [0] and list(sk.roots) == [0]
    rot = np.array(m.rotations)
    rot[:, 0] = quat_mul(quat_from_matrix(Q.T), rot[:, 0])
    pos = np.array(m.positions)
    pos[:, 0] = (pos[:, 0] - t) @ Q
    write_bvh(Motion(sk, rot, pos, m.frame_time), out / "motion.bvh")
    s = ev.evaluate(out, session)["summary"]
    assert s["centre_mm_max"] > 50 and s["completeness"] < 0.5 and s["joint_position_mm"] > 50
    assert s["aligned_centre_mm_max"] < 1e-6
    assert s["aligned_marker_rmse_mm"] < 1e-4 and s["aligned_completeness"] == 1.0
    assert s["aligned_label_accuracy"] == 1.0 and s["aligned_ghost_fraction"] == 0.0
    assert s["aligned_joint_position_mm"] < 1e-3 and s["aligned_joint_angle_rmse_deg"] < 1e-3

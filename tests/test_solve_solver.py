"""`mocap.solve.solve`: accuracy on synthetic truth, gaps, filled segments, units, bad input, report."""

from __future__ import annotations

import json

import numpy as np
import pytest

from mocap.errors import MocapError
from mocap.markerset import Markers, MarkerSet
from mocap.synth.markers import marker_trajectories
from mocap.synth.motions import make_motion
from mocap.synth.subject import subject_markerset, subject_skeleton
from tests.conftest import shared_bvh_files

NOISE = 0.001  # m per axis


@pytest.fixture(scope="module")
def subject():
    return subject_skeleton(), subject_markerset()


@pytest.fixture(scope="module")
def walk():
    return make_motion("walk", duration=0.5)  # 61 frames: one compiled batch shape (64)


def noisy(truth: Markers, seed=0, sigma=NOISE) -> Markers:
    rng = np.random.default_rng(seed)
    return Markers(truth.names, truth.positions + rng.normal(0.0, sigma, truth.positions.shape), truth.rate)


def joint_error(result, truth_motion) -> np.ndarray:
    return np.linalg.norm(result.motion.world_positions() - truth_motion.world_positions(), axis=-1)


@pytest.fixture(scope="module")
def walk_result(subject, walk):
    from mocap.solve import solve

    sk, ms = subject
    take = noisy(marker_trajectories(walk, ms))
    return take, solve(take, sk, ms)


def test_walk_accuracy_and_report(walk_result, walk, subject):
    take, res = walk_result
    sk, ms = subject
    err = joint_error(res, walk)
    assert err.mean() < 2e-3, err.mean()
    truth = marker_trajectories(walk, ms).positions
    noise_rms = np.sqrt(np.mean(np.sum((take.positions - truth) ** 2, axis=-1)))
    rep = res.report
    assert rep["marker_rms_m"] < 1.1 * noise_rms
    assert rep["frames"] == walk.n_frames and len(rep["per_frame"]["rms_m"]) == walk.n_frames
    assert set(rep["per_marker"]) == set(ms.names)
    assert rep["frames_not_converged"] == [] and rep["iterations"]["max"] <= 60
    assert rep["initial"] == "segment-frames"
    assert res.timings["solve_s"] > 0 and "compile_s" in res.timings
    json.dumps(rep)  # JSON-serialisable
    assert res.motion.skeleton is res.skeleton and res.motion.n_frames == walk.n_frames
    # Hinge knees stay hinges: a rotation about the file's X axis (library X) only.
    knee = sk.index("LeftLeg")
    assert np.abs(res.motion.rotations[:, knee, 2:]).max() < 1e-9


def test_gaps_nan_inf_and_filled_segment(subject, walk):
    from mocap.solve import solve

    sk, ms = subject
    take = noisy(marker_trajectories(walk, ms), seed=1)
    pos = take.positions.copy()
    rng = np.random.default_rng(2)
    # 10 % of marker-frames missing, in runs of 3 to 12 frames.
    F, M = pos.shape[:2]
    missing = np.zeros((F, M), bool)
    while missing.mean() < 0.10:
        m, s, n = rng.integers(M), rng.integers(F), rng.integers(3, 13)
        missing[s:s + n, m] = True
    pos[missing] = np.nan
    pos[5, 3] = np.inf  # inf is a gap too
    fin = ms.index("LFIN")  # the only marker on LeftHand: the segment has no markers in 20..29
    pos[20:30, fin] = np.nan
    res = solve(Markers(take.names, pos, take.rate), sk, ms)
    err = joint_error(res, walk)
    assert err.mean() < 3e-3, err.mean()
    rep = res.report
    filled = rep["segments_filled"]
    assert "LeftHand" in filled and set(range(21, 31)) <= set(filled["LeftHand"])
    assert set(range(21, 31)) <= set(rep["frames_flagged"])
    assert np.isfinite(res.motion.rotations).all()
    # The hand is interpolated from its neighbours: its rotation changes smoothly across the gap.
    hand = sk.index("LeftHand")
    q = res.motion.rotations[18:33, hand]
    steps = np.degrees(2 * np.arccos(np.clip(np.abs(np.sum(q[1:] * q[:-1], axis=-1)), 0, 1)))
    assert steps.max() < 3.0


def test_ignored_and_absent_markers_warned(subject, walk):
    from mocap.solve import solve

    sk, ms = subject
    take = noisy(marker_trajectories(walk, ms), seed=3)
    extra = np.concatenate([take.positions, take.positions[:, :1] + 0.1], axis=1)
    names = take.names + ("EXTRA1",)
    keep = [i for i, n in enumerate(names) if n != "RFIN"]
    res = solve(Markers(tuple(names[i] for i in keep), extra[:, keep], take.rate), sk, ms)
    assert res.report["ignored_markers"] == ["EXTRA1"]
    assert res.report["absent_markers"] == ["RFIN"]
    assert any("EXTRA1" in w for w in res.report["warnings"])
    assert joint_error(res, walk).mean() < 2e-3


def test_missing_joint_is_an_error(subject, walk):
    from mocap.solve import solve

    sk, ms = subject
    bad = MarkerSet(ms.names, ms.joints[:-1] + ("LeftPinky",), ms.offsets, ms.weights, ms.name)
    with pytest.raises(MocapError, match="LeftPinky"):
        solve(marker_trajectories(walk, ms), sk, bad)


def test_unit_mismatch_is_an_error(subject, walk):
    from mocap.solve import solve

    sk, ms = subject
    take = marker_trajectories(walk, ms)
    as_if_cm_read_as_mm = Markers(take.names, take.positions * 10.0, take.rate)  # 10x too large
    with pytest.raises(MocapError, match="same units"):
        solve(as_if_cm_read_as_mm, sk, ms)


def test_skeleton_in_cm_y_up_round_trips(subject, walk):
    """A skeleton handed over in cm, Y-up: solved inside in metres, Z-up, returned in cm, Y-up."""
    from mocap.motion import change_units, change_up
    from mocap.solve import solve

    sk, ms = subject
    take = noisy(marker_trajectories(walk, ms), seed=4)
    sk_cm = change_up(change_units(walk, "cm"), "y").skeleton
    res = solve(take, sk_cm, ms)
    assert res.skeleton.units == "cm" and res.skeleton.up == "y"
    back = change_up(change_units(res.motion, "m"), "z")
    err = np.linalg.norm(back.world_positions() - walk.world_positions(), axis=-1)
    assert err.mean() < 2e-3


@pytest.mark.slow
@pytest.mark.parametrize("name", ["walk", "jumping-jacks"])
def test_quality_bars_full_takes(subject, name):
    from mocap.solve import solve

    sk, ms = subject
    motion = make_motion(name, duration=4.0)
    truth = marker_trajectories(motion, ms)
    take = noisy(truth, seed=5)
    res = solve(take, sk, ms)  # defaults: a 15-frame temporal prior
    assert res.report["smoothing_window"] == 15
    err = joint_error(res, motion)
    assert err.mean() < 2e-3
    from tests.test_solve_ik import angle_errors

    swing, twist, observed = angle_errors(sk, ms, res.motion.rotations, motion.rotations)
    assert np.sqrt(np.mean(swing[:, observed] ** 2)) < 1.0
    noise_rms = np.sqrt(np.mean(np.sum((take.positions - truth.positions) ** 2, axis=-1)))
    assert res.report["marker_rms_m"] < 1.1 * noise_rms


@pytest.mark.slow
@pytest.mark.skipif(not shared_bvh_files(), reason="real-data folder ../shared/data/bvh is absent")
@pytest.mark.parametrize("path", shared_bvh_files()[:3], ids=lambda p: p.stem)
def test_real_takes_solve_back(path):
    from mocap.io.bvh import read_bvh
    from mocap.solve import solve
    from mocap.synth.markers import place_markers

    motion = read_bvh(path)
    motion = motion.replace(rotations=motion.rotations[:600], positions=motion.positions[:600])
    ms = place_markers(motion.skeleton, seed=0)
    take = noisy(marker_trajectories(motion, ms), seed=6)
    res = solve(take, motion.skeleton, ms)
    from mocap.synth.markers import segment_joints

    err = joint_error(res, motion)[:, segment_joints(motion.skeleton)]  # not the floor trajectory node
    assert err.mean() < 1e-3, err.mean()


def test_rest_pose_fallback_start(subject, walk):
    """Without the segment-frames initial solution: the rest pose, warm-started chunk by chunk."""
    from mocap.solve import SolveOptions, solve

    sk, ms = subject
    take = noisy(marker_trajectories(walk, ms), seed=7)
    res = solve(take, sk, ms, options=SolveOptions(initial="rest", smooth_window=0))
    assert res.report["initial"].startswith("rest pose")
    assert joint_error(res, walk).mean() < 2e-3
    assert res.report["frames_not_converged"] == []


def test_savgol_matches_scipy():
    """The temporal pass's numpy Savitzky-Golay (cubic, mode "interp") against scipy's."""
    from scipy.signal import savgol_filter

    from mocap.solve.solver import _savgol_cubic

    rng = np.random.default_rng(0)
    for n, w in [(1201, 15), (5, 5), (16, 15), (40, 7)]:
        x = rng.normal(size=(n, 3, 4)).cumsum(axis=0)
        ref = savgol_filter(x, w, 3, axis=0, mode="interp")
        assert np.abs(_savgol_cubic(x, w) - ref).max() < 1e-11 * max(1.0, np.abs(ref).max())

"""The initial solution (mocap.solve.segment_frames) against the synthetic subject's exact ground truth."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from mocap.markerset import Markers
from mocap.motion import change_units
from mocap.rotations import quat_angle
from mocap.solve._segment_math import axis_rotation, best_axis_angle, best_rotation, kabsch
from mocap.solve.segment_frames import channel_axes, initial_motion, initial_motion_with_flags
from mocap.synth.markers import marker_trajectories, place_markers
from mocap.synth.motions import make_motion
from mocap.synth.subject import subject_markerset, subject_skeleton

SK = subject_skeleton()
MS = subject_markerset()
DIRECT = ("Hips", "Spine2", "Head", "LeftForeArm", "RightForeArm")  # >= 3 markers in Plug-in Gait


def _noisy(motion, markerset, sigma=0.001, seed=0):
    mk = marker_trajectories(motion, markerset)
    rng = np.random.default_rng(seed)
    return Markers(mk.names, mk.positions + rng.normal(scale=sigma, size=mk.positions.shape), mk.rate)


def _errors(solved, truth):
    wq, wp = solved.forward_kinematics()
    tq, tp = truth.forward_kinematics()
    return np.linalg.norm(wp - tp, axis=-1), np.degrees(quat_angle(wq, tq))


# ------------------------------------------------------------------------------------ closed-form fits


@settings(max_examples=30, deadline=None)
@given(st.integers(0, 2**31 - 1), st.integers(3, 8))
def test_best_rotation_matches_svd_kabsch(seed, k):
    rng = np.random.default_rng(seed)
    r = Rotation.random(random_state=seed)
    a = rng.normal(size=(k, 3))
    y = r.apply(a) + rng.normal(scale=0.05, size=(k, 3))
    w = rng.uniform(0.2, 2.0, k)
    S = (a * w[:, None]).T @ y
    got = best_rotation(S[None])[0]
    # Reference: scipy's weighted alignment (Kabsch by SVD), no centring.
    ref, _ = Rotation.align_vectors(y, a, weights=w)
    assert np.allclose(got, ref.as_matrix(), atol=1e-8)
    assert np.isclose(np.linalg.det(got), 1.0)


def test_best_rotation_exact_and_batched():
    rng = np.random.default_rng(1)
    r = Rotation.random(500, random_state=2).as_matrix()
    a = rng.normal(size=(500, 4, 3))
    a -= a.mean(axis=1, keepdims=True)  # centred: a rank-3 or rank-2 cross-covariance
    y = np.einsum("fij,fkj->fki", r, a)
    got = best_rotation(np.einsum("fki,fkj->fij", a, y))
    assert np.abs(got - r).max() < 1e-7
    # Three centred points: rank 2, still unique.
    a3 = a[:, :3] - a[:, :3].mean(axis=1, keepdims=True)
    y3 = np.einsum("fij,fkj->fki", r, a3)
    good = np.linalg.svd(a3, compute_uv=False)[:, 1] > 0.05
    got3 = best_rotation(np.einsum("fki,fkj->fij", a3, y3))
    assert np.abs(got3 - r)[good].max() < 1e-6


def test_best_axis_angle_and_kabsch():
    rng = np.random.default_rng(3)
    axis = rng.normal(size=(200, 3))
    axis /= np.linalg.norm(axis, axis=1, keepdims=True)
    theta = rng.uniform(-np.pi, np.pi, 200)
    r = axis_rotation(axis, theta)
    assert np.allclose(r, Rotation.from_rotvec(axis * theta[:, None]).as_matrix(), atol=1e-12)
    a = rng.normal(size=(200, 3, 3))
    y = np.einsum("fij,fkj->fki", r, a)
    got = best_axis_angle(np.einsum("fki,fkj->fij", a, y), axis)
    assert np.allclose(np.angle(np.exp(1j * (got - theta))), 0, atol=1e-10)
    t = rng.normal(size=(200, 3))
    local = rng.normal(size=(5, 3))
    w = np.ones((200, 5))
    w[:, 4] = 0  # a missing point, its position garbage
    world = np.einsum("fij,kj->fki", r, local) + t[:, None]
    world[:, 4] = 1e3
    rr, tt, wsum = kabsch(local, world, w)
    assert np.allclose(rr, r, atol=1e-9) and np.allclose(tt, t, atol=1e-9) and np.all(wsum == 4)


def test_channel_axes_in_library_frame():
    assert np.allclose(channel_axes(SK, SK.index("LeftLeg")), [[1, 0, 0]])  # knee: Xrotation
    assert np.allclose(channel_axes(SK, SK.index("LeftForeArm")), [[0, 0, 1], [1, 0, 0]])  # file Y = lib Z
    assert channel_axes(SK, SK.index("Hips")).shape == (3, 3)


# ------------------------------------------------------------------------------- the initial solution


@pytest.mark.parametrize("name,duration", [("walk", 3.0), ("jumping-jacks", 2.4), ("rom", 10.0)])
def test_initial_solution_on_plug_in_gait(name, duration):
    truth = make_motion(name, duration=duration)
    mk = _noisy(truth, MS)
    motion, flags = initial_motion_with_flags(mk, SK, MS)
    assert motion.rotations.shape == truth.rotations.shape and motion.frame_time == pytest.approx(1 / 120)
    assert np.allclose(np.linalg.norm(motion.rotations, axis=-1), 1.0)
    err, ang = _errors(motion, truth)
    # Measured (2 sweeps): 1.7-1.9 mm mean; toes (no markers) and the chest the largest.
    assert err.mean() < 2.5e-3, err.mean(axis=0)
    assert np.median(err) < 2.0e-3
    direct = [SK.index(n) for n in DIRECT]
    assert ang[:, direct].mean() < 1.5 and np.percentile(ang[:, direct], 99) < 4.0
    # Segments with 1-2 markers, settled by the sweeps: within a few degrees too (toes excluded: no
    # markers at all, rotation a guess).
    others = [j for j, n in enumerate(SK.names) if "ToeBase" not in n]
    assert ang[:, others].mean() < 2.0
    # Hinges stay hinges: the knee's local rotation is about x only.
    knee = motion.rotations[:, SK.index("LeftLeg")]
    assert np.abs(knee[:, 2:]).max() < 1e-9
    # Flags: every segment with markers is seen in every frame; the toes never are.
    toes = [SK.index("LeftToeBase"), SK.index("RightToeBase")]
    assert flags[:, toes].all()
    assert not np.delete(flags, toes, axis=1).any()


def test_three_markers_per_segment_noiseless_is_exact():
    truth = make_motion("walk", duration=1.0)
    ms = place_markers(SK, seed=3)
    mk = marker_trajectories(truth, ms)
    err, ang = _errors(initial_motion(mk, SK, ms), truth)
    assert err.max() < 1e-6 and ang.max() < 1e-4


def test_units_of_the_skeleton():
    truth = make_motion("walk", duration=1.0)
    mk = _noisy(truth, MS)
    sk_cm = change_units(truth, "cm").skeleton
    m_cm = initial_motion(mk, sk_cm, MS)
    m_m = initial_motion(mk, SK, MS)
    assert m_cm.skeleton.units == "cm"
    assert np.allclose(m_cm.positions, m_m.positions * 100, atol=1e-9)
    assert np.allclose(m_cm.rotations, m_m.rotations, atol=1e-9)


def test_gaps_are_filled_and_flagged():
    truth = make_motion("walk", duration=3.0)
    mk = _noisy(truth, MS, seed=1)
    pos = np.array(mk.positions)
    thigh = [mk.names.index(n) for n in ("LTHI", "LKNE")]
    pos[100:140, thigh] = np.nan  # the left thigh unseen for a third of a second
    pos[200:203] = np.nan  # nothing at all for three frames
    pos[250:260, [mk.names.index(n) for n in ("LASI", "RASI", "LPSI")]] = np.inf  # pelvis: one marker left
    gaps = Markers(mk.names, pos, mk.rate)
    motion, flags = initial_motion_with_flags(gaps, SK, MS)
    assert np.isfinite(motion.rotations).all() and np.isfinite(motion.positions).all()
    up = SK.index("LeftUpLeg")
    assert flags[100:140, up].all() and not flags[:100, up].any() and not flags[140:200, up].any()
    assert flags[200:203].all() and not flags[203:250, SK.index("Hips")].any()
    err, ang = _errors(motion, truth)
    # The thigh is still placed by the shank and foot markers below it (the sweeps).
    assert err[100:140].mean() < 5e-3 and ang[100:140, up].mean() < 7.0  # measured 3.7 mm, 4.8 deg
    # Empty frames are interpolated between their neighbours (a walk moves ~1 cm per frame).
    assert err[200:203].mean() < 0.02
    # A pelvis with one marker: the root from the fit of every other visible marker.
    assert err[250:260].mean() < 5e-3


def test_markers_missing_from_take_and_extra_markers():
    truth = make_motion("walk", duration=1.0)
    mk = _noisy(truth, MS)
    keep = [i for i, n in enumerate(mk.names) if n != "LFIN"]
    names = tuple(mk.names[i] for i in keep) + ("EXTRA",)
    pos = np.concatenate([mk.positions[:, keep], np.zeros((mk.n_frames, 1, 3))], axis=1)
    motion, flags = initial_motion_with_flags(Markers(names, pos, mk.rate), SK, MS)
    assert flags[:, SK.index("LeftHand")].all()
    err, _ = _errors(motion, truth)
    assert err.mean() < 3e-3


def test_rejects_a_y_up_skeleton():
    from mocap.motion import change_up

    truth = make_motion("walk", duration=0.5)
    mk = marker_trajectories(truth, MS)
    with pytest.raises(ValueError, match="Z-up"):
        initial_motion(mk, change_up(truth, "y").skeleton, MS)


@pytest.mark.parametrize("name", ["walk", "jumping-jacks"])
def test_ten_percent_of_marker_frames_missing_in_runs(name):
    truth = make_motion(name, duration=4.0)
    mk = _noisy(truth, MS, seed=2)
    rng = np.random.default_rng(3)
    pos = np.array(mk.positions)
    F, M = pos.shape[:2]
    miss = np.zeros((F, M), bool)
    while miss.mean() < 0.10:  # gaps of 5 to 40 frames on random markers
        m, s, n = rng.integers(M), rng.integers(F), rng.integers(5, 40)
        miss[s:s + n, m] = True
    pos[miss] = np.nan
    motion, flags = initial_motion_with_flags(Markers(mk.names, pos, mk.rate), SK, MS)
    err, _ = _errors(motion, truth)
    # Measured: 1.7 mm (walk) and 2.2 mm (jumping jacks) mean, against 1.6 and 1.9 without gaps.
    assert err.mean() < 3e-3 and np.median(err) < 2.2e-3
    own = [j for j in range(SK.n_joints) if "ToeBase" not in SK.names[j] and SK.names[j] in MS.joints]
    hidden = np.stack([miss[:, [i for i, jn in enumerate(MS.joints) if jn == SK.names[j]]].all(axis=1)
                       for j in own], axis=1)
    # Flagged exactly where all of a segment's markers are hidden; the root also where fewer than three
    # of its markers are seen (its pose then interpolated in time).
    root = own.index(SK.index("Hips"))
    assert np.array_equal(np.delete(flags[:, own], root, axis=1), np.delete(hidden, root, axis=1))
    pelvis = [i for i, jn in enumerate(MS.joints) if jn == "Hips"]
    assert np.array_equal(flags[:, SK.index("Hips")], (~miss[:, pelvis]).sum(axis=1) < 3)

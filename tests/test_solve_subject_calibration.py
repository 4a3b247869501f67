"""Subject calibration (mocap.solve.subject_calibration) and the functional methods against ground truth."""

from __future__ import annotations

import json

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from mocap.markerset import Markers
from mocap.motion import change_units
from mocap.skeleton import Skeleton
from mocap.solve._calib_functional import sara_axis, score_centre
from mocap.solve.segment_frames import initial_motion
from mocap.solve.subject_calibration import fit_subject
from mocap.synth.markers import marker_trajectories
from mocap.synth.motions import make_motion
from mocap.synth.subject import subject_markerset, subject_skeleton

SK = subject_skeleton()
MS = subject_markerset()
# Not observable with Plug-in Gait: no marker below the toe joints. The spine joints between the pelvis and
# the chest always move together in the synthetic takes, so the split between Spine and Spine1 is only weakly
# determined (their sum is well determined).
UNOBSERVED = ("LeftToeBase", "RightToeBase")
SPLIT = ("Spine", "Spine1")


def _noisy(motion, sigma=0.001, seed=0):
    mk = marker_trajectories(motion, MS)
    rng = np.random.default_rng(seed)
    return Markers(mk.names, mk.positions + rng.normal(scale=sigma, size=mk.positions.shape), mk.rate)


def _scaled(seed=7):
    f = np.random.default_rng(seed).uniform(0.9, 1.1, SK.n_joints)
    return Skeleton(SK.names, SK.parents, SK.offsets * f[:, None], SK.channels, SK.end_parents,
                    SK.end_offsets, SK.units, SK.up)


# ------------------------------------------------------------------------------------ SCoRE and SARA


def _two_segments(n, hinge, seed=0):
    rng = np.random.default_rng(seed)
    rp = Rotation.random(n, random_state=seed).as_matrix()
    tp = rng.normal(size=(n, 3))
    cp = np.array([0.05, -0.3, 0.1])  # the centre in the parent frame
    cc = np.array([-0.02, 0.2, 0.04])  # and in the child frame
    if hinge:
        axis = np.array([0.3, 0.9, -0.2])
        axis /= np.linalg.norm(axis)
        rel = Rotation.from_rotvec(rng.uniform(-1.5, 1.5, n)[:, None] * axis).as_matrix()
    else:
        rel = Rotation.from_rotvec(rng.uniform(-0.8, 0.8, (n, 3))).as_matrix()
    rc = np.matmul(rp, rel)
    tc = np.einsum("fij,j->fi", rp, cp) + tp - np.einsum("fij,j->fi", rc, cc)
    return rp, tp, rc, tc, cp, cc


def test_score_recovers_a_ball_joint_centre():
    rp, tp, rc, tc, cp, cc = _two_segments(200, hinge=False)
    gp, gc, rms, world, cond = score_centre(rp, tp, rc, tc)
    assert np.allclose(gp, cp, atol=1e-10) and np.allclose(gc, cc, atol=1e-10) and rms < 1e-10
    assert np.allclose(world, np.einsum("fij,j->fi", rp, cp) + tp, atol=1e-10) and cond > 0.05
    # With 1 mm noise on the child's origin: the centre within a millimetre.
    noisy = tc + np.random.default_rng(1).normal(scale=1e-3, size=tc.shape)
    gp, _, rms, _, _ = score_centre(rp, tp, rc, noisy)
    assert np.linalg.norm(gp - cp) < 1e-3 and 1e-3 < rms < 2.5e-3
    # A frame with weight 0 is ignored, however wrong.
    w = np.ones(200)
    w[5] = 0
    bad = tc.copy()
    bad[5] += 1.0
    assert np.allclose(score_centre(rp, tp, rc, bad, w)[0], cp, atol=1e-10)


def test_sara_recovers_a_hinge_axis():
    rp, tp, rc, tc, cp, cc = _two_segments(200, hinge=True)
    ap, ac, pp, pc, rms = sara_axis(rp, tp, rc, tc, prior=cp + 0.05 * np.array([0.3, 0.9, -0.2]) /
                                    np.linalg.norm([0.3, 0.9, -0.2]) + np.array([0.0, 0.0, 0.01]))
    axis = np.array([0.3, 0.9, -0.2]) / np.linalg.norm([0.3, 0.9, -0.2])
    assert abs(abs(ap @ axis) - 1) < 1e-10 and np.allclose(np.einsum("fij,j->fi", rp, ap),
                                                            np.einsum("fij,j->fi", rc, ac), atol=1e-10)
    # The point returned lies on the axis (the fixed points), nearest the prior.
    assert rms < 1e-10
    off = pp - cp
    assert np.linalg.norm(off - (off @ ap) * ap) < 1e-9 and abs(abs(off @ ap) - 0.05) < 0.011
    # SCoRE's system is singular along the axis: the conditioning says so.
    assert score_centre(rp, tp, rc, tc)[4] < 1e-6


# ------------------------------------------------------------------------------------ fit_subject


@pytest.fixture(scope="module")
def rom_fit():
    markers = _noisy(make_motion("rom"))
    bad = _scaled()
    return bad, fit_subject(markers, bad, MS)


def test_bone_lengths_after_calibration(rom_fit):
    bad, (sk, ms, report) = rom_fit
    truth = np.linalg.norm(SK.offsets, axis=1)
    before = np.linalg.norm(bad.offsets, axis=1)
    after = np.linalg.norm(sk.offsets, axis=1)
    assert sk.same_hierarchy(SK) and sk.channels == SK.channels and sk.units == "m"
    check = [j for j, n in enumerate(SK.names) if SK.parents[j] >= 0 and n not in UNOBSERVED + SPLIT]
    assert np.abs(before - truth)[check].max() > 0.015  # the test starts far off
    err = np.abs(after - truth)
    # Measured: at most 1.8 mm on these bones (scale seeds 1-4 and 7, noise seeds 0-2), most under 0.3 mm.
    assert err[check].max() < 3e-3, {SK.names[j]: round(1e3 * err[j], 2) for j in check}
    # The centres themselves, not only the lengths.
    off_err = np.linalg.norm(sk.offsets - SK.offsets, axis=1)
    assert np.median(off_err[check]) < 1.5e-3
    split = [SK.index(n) for n in SPLIT]
    assert abs(after[split].sum() - truth[split].sum()) < 3e-3
    assert err[split].max() < 6e-3  # measured 0.5-3.5 mm
    # Marker offsets (exact in this test) stay put; the report is JSON and complete.
    assert np.abs(ms.offsets - MS.offsets).max() < 5e-4
    json.dumps(report)
    assert report["marker_rms_mm_after"] < 1.6 < report["marker_rms_mm_before"]
    assert set(report["bones"]) == {n for j, n in enumerate(SK.names) if SK.parents[j] >= 0}
    assert report["joints"]["LeftToeBase"]["method"].startswith("not observed")
    assert "least squares" in report["joints"]["LeftLeg"]["method"]
    b = report["bones"]["LeftLeg"]
    assert abs(b["length_after_mm"] - 420.0) < 3
    assert abs(b["length_before_mm"] - 1e3 * before[SK.index("LeftLeg")]) < 1e-3


def test_solving_with_the_calibrated_skeleton(rom_fit):
    _, (sk, ms, _) = rom_fit
    truth = make_motion("walk", duration=2.0)
    mk = _noisy(truth, seed=3)
    solved = initial_motion(mk, sk, ms)
    reference = initial_motion(mk, SK, MS)
    wp = solved.world_positions()
    tp = truth.world_positions()
    err = np.linalg.norm(wp - tp, axis=-1)
    ref = np.linalg.norm(reference.world_positions() - tp, axis=-1)
    observed = [j for j, n in enumerate(SK.names) if n not in UNOBSERVED]
    # The initial solution on the calibrated skeleton is as good as on the true one, within a millimetre
    # (the spine split and the toe lengths differ).
    assert err[:, observed].mean() < ref[:, observed].mean() + 1e-3


def test_units_static_and_errors():
    # The take: a short walk (legs); the static trial: the first 12 s of a range-of-motion take (neck,
    # trunk, clavicles, shoulders), pooled with it for the frame selection.
    walk = _noisy(make_motion("walk", duration=3.0), seed=6)
    rom = make_motion("rom", duration=12.0)
    markers = _noisy(rom, seed=5)
    bad = _scaled(seed=11)
    bad_cm = change_units(rom.replace(skeleton=bad, positions=rom.positions), "cm").skeleton
    sk_cm, _, rep_cm = fit_subject(walk, bad_cm, MS, static=markers, max_frames=150, iterations=6)
    sk_m, _, rep_m = fit_subject(walk, bad, MS, static=markers, max_frames=150, iterations=6)
    assert sk_cm.units == "cm" and 20 < rep_m["static_frames"] < 150
    assert np.allclose(sk_cm.offsets, sk_m.offsets * 100, atol=1e-6)
    assert np.allclose(sk_cm.end_offsets, sk_m.end_offsets * 100, atol=1e-6)
    some = [SK.index(n) for n in ("Spine2", "Neck", "Head", "LeftArm", "RightArm", "LeftLeg", "RightLeg",
                                  "LeftUpLeg", "RightUpLeg")]
    err = np.abs(np.linalg.norm(sk_m.offsets, axis=1) - np.linalg.norm(SK.offsets, axis=1))
    assert err[some].max() < 3e-3, {SK.names[j]: round(1e3 * err[j], 2) for j in some}
    # What neither trial moves much does not drift away (measured: within 3.5 mm, the toes apart).
    assert np.delete(err, [0, SK.index("LeftToeBase"), SK.index("RightToeBase")]).max() < 0.01
    empty = Markers(markers.names, np.full((5, len(markers.names), 3), np.nan), markers.rate)
    with pytest.raises(ValueError, match="at least two frames"):
        fit_subject(empty, bad, MS)
    with pytest.raises(ValueError, match="iterations"):
        fit_subject(markers, bad, MS, iterations=0)


@pytest.mark.slow
@pytest.mark.parametrize("seed", [1, 2, 3, 4])
def test_bone_lengths_other_scalings(seed):
    """Measured (noise seed 0): every observed bone within 1.1 mm, Spine / Spine1 within 1 mm."""
    sk, _, _ = fit_subject(_noisy(make_motion("rom"), seed=seed), _scaled(seed), MS)
    err = np.abs(np.linalg.norm(sk.offsets, axis=1) - np.linalg.norm(SK.offsets, axis=1))
    check = [j for j, n in enumerate(SK.names) if SK.parents[j] >= 0 and n not in UNOBSERVED + SPLIT]
    assert err[check].max() < 3e-3
    assert err[[SK.index(n) for n in SPLIT]].max() < 6e-3


@pytest.mark.slow
def test_calibration_from_a_walk_calibrates_the_legs():
    """A walk moves hips, knees and ankles but hardly the clavicles, wrists or spine: the leg bones are
    calibrated from it (measured within 0.15 mm); the others are not the point of such a take (1-9 mm)."""
    sk, _, report = fit_subject(_noisy(make_motion("walk"), seed=4), _scaled(5), MS)
    legs = [SK.index(s + n) for s in ("Left", "Right") for n in ("UpLeg", "Leg", "Foot")]
    err = np.abs(np.linalg.norm(sk.offsets, axis=1) - np.linalg.norm(SK.offsets, axis=1))
    assert err[legs].max() < 3e-3
    assert report["marker_rms_mm_after"] < 1.6

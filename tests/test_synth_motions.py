"""Built-in motions (walk, jumping-jacks, rom), marker positions and automatic marker placement."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from conftest import shared_bvh_files

from mocap.errors import MocapError
from mocap.io.bvh import read_bvh, write_bvh
from mocap.markerset import MarkerSet
from mocap.motion import change_units, change_up
from mocap.rotations import quat_apply
from mocap.synth import motions as M
from mocap.synth.markers import (
    MARKER_RADIUS,
    marker_positions,
    marker_trajectories,
    place_markers,
    segment_axes,
    segment_joints,
)
from mocap.synth.subject import JOINT_LIMITS, joint_angles, limit_arrays, limit_violations, subject_markerset

SAMPLE = Path(__file__).resolve().parents[1] / "sample_data" / "walk.bvh"
FEET = ("LHEE", "LTOE", "RHEE", "RTOE")


@pytest.fixture(scope="module")
def ms():
    return subject_markerset()


@pytest.fixture(scope="module")
def presets():
    return {name: M.make_motion(name) for name in M.PRESETS}


def test_frames_and_rate():
    m = M.walk(2.0, 60)
    assert m.n_frames == 121 and m.frame_time == 1 / 60 and m.duration == pytest.approx(2.0)
    assert M.make_motion("rom").n_frames == 40 * 120 + 1
    with pytest.raises(ValueError, match="unknown motion"):
        M.make_motion("moonwalk")
    for bad in (0.0, -1.0, float("nan")):
        with pytest.raises(ValueError):
            M.walk(bad)
        with pytest.raises(ValueError):
            M.walk(1.0, bad)


@pytest.mark.parametrize("name", list(M.PRESETS))
def test_deterministic(name):
    a, b = M.make_motion(name, 3.0, 100), M.make_motion(name, 3.0, 100)
    assert a.rotations.tobytes() == b.rotations.tobytes() and a.positions.tobytes() == b.positions.tobytes()


@pytest.mark.parametrize("name", list(M.PRESETS))
def test_within_joint_limits(name, presets):
    m = presets[name]
    assert limit_violations(m.rotations, m.skeleton) == []
    assert np.all(np.isfinite(m.rotations)) and np.allclose(np.linalg.norm(m.rotations, axis=-1), 1)


def _jerk(p, fps):
    return np.linalg.norm(np.diff(p, 3, axis=0), axis=-1) * fps**3


@pytest.mark.parametrize("name", list(M.PRESETS))
def test_smooth(name, ms):
    """C2: the finite-difference jerk converges as the rate goes up (a jump in acceleration would make it
    grow with the rate), and stays bounded."""
    duration = 40.0 if name == "rom" else 4.4
    peaks = [_jerk(marker_positions(M.make_motion(name, duration, fps), ms), fps).max() for fps in (120, 480)]
    assert peaks[1] < 1.3 * peaks[0], peaks
    assert peaks[1] < 2e4, peaks  # m/s^3
    a = joint_angles(M.make_motion(name, duration, 480).rotations)[:, 1:]  # the root's yaw wraps round
    assert np.abs(np.diff(a, 3, axis=0)).max() * 480**3 < 3e6  # deg/s^3


def _runs(mask):
    idx = np.flatnonzero(mask)
    return [r for r in np.split(idx, np.flatnonzero(np.diff(idx) > 1) + 1) if r.size]


@pytest.mark.parametrize("name", list(M.PRESETS))
def test_feet_above_the_floor(name, presets, ms):
    m = presets[name]
    p = marker_positions(m, ms)
    assert p[..., 2].min() >= MARKER_RADIUS
    assert p[:, [ms.index(n) for n in FEET], 2].min() >= MARKER_RADIUS
    pts, _ = M.foot_points(m)
    assert pts[..., 2].min() > -1e-9  # heel, ball and toe tip never below z = 0


@pytest.mark.parametrize("name", ["walk", "jumping-jacks"])
def test_no_sliding_in_contact(name, presets):
    m = presets[name]
    pts, names = M.foot_points(m)
    period = 1.1 if name == "walk" else 1.2
    n_cycles = m.duration / period
    for k, label in enumerate(names):
        runs = _runs(pts[:, k, 2] < 1e-3)
        assert len(runs) >= n_cycles - 1, label  # every cycle has a contact
        slide = max(np.ptp(pts[r, k, :2], axis=0).max() for r in runs)
        assert slide < 0.02, f"{label} slides {slide * 100:.1f} cm"
    heel_l = pts[:, 0, 2] < 1e-3
    ball_l = pts[:, 1, 2] < 1e-3
    if name == "walk":
        stance = (heel_l | ball_l).mean()
        assert 0.55 < stance < 0.68  # stance is about 62 % of the stride
    else:
        airborne = (pts[..., 2] > 5e-3).all(axis=1)
        assert 0.3 < airborne.mean() < 0.6  # both feet leave the floor together


def test_walk_path(presets):
    m = presets["walk"]
    root = m.positions[:, 0]
    r = np.linalg.norm(root[:, :2], axis=1)
    assert np.all(np.abs(r - 1.75) < 0.05)  # on its circle round the origin
    speed = np.linalg.norm(np.diff(root[:, :2], axis=0), axis=1) * m.fps
    assert speed.mean() == pytest.approx(1.2, rel=0.05)
    a = joint_angles(m.rotations, m.skeleton)
    knee = a[:, m.skeleton.index("LeftLeg"), 0]
    assert knee.min() > 10 and knee.max() > 60  # never locked, flexed in swing
    assert 0.85 < root[:, 2].min() and root[:, 2].max() < 0.97


def test_rom_covers_each_joint(presets):
    m = presets["rom"]
    sk = m.skeleton
    a = joint_angles(m.rotations, sk)
    lo, hi = limit_arrays(sk)
    np.testing.assert_array_equal(m.rotations[:100], np.broadcast_to([1.0, 0, 0, 0], m.rotations[:100].shape))
    for j, name in enumerate(sk.names[1:], 1):
        free = hi[j] > lo[j]
        cover = np.ptp(a[:, j], axis=0)
        assert np.all(cover[free] >= 0.5 * (hi[j] - lo[j])[free]), (name, cover, lo[j], hi[j])
        if free.sum() == 3:  # ball joints: several axes at once (functional joint centres need it)
            moving = np.abs(np.diff(a[:, j], axis=0)) > 1e-3
            assert (moving.sum(axis=1) >= 2).sum() > m.fps, name
    assert np.all(m.positions == m.positions[0])  # the pelvis does not move
    assert set(JOINT_LIMITS) == set(sk.names)


def test_marker_positions_match_a_direct_computation(presets, ms):
    m = presets["jumping-jacks"]
    p = marker_positions(m, ms)
    idx = ms.check(m.skeleton)
    for f in (0, 77, m.n_frames - 1):
        wq, wp = M.Motion(m.skeleton, m.rotations[f:f + 1], m.positions[f:f + 1], 1.0).forward_kinematics()
        for k in (0, 10, 38):
            expect = wp[0, idx[k]] + quat_apply(wq[0, idx[k]], ms.offsets[k])
            np.testing.assert_allclose(p[f, k], expect, atol=1e-12)
    # Any units and up axis in: converted to metres, Z-up first.
    other = change_up(change_units(m, "cm"), "y")
    np.testing.assert_allclose(marker_positions(other, ms), p, atol=1e-9)
    traj = marker_trajectories(m, ms)
    assert traj.names == ms.names and traj.rate == pytest.approx(120.0) and traj.positions.shape == p.shape
    with pytest.raises(MocapError, match="does not have"):
        marker_positions(m, MarkerSet(("X",), ("Pelvis",), [[0, 0, 0]]))


@pytest.mark.parametrize("name", list(M.PRESETS))
def test_bvh_round_trip(name, ms, tmp_path):
    m = M.make_motion(name, 2.0)
    write_bvh(m, tmp_path / "m.bvh")
    back = read_bvh(tmp_path / "m.bvh")
    np.testing.assert_allclose(marker_positions(back, ms), marker_positions(m, ms), atol=1e-6)


def _check_placement(skeleton, placed, min_radius=0.03):
    sk_axes, _ = segment_axes(skeleton)
    segs = [skeleton.names[j] for j in segment_joints(skeleton)]
    assert set(placed.joints) == set(segs)
    for j in segs:
        idx = [i for i, jj in enumerate(placed.joints) if jj == j]
        assert len(idx) >= 3, j
        o = placed.offsets[idx]
        d = sk_axes[skeleton.index(j)]
        off_axis = np.linalg.norm(o - (o @ d)[:, None] * d, axis=1)
        assert off_axis.min() >= min_radius - 1e-9, j
        pair = np.linalg.norm(o[:, None] - o[None], axis=-1)[np.triu_indices(len(idx), 1)]
        assert pair.min() >= 0.03, j
        area = np.linalg.norm(np.cross(o[1] - o[0], o[2] - o[0]))
        assert area > 1e-4, j  # not collinear: a segment's pose is defined by its markers


def test_place_markers_on_the_sample_and_the_subject(ms):
    for motion in (read_bvh(SAMPLE), M.walk(1.0)):
        placed = place_markers(motion.skeleton, seed=1)
        _check_placement(motion.skeleton, placed)
        assert np.isfinite(marker_positions(motion, placed)).all()
    sk = M.walk(0.5).skeleton
    a, b, c = place_markers(sk, seed=3), place_markers(sk, seed=3), place_markers(sk, seed=4)
    assert a.offsets.tobytes() == b.offsets.tobytes() and a.names == b.names
    assert not np.allclose(a.offsets, c.offsets)
    assert len(place_markers(sk, per_segment=4)) == 4 * sk.n_joints
    with pytest.raises(ValueError):
        place_markers(sk, per_segment=2)


FILES = shared_bvh_files()


@pytest.mark.skipif(not FILES, reason="../shared/data/bvh is absent")
@pytest.mark.parametrize("path", FILES, ids=[f.name for f in FILES])
def test_place_markers_on_professional_takes(path):
    m = read_bvh(path)
    placed = place_markers(m.skeleton, seed=0)
    _check_placement(m.skeleton, placed)
    assert "joint_Root" not in placed.joints  # a floor-level trajectory node carries no markers
    p = marker_positions(m, placed)
    assert p.shape == (m.n_frames, len(placed), 3) and np.isfinite(p).all()
    # Markers stay with their segment: distance to the joint is constant over the take.
    idx = placed.check(m.skeleton)
    d = np.linalg.norm(p - m.world_positions()[:, idx], axis=-1)
    np.testing.assert_allclose(d, np.broadcast_to(np.linalg.norm(placed.offsets, axis=1), d.shape), atol=1e-9)

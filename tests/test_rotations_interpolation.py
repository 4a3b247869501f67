"""quat_slerp and the continuity helpers (quat_continuous, euler_continuous, quat_to_euler_continuous)."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation, Slerp

from mocap.rotations import (
    euler_continuous,
    quat_angle,
    quat_continuous,
    quat_from_axis_angle,
    quat_from_euler,
    quat_from_rotvec,
    quat_from_xyzw,
    quat_mul,
    quat_slerp,
    quat_to_euler,
    quat_to_euler_continuous,
    quat_to_matrix,
    quat_to_rotvec,
    quat_to_xyzw,
)

SETTINGS = settings(max_examples=50, deadline=None)
_float = st.floats(-1.0, 1.0, allow_nan=False, allow_infinity=False)


@st.composite
def unit_quat(draw):
    v = np.array(draw(st.tuples(_float, _float, _float, _float)))
    return v / np.linalg.norm(v) if np.linalg.norm(v) > 0.1 else np.array([1.0, 0, 0, 0])


def same_rotation(q1, q2, tol):
    d = np.minimum(np.abs(q1 - q2).max(axis=-1), np.abs(q1 + q2).max(axis=-1))
    return bool(np.all(d <= tol))


# ================================================================ slerp


@SETTINGS
@given(unit_quat(), unit_quat())
def test_slerp_endpoints(q0, q1):
    assert same_rotation(quat_slerp(q0, q1, 0.0), q0, 1e-14)
    assert same_rotation(quat_slerp(q0, q1, 1.0), q1, 1e-12)
    out = quat_slerp(q0, q1, np.linspace(0, 1, 7))
    assert out.shape == (7, 4)
    np.testing.assert_allclose(np.linalg.norm(out, axis=-1), 1.0, atol=1e-14)


@SETTINGS
@given(unit_quat(), unit_quat())
def test_slerp_constant_angular_speed(q0, q1):
    total = quat_angle(q0, q1)
    t = np.linspace(0.0, 1.0, 11)
    out = quat_slerp(q0, q1, t)
    steps = quat_angle(out[:-1], out[1:])
    np.testing.assert_allclose(steps, total / 10, atol=1e-12)
    np.testing.assert_allclose(quat_angle(q0, out), total * t, atol=1e-12)


@SETTINGS
@given(unit_quat(), unit_quat(), st.floats(0.0, 1.0))
def test_slerp_shortest_arc(q0, q1, t):
    if np.dot(q0, q1) > 0:
        q1 = -q1  # force dot < 0: the result must not take the long way round
    a = quat_slerp(q0, q1, t)
    b = quat_slerp(q0, -q1, t)
    assert same_rotation(a, b, 1e-12)
    total = quat_angle(q0, q1)
    assert total <= np.pi + 1e-15
    np.testing.assert_allclose(quat_angle(q0, a), t * total, atol=1e-12)
    np.testing.assert_allclose(quat_angle(a, q1), (1 - t) * total, atol=1e-12)


def test_slerp_shortest_arc_explicit():
    q0 = np.array([1.0, 0, 0, 0])
    q1 = -quat_from_axis_angle([0, 0, 1], 0.5)  # dot < 0, same rotation as +0.5 rad about z
    mid = quat_slerp(q0, q1, 0.5)
    assert same_rotation(mid, quat_from_axis_angle([0, 0, 1], 0.25), 1e-15)


@pytest.mark.parametrize("eps", [1e-12, 1e-15, 1e-9, 1e-6, 0.0])
def test_slerp_tiny_angles(eps):
    t = np.linspace(0, 1, 5)
    axis = np.array([0.0, 0.6, 0.8])
    # from the identity the result is representable to full relative precision
    out = quat_slerp(np.array([1.0, 0, 0, 0]), quat_from_rotvec(axis * eps), t)
    assert np.all(np.isfinite(out))
    np.testing.assert_allclose(quat_to_rotvec(out), np.outer(t, axis * eps), rtol=1e-13, atol=1e-300)
    # from a generic rotation: accurate to the absolute precision of its components
    q0 = quat_from_rotvec([0.3, -1.2, 0.7])
    q1 = quat_mul(q0, quat_from_rotvec(axis * eps))
    out = quat_slerp(q0, q1, t)
    assert np.all(np.isfinite(out))
    rel = quat_to_rotvec(quat_mul(q0 * [1, -1, -1, -1], out))
    np.testing.assert_allclose(rel, np.outer(t, axis * eps), atol=1e-15)
    np.testing.assert_allclose(quat_angle(q0, out), t * eps, atol=1e-15)
    np.testing.assert_allclose(np.linalg.norm(out, axis=-1), 1.0, atol=1e-15)


@SETTINGS
@given(unit_quat(), unit_quat())
def test_slerp_matches_scipy(q0, q1):
    t = np.linspace(0, 1, 9)
    rots = Rotation.from_quat(np.stack([quat_to_xyzw(q0), quat_to_xyzw(q1)]))
    want = quat_from_xyzw(Slerp([0.0, 1.0], rots)(t).as_quat())
    got = quat_slerp(q0, q1, t)
    if abs(abs(np.dot(q0, q1))) < 1e-6:
        return  # 180 degrees apart: the arc's direction is arbitrary
    assert same_rotation(got, want, 1e-10)


def test_slerp_broadcasting():
    rng = np.random.default_rng(2)
    q0 = rng.normal(size=(5, 3, 4))
    q1 = rng.normal(size=(3, 4))
    q0 /= np.linalg.norm(q0, axis=-1, keepdims=True)
    q1 /= np.linalg.norm(q1, axis=-1, keepdims=True)
    t = rng.uniform(size=(5, 1))
    out = quat_slerp(q0, q1, t)
    assert out.shape == (5, 3, 4)
    np.testing.assert_allclose(out[4, 2], quat_slerp(q0[4, 2], q1[2], t[4, 0]), atol=1e-15)
    assert quat_slerp(q0[0, 0], q1[0], 0.3).shape == (4,)


# ================================================================ quat_continuous


def test_quat_continuous_dots_non_negative():
    rng = np.random.default_rng(0)
    rv = np.cumsum(rng.normal(scale=0.3, size=(200, 6, 3)), axis=0)
    q = quat_from_rotvec(rv) * rng.choice([-1.0, 1.0], size=(200, 6, 1))
    out = quat_continuous(q)
    assert np.all(np.sum(out[1:] * out[:-1], axis=-1) >= 0)
    assert same_rotation(out, q, 0)
    np.testing.assert_array_equal(out[0], q[0])
    # frames along another axis
    out1 = quat_continuous(np.swapaxes(q, 0, 1), axis=1)
    np.testing.assert_array_equal(np.swapaxes(out1, 0, 1), out)
    np.testing.assert_array_equal(quat_continuous(np.swapaxes(q, 0, 1), axis=-2), out1)
    with pytest.raises(ValueError):
        quat_continuous(q, axis=-1)
    assert quat_continuous(q[:1]).shape == (1, 6, 4)


# ================================================================ euler continuity

SPIN_SEQS = ["ZXY", "XYZ", "zyx", "ZXZ", "yxy"]


@pytest.mark.parametrize("seq", SPIN_SEQS)
@pytest.mark.parametrize("axis", [0, 1, 2])
def test_720_degree_spin_is_a_ramp(seq, axis):
    deg = np.arange(0.0, 720.0 + 1e-9, 5.0)
    unit = np.eye(3)[axis]
    q = quat_from_axis_angle(unit, np.radians(deg))
    for degrees in (True, False):
        e = quat_to_euler_continuous(q, seq, degrees=degrees)
        e_deg = e if degrees else np.degrees(e)
        assert np.all(np.isfinite(e_deg))
        assert np.abs(np.diff(e_deg, axis=0)).max() <= 10.0
        # the same rotations
        back = quat_to_matrix(quat_from_euler(e_deg, seq, degrees=True))
        np.testing.assert_allclose(back, quat_to_matrix(q), atol=1e-12)
        letters = seq.lower()
        if (
            axis == "xyz".index(letters[0])
            or axis == "xyz".index(letters[1])
            or (axis == "xyz".index(letters[2]) and letters[0] != letters[2])
        ):
            # the spin is carried by one Euler angle: an exact ramp to 720, the others constant
            k = letters.index("xyz"[axis]) if letters[1] != "xyz"[axis] else 1
            np.testing.assert_allclose(e_deg[:, k], deg, atol=1e-9)
            others = np.delete(e_deg, k, axis=1)
            np.testing.assert_allclose(others, np.broadcast_to(others[:1], others.shape), atol=1e-9)
        else:
            # proper sequence spun about its unused axis: the middle angle carries the spin
            assert abs(abs(e_deg[-1, 1] - e_deg[0, 1]) - 720.0) < 1e-9


def test_720_spin_zxy_about_x_values():
    deg = np.arange(0.0, 721.0, 5.0)
    q = quat_from_axis_angle([1.0, 0, 0], np.radians(deg))
    e = quat_to_euler_continuous(q, "ZXY", degrees=True)
    np.testing.assert_allclose(e, np.stack([0 * deg, deg, 0 * deg], -1), atol=1e-9)


@pytest.mark.parametrize("seq", ["ZXY", "xyz", "ZYZ"])
def test_motion_through_gimbal_lock(seq):
    n = 241
    t = np.linspace(0.0, 1.0, n)
    proper = seq[0].lower() == seq[2].lower()
    # the middle angle sweeps across its singular value (hit exactly at the centre frame)
    mid = np.radians(-30 + 60 * t) if proper else np.radians(60 + 60 * t)
    a = np.radians(40 * np.sin(3 * t) + 10)
    c = np.radians(25 * t - 5)
    ang = np.stack([a, mid, c], -1)
    q = quat_from_euler(ang, seq)
    e = quat_to_euler_continuous(q, seq)
    assert np.all(np.isfinite(e))
    assert np.degrees(np.abs(np.diff(e, axis=0))).max() < 2.0
    np.testing.assert_allclose(quat_to_matrix(quat_from_euler(e, seq)), quat_to_matrix(q), atol=1e-9)
    # away from the lock the continuous result is the generating path itself (up to whole turns), on
    # the branch of the first frame (for the proper sequence that starts with a negative middle angle,
    # the canonical triple is (a + pi, -b, c + pi))
    ref = np.stack([a + np.pi, -mid, c + np.pi], -1) if proper else ang
    far = np.abs(np.degrees(mid) - (0 if proper else 90)) > 1.0
    turns = (e - ref)[far] / (2 * np.pi)
    np.testing.assert_allclose(turns, np.round(turns), atol=1e-9)


def test_motion_resting_in_gimbal_lock():
    # ZXY with the middle angle exactly at 90 degrees for 20 frames: there only a + c is observable, so
    # the generating motion keeps c fixed while locked; the result must then reproduce it exactly.
    n = 60
    a = np.radians(np.linspace(0, 50, n))
    b = np.radians(np.concatenate([np.linspace(60, 90, 20), np.full(20, 90.0), np.linspace(90, 60, 20)]))
    c = np.radians(np.concatenate([np.linspace(10, -5, 19), np.full(22, -5.0), np.linspace(-5, -30, 19)]))
    ang = np.stack([a, b, c], -1)
    q = quat_from_euler(ang, "ZXY")
    locked = np.abs(np.degrees(b) - 90) < 1e-6
    assert locked.sum() == 22
    np.testing.assert_array_equal(quat_to_euler(q, "ZXY")[locked, 2], 0.0)  # canonical: third angle 0
    e = quat_to_euler_continuous(q, "ZXY", degrees=True)
    assert np.all(np.isfinite(e))
    assert np.abs(np.diff(e, axis=0)).max() < 5.0
    np.testing.assert_allclose(e, np.degrees(ang), atol=1e-9)


def test_gimbal_frames_take_the_last_regular_third_angle():
    # in the lock the unobservable direction (a - c here) may drift; the third angle is frozen at its
    # last regular value and the first one absorbs the observable combination
    n = 30
    a = np.radians(np.linspace(0, 30, n))
    b = np.radians(np.concatenate([np.linspace(70, 90, 10), np.full(10, 90.0), np.linspace(90, 70, 10)]))
    c = np.radians(np.linspace(10, -20, n))
    q = quat_from_euler(np.stack([a, b, c], -1), "ZXY")
    e = quat_to_euler_continuous(q, "ZXY")
    assert np.all(np.isfinite(e))
    np.testing.assert_allclose(quat_to_matrix(quat_from_euler(e, "ZXY")), quat_to_matrix(q), atol=1e-9)
    locked = np.flatnonzero(np.abs(np.degrees(b) - 90) < 1e-6)
    np.testing.assert_allclose(e[locked, 2], e[locked[0] - 1, 2], atol=1e-12)
    np.testing.assert_allclose(e[locked, 0] + e[locked, 2], (a + c)[locked], atol=1e-9)


def test_starting_in_gimbal_lock_is_finite():
    b = np.radians(np.concatenate([np.full(5, 90.0), np.linspace(90, 70, 10)]))
    ang = np.stack([np.radians(np.linspace(0, 30, 15)), b, np.radians(np.linspace(-20, 20, 15))], -1)
    q = quat_from_euler(ang, "XYZ")
    e = quat_to_euler_continuous(q, "XYZ")
    assert np.all(np.isfinite(e))
    assert np.degrees(np.abs(np.diff(e, axis=0))).max() < 10.0
    np.testing.assert_allclose(quat_to_matrix(quat_from_euler(e, "XYZ")), quat_to_matrix(q), atol=1e-9)


@pytest.mark.parametrize("seq", ["ZXY", "xzy", "YXY", "zyz"])
@pytest.mark.parametrize("degrees", [False, True])
def test_euler_continuous_only_adds_whole_turns(seq, degrees):
    rng = np.random.default_rng(11)
    n, j = 300, 4
    proper = seq[0].lower() == seq[2].lower()
    # smooth paths away from gimbal lock, with outer angles winding several turns, then wrapped
    t = np.linspace(0, 1, n)[:, None]
    a = 4 * np.pi * t * rng.uniform(-2, 2, j) + rng.uniform(-np.pi, np.pi, j)
    c = -3 * np.pi * t * rng.uniform(-2, 2, j)
    b = (1.5 if proper else 0.0) + 0.8 * np.sin(5 * t + rng.uniform(0, 6, j))
    ang = np.stack([a, b, c], -1)
    wrapped = (ang + np.pi) % (2 * np.pi) - np.pi
    wrapped[..., 1] = b
    half = 180.0 if degrees else np.pi
    x = wrapped * (half / np.pi)
    out = euler_continuous(x, seq, degrees=degrees)
    turns = (out - x) / (2 * half)
    np.testing.assert_allclose(turns, np.round(turns), atol=1e-12)
    np.testing.assert_allclose(out * (np.pi / half), ang - (ang[:1] - wrapped[:1]), atol=1e-9)
    # frames along axis 1
    out1 = euler_continuous(np.swapaxes(x, 0, 1), seq, axis=1, degrees=degrees)
    np.testing.assert_array_equal(np.swapaxes(out1, 0, 1), out)


@pytest.mark.parametrize("seq", ["ZXY", "zxz"])
def test_euler_continuous_fixes_branch_and_wraps(seq):
    rng = np.random.default_rng(4)
    proper = seq[0].lower() == seq[2].lower()
    n = 200
    t = np.linspace(0, 1, n)
    b = (1.2 if proper else 0.2) + 0.3 * np.sin(4 * t)
    ang = np.stack([6 * np.pi * t, b, -5 * np.pi * t + 0.4], -1)
    # scramble: random branch per frame and random whole turns
    flip = rng.integers(0, 2, n).astype(bool)
    alt = np.stack([ang[:, 0] + np.pi, -ang[:, 1] if proper else np.pi - ang[:, 1], ang[:, 2] + np.pi], -1)
    scrambled = np.where(flip[:, None], alt, ang) + 2 * np.pi * rng.integers(-3, 4, (n, 3))
    scrambled[:, 1] = np.where(flip, alt[:, 1], ang[:, 1])  # keep the middle angle in its natural range
    np.testing.assert_allclose(quat_to_matrix(quat_from_euler(scrambled, seq)),
                               quat_to_matrix(quat_from_euler(ang, seq)), atol=1e-12)  # fmt: skip
    out = euler_continuous(scrambled, seq)
    assert np.degrees(np.abs(np.diff(out, axis=0))).max() < 10.0
    if not flip[0]:
        np.testing.assert_allclose(out - (scrambled[0] - ang[0]), ang, atol=1e-9)


def test_quat_to_euler_continuous_batched_and_matches_composition():
    rng = np.random.default_rng(8)
    rv = np.cumsum(rng.normal(scale=0.05, size=(100, 3, 3)), axis=0)
    q = quat_from_rotvec(rv)
    e = quat_to_euler_continuous(q, "ZXY")
    assert e.shape == (100, 3, 3)
    np.testing.assert_array_equal(e, euler_continuous(quat_to_euler(q, "ZXY"), "ZXY"))
    assert np.degrees(np.abs(np.diff(e, axis=0))).max() < 30.0
    np.testing.assert_allclose(quat_to_matrix(quat_from_euler(e, "ZXY")), quat_to_matrix(q), atol=1e-9)
    with pytest.raises(ValueError):
        euler_continuous(e, "ZXX")
    with pytest.raises(ValueError):
        euler_continuous(e, "ZXY", axis=2)


def test_euler_continuous_single_and_empty_frames():
    from mocap.rotations import euler_continuous, quat_to_euler_continuous

    one = np.array([[[0.1, 0.2, 0.3]]])
    np.testing.assert_array_equal(euler_continuous(one, "ZXY"), one)
    q = np.array([[[1.0, 0.0, 0.0, 0.0]]])
    assert quat_to_euler_continuous(q, "ZXY", axis=0).shape == (1, 1, 3)
    assert euler_continuous(np.zeros((0, 2, 3)), "XYZ").shape == (0, 2, 3)

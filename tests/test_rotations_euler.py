"""Euler angles in all 24 conventions against scipy, canonical ranges, gimbal lock, round trips."""

from __future__ import annotations

import itertools
import warnings

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from mocap.rotations import (
    euler_to_matrix,
    matrix_to_euler,
    quat_canonical,
    quat_from_euler,
    quat_from_xyzw,
    quat_mul,
    quat_to_euler,
    quat_to_matrix,
    quat_to_xyzw,
)

SEQS_LOWER = ["".join(p) for p in itertools.product("xyz", repeat=3) if p[0] != p[1] and p[1] != p[2]]
ALL_SEQS = SEQS_LOWER + [s.upper() for s in SEQS_LOWER]
assert len(ALL_SEQS) == 24
TAIT_BRYAN = [s for s in ALL_SEQS if s[0].lower() != s[2].lower()]
PROPER = [s for s in ALL_SEQS if s[0].lower() == s[2].lower()]
TOL = 1e-10
SETTINGS = settings(max_examples=40, deadline=None)

_angle = st.floats(-2 * np.pi, 2 * np.pi, allow_nan=False, allow_infinity=False)
angle_batches = st.lists(st.tuples(_angle, _angle, _angle), min_size=1, max_size=6).map(np.array)
_float = st.floats(-1.0, 1.0, allow_nan=False, allow_infinity=False)


@st.composite
def unit_quats(draw):
    n = draw(st.integers(1, 6))
    rows = []
    for _ in range(n):
        v = np.array(draw(st.tuples(_float, _float, _float, _float)))
        rows.append(v / np.linalg.norm(v) if np.linalg.norm(v) > 0.1 else np.array([1.0, 0, 0, 0]))
    return np.array(rows)


def wrapped(x):
    return (x + np.pi) % (2 * np.pi) - np.pi


def elementary_matrix(axis, angle):
    c, s = np.cos(angle), np.sin(angle)
    i, j = [(1, 2), (2, 0), (0, 1)][axis]
    m = np.eye(3)
    m[i, i] = m[j, j] = c
    m[j, i] = s
    m[i, j] = -s
    return m


def matrix_of(q):
    return quat_to_matrix(q)


# ---------------------------------------------------------------- conventions, spelled out


def test_convention_examples():
    a, b, c = 0.3, -0.7, 1.1
    rx, ry, rz = (lambda t, k=k: elementary_matrix(k, t) for k in range(3))
    # intrinsic 'ZXY': R = Rz(a) Rx(b) Ry(c); extrinsic 'xyz': R = Rz(c) Ry(b) Rx(a)
    np.testing.assert_allclose(euler_to_matrix([a, b, c], "ZXY"), rz(a) @ rx(b) @ ry(c), atol=1e-15)
    np.testing.assert_allclose(euler_to_matrix([a, b, c], "xyz"), rz(c) @ ry(b) @ rx(a), atol=1e-15)
    np.testing.assert_allclose(euler_to_matrix([a, b, c], "ZXZ"), rz(a) @ rx(b) @ rz(c), atol=1e-15)
    np.testing.assert_allclose(euler_to_matrix([a, b, c], "zxz"), rz(c) @ rx(b) @ rz(a), atol=1e-15)


@pytest.mark.parametrize("seq", ALL_SEQS)
def test_elementary_composition(seq):
    rng = np.random.default_rng(len(seq) + ord(seq[0]) + 7 * ord(seq[1]) + 31 * ord(seq[2]))
    ang = rng.uniform(-np.pi, np.pi, 3)
    mats = [elementary_matrix("xyz".index(ch.lower()), t) for ch, t in zip(seq, ang, strict=True)]
    want = mats[0] @ mats[1] @ mats[2] if seq.isupper() else mats[2] @ mats[1] @ mats[0]
    np.testing.assert_allclose(euler_to_matrix(ang, seq), want, atol=1e-14)


@pytest.mark.parametrize(
    "seq", ["XXY", "xyy", "XyZ", "xYz", "XY", "XYZX", "", "abc", "XYW", "x y", 123, None, ["X", "Y", "Z"]]
)
def test_invalid_sequences(seq):
    for fn, arg in [(quat_from_euler, np.zeros(3)), (quat_to_euler, np.array([1.0, 0, 0, 0]))]:
        with pytest.raises(ValueError, match="Euler sequence"):
            fn(arg, seq)
    with pytest.raises(ValueError, match="Euler sequence"):
        euler_to_matrix(np.zeros(3), seq)
    with pytest.raises(ValueError, match="Euler sequence"):
        matrix_to_euler(np.eye(3), seq)


# ---------------------------------------------------------------- against scipy, all 24 conventions


@pytest.mark.parametrize("seq", ALL_SEQS)
@SETTINGS
@given(angles=angle_batches)
def test_from_euler_matches_scipy(seq, angles):
    want = Rotation.from_euler(seq, angles).as_matrix()
    np.testing.assert_allclose(matrix_of(quat_from_euler(angles, seq)), want, atol=TOL)
    np.testing.assert_allclose(euler_to_matrix(angles, seq), want, atol=TOL)
    np.testing.assert_allclose(euler_to_matrix(np.degrees(angles), seq, degrees=True), want, atol=TOL)
    np.testing.assert_allclose(np.linalg.norm(quat_from_euler(angles, seq), axis=-1), 1.0, atol=1e-14)


@pytest.mark.parametrize("seq", ALL_SEQS)
@SETTINGS
@given(q=unit_quats())
def test_to_euler_matches_scipy(seq, q):
    got = quat_to_euler(q, seq)
    # always: finite, within the canonical ranges, and reproducing the rotation
    assert np.all(np.isfinite(got))
    assert np.all((got[..., [0, 2]] >= -np.pi) & (got[..., [0, 2]] <= np.pi))
    if seq in PROPER:
        assert np.all((got[..., 1] >= 0) & (got[..., 1] <= np.pi))
        margin = np.minimum(got[..., 1], np.pi - got[..., 1])
    else:
        assert np.all(np.abs(got[..., 1]) <= np.pi / 2)
        margin = np.pi / 2 - np.abs(got[..., 1])
    # within 1e-7 rad of gimbal lock the third angle is forced to 0, which costs up to ~margin
    err = np.abs(euler_to_matrix(got, seq) - matrix_of(q)).max(axis=(-1, -2))
    assert np.all(err <= TOL + np.where(margin <= 1e-7, 2 * margin, 0.0)), (err, margin)
    # away from gimbal lock the angles are unique: compare them to scipy's
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        want = Rotation.from_quat(quat_to_xyzw(q)).as_euler(seq)
    ok = margin > 1e-3
    np.testing.assert_allclose(wrapped(got - want)[ok], 0.0, atol=TOL)
    # matrix entry point and degrees
    np.testing.assert_allclose(wrapped(matrix_to_euler(matrix_of(q), seq) - got)[ok], 0.0, atol=TOL)
    deg = quat_to_euler(q, seq, degrees=True)
    np.testing.assert_allclose(np.radians(deg), got, atol=1e-13)


@pytest.mark.parametrize("seq", ALL_SEQS)
def test_to_euler_matches_scipy_dense(seq):
    rng = np.random.default_rng(sum(map(ord, seq)))
    q = rng.normal(size=(2000, 4))
    q /= np.linalg.norm(q, axis=-1, keepdims=True)
    got = quat_to_euler(q, seq)
    want = Rotation.from_quat(quat_to_xyzw(q)).as_euler(seq)
    np.testing.assert_allclose(wrapped(got - want), 0.0, atol=TOL)
    np.testing.assert_allclose(euler_to_matrix(got, seq), matrix_of(q), atol=TOL)


# ---------------------------------------------------------------- gimbal lock, every sequence


@pytest.mark.parametrize("seq", ALL_SEQS)
def test_gimbal_lock(seq):
    rng = np.random.default_rng(sum(map(ord, seq)) + 1)
    singular = [0.0, np.pi] if seq in PROPER else [np.pi / 2, -np.pi / 2]
    n = 50
    for mid in singular:
        for offset in [0.0, 1e-9, -1e-9, 5e-8]:
            outer = rng.uniform(-np.pi, np.pi, (2, n))
            ang = np.stack([outer[0], np.full(n, mid + offset), outer[1]], -1)
            if seq in PROPER and mid == 0.0:
                ang[:, 1] = abs(offset)
            if seq in PROPER and mid == np.pi:
                ang[:, 1] = np.pi - abs(offset)
            q = quat_from_euler(ang, seq)
            got = quat_to_euler(q, seq)
            assert np.all(np.isfinite(got))
            np.testing.assert_array_equal(got[:, 2], 0.0)
            np.testing.assert_allclose(got[:, 1], ang[:, 1], atol=1e-7)
            tol = 1e-9 if offset == 0.0 else 2 * abs(offset) + 1e-12
            np.testing.assert_allclose(euler_to_matrix(got, seq), euler_to_matrix(ang, seq), atol=tol)
            assert np.all(np.abs(got[:, 0]) <= np.pi)
            # also from an exactly singular matrix
            got_m = matrix_to_euler(euler_to_matrix(ang, seq), seq)
            assert np.all(np.isfinite(got_m))
            np.testing.assert_allclose(euler_to_matrix(got_m, seq), euler_to_matrix(ang, seq), atol=tol)
            # and in agreement with scipy's own choice (third angle 0)
            if offset == 0.0:
                with warnings.catch_warnings():
                    warnings.simplefilter("ignore")
                    want = Rotation.from_quat(quat_to_xyzw(q)).as_euler(seq)
                np.testing.assert_allclose(wrapped(got - want), 0.0, atol=1e-7)


@pytest.mark.parametrize("seq", ALL_SEQS)
def test_identity_and_axis_rotations(seq):
    e = quat_to_euler(np.array([1.0, 0, 0, 0]), seq)
    np.testing.assert_allclose(euler_to_matrix(e, seq), np.eye(3), atol=1e-15)
    for k in range(3):
        for t in [np.pi / 2, np.pi, -np.pi / 3]:
            q = np.zeros(4)
            q[0], q[k + 1] = np.cos(t / 2), np.sin(t / 2)
            got = quat_to_euler(q, seq)
            assert np.all(np.isfinite(got))
            np.testing.assert_allclose(euler_to_matrix(got, seq), matrix_of(q), atol=1e-12)


# ---------------------------------------------------------------- round trips


@pytest.mark.parametrize("seq", ALL_SEQS)
@SETTINGS
@given(angles=angle_batches)
def test_round_trip_euler_quat_euler_quat(seq, angles):
    q = quat_from_euler(angles, seq)
    e = quat_to_euler(q, seq)
    q2 = quat_from_euler(e, seq)
    margin = np.minimum(e[..., 1], np.pi - e[..., 1]) if seq in PROPER else np.pi / 2 - np.abs(e[..., 1])
    # same rotation (up to sign; within 1e-7 rad of gimbal lock forcing the third angle to 0 costs ~margin)
    d = np.minimum(np.abs(q2 - q).max(-1), np.abs(q2 + q).max(-1))
    assert np.all(d <= 1e-10 + np.where(margin <= 1e-7, margin, 0.0))
    # ... and the canonical triple is a fixed point
    e2 = quat_to_euler(q2, seq)
    np.testing.assert_allclose(euler_to_matrix(e2, seq), euler_to_matrix(e, seq), atol=1e-10)
    ok = margin > 1e-4
    np.testing.assert_allclose(wrapped(e2 - e)[ok], 0.0, atol=1e-9)


@pytest.mark.parametrize("seq", ["ZXY", "xyz", "ZYZ", "xzx"])
def test_canonical_angles_are_returned_unchanged(seq):
    rng = np.random.default_rng(3)
    n = 500
    if seq in PROPER:
        mid = rng.uniform(0.01, np.pi - 0.01, n)
    else:
        mid = rng.uniform(-np.pi / 2 + 0.01, np.pi / 2 - 0.01, n)
    ang = np.stack([rng.uniform(-np.pi, np.pi, n), mid, rng.uniform(-np.pi, np.pi, n)], -1)
    np.testing.assert_allclose(wrapped(quat_to_euler(quat_from_euler(ang, seq), seq) - ang), 0, atol=1e-11)
    deg = np.degrees(ang)
    back = quat_to_euler(quat_from_euler(deg, seq, degrees=True), seq, degrees=True)
    np.testing.assert_allclose((back - deg + 180) % 360 - 180, 0, atol=1e-9)


def test_batch_shapes_and_composition():
    rng = np.random.default_rng(5)
    ang = rng.uniform(-3, 3, (4, 5, 3))
    q = quat_from_euler(ang, "ZXY")
    assert q.shape == (4, 5, 4)
    assert quat_to_euler(q, "ZXY").shape == (4, 5, 3)
    assert euler_to_matrix(ang, "ZXY").shape == (4, 5, 3, 3)
    assert matrix_to_euler(euler_to_matrix(ang, "ZXY"), "ZXY").shape == (4, 5, 3)
    # intrinsic 'ZXY' == qz * qx * qy
    qz = quat_from_euler(np.stack([ang[..., 0], 0 * ang[..., 0], 0 * ang[..., 0]], -1), "ZXY")
    qx = quat_from_euler(np.stack([0 * ang[..., 0], ang[..., 1], 0 * ang[..., 0]], -1), "ZXY")
    qy = quat_from_euler(np.stack([0 * ang[..., 0], 0 * ang[..., 0], ang[..., 2]], -1), "ZXY")
    np.testing.assert_allclose(quat_mul(quat_mul(qz, qx), qy), q, atol=1e-15)
    # scalar-last interop
    want = Rotation.from_euler("ZXY", ang.reshape(-1, 3)).as_quat(canonical=True)
    np.testing.assert_allclose(quat_from_xyzw(want), quat_canonical(q.reshape(-1, 4)), atol=1e-14)

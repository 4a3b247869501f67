"""Quaternion and rotation-vector functions of mocap.rotations: scipy agreement and properties."""

from __future__ import annotations

import ast
import os
import pathlib
import subprocess
import sys

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from mocap.rotations import (
    __all__ as public_api,
)
from mocap.rotations import (
    quat_angle,
    quat_apply,
    quat_canonical,
    quat_conj,
    quat_exp,
    quat_from_axis_angle,
    quat_from_matrix,
    quat_from_rotvec,
    quat_from_xyzw,
    quat_identity,
    quat_inv,
    quat_log,
    quat_mul,
    quat_normalize,
    quat_to_axis_angle,
    quat_to_matrix,
    quat_to_rotvec,
    quat_to_xyzw,
)

TOL = 1e-10
SETTINGS = settings(max_examples=60, deadline=None)
ROOT = pathlib.Path(__file__).resolve().parents[1]

# ---------------------------------------------------------------- strategies and helpers

_float = st.floats(-1.0, 1.0, allow_nan=False, allow_infinity=False)


@st.composite
def unit_quats(draw, n=None):
    """(n, 4) unit quaternions (n drawn in 1..8 when None); near-zero draws become the identity."""
    n = draw(st.integers(1, 8)) if n is None else n
    rows = []
    for _ in range(n):
        v = np.array(draw(st.tuples(_float, _float, _float, _float)))
        rows.append(v / np.linalg.norm(v) if np.linalg.norm(v) > 0.1 else np.array([1.0, 0, 0, 0]))
    return np.array(rows)


@st.composite
def vectors(draw, n, scale=10.0):
    f = st.floats(-scale, scale, allow_nan=False, allow_infinity=False)
    return np.array([draw(st.tuples(f, f, f)) for _ in range(n)], dtype=float).reshape(n, 3)


def scipy_rot(q):
    return Rotation.from_quat(quat_to_xyzw(q))


def same_rotation(q1, q2, tol=TOL):
    """True where q1 and q2 are the same rotation (equal up to sign)."""
    d = np.minimum(np.abs(q1 - q2).max(axis=-1), np.abs(q1 + q2).max(axis=-1))
    return bool(np.all(d <= tol))


def axis_180_rotations():
    axes = [
        [1, 0, 0],
        [0, 1, 0],
        [0, 0, 1],
        [1, 1, 0],
        [1, 0, -1],
        [0, 1, 1],
        [1, 1, 1],
        [-1, 2, 0.5],
        [1e-9, 0, 1],
    ]
    axes = np.array(axes, dtype=float)
    axes /= np.linalg.norm(axes, axis=-1, keepdims=True)
    return axes * np.pi


# ---------------------------------------------------------------- module hygiene


def test_public_api_exported():
    import mocap.rotations as rot

    expected = {
        "quat_identity", "quat_mul", "quat_conj", "quat_inv", "quat_normalize", "quat_apply",
        "quat_to_matrix", "quat_from_matrix", "quat_from_xyzw", "quat_to_xyzw", "quat_canonical",
        "quat_angle", "quat_from_axis_angle", "quat_from_rotvec", "quat_to_rotvec", "quat_exp",
        "quat_log", "quat_to_axis_angle", "quat_from_euler", "quat_to_euler", "euler_to_matrix",
        "matrix_to_euler", "quat_slerp", "quat_continuous", "euler_continuous",
        "quat_to_euler_continuous",
    }  # fmt: skip
    assert expected <= set(public_api)
    for name in public_api:
        assert callable(getattr(rot, name))


def test_modules_import_only_numpy_at_top_level():
    allowed = {"numpy", "sys", "math", "__future__", "typing"}  # typing: loaded by numpy anyway (NamedTuple)
    for path in (ROOT / "mocap" / "rotations").glob("*.py"):
        tree = ast.parse(path.read_text())
        for node in tree.body:
            if isinstance(node, ast.Import):
                names = [a.name.split(".")[0] for a in node.names]
            elif isinstance(node, ast.ImportFrom):
                if node.module and node.module.startswith("mocap.rotations"):
                    continue
                names = [(node.module or "").split(".")[0]]
            else:
                continue
            assert set(names) <= allowed, f"{path.name} imports {names} at module level"


def test_import_does_not_import_jax():
    env = dict(os.environ, PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    code = (
        "import sys, numpy as np, mocap.rotations as r\n"
        "r.quat_to_euler_continuous(r.quat_from_rotvec(np.ones((3, 3))), 'ZXY')\n"
        "r.quat_slerp(r.quat_identity(), r.quat_from_rotvec([0, 0, 1.0]), 0.5)\n"
        "assert 'jax' not in sys.modules, 'jax imported'\n"
    )
    subprocess.run([sys.executable, "-c", code], check=True, env=env, cwd=ROOT)


# ---------------------------------------------------------------- basics, shapes, dtypes


def test_identity_shapes():
    assert quat_identity().shape == (4,)
    np.testing.assert_array_equal(quat_identity(), [1, 0, 0, 0])
    assert quat_identity(5).shape == (5, 4)
    q = quat_identity((2, 3))
    assert q.shape == (2, 3, 4) and q.dtype == np.float64
    assert np.all(q[..., 0] == 1) and np.all(q[..., 1:] == 0)


def test_broadcasting_and_dtypes():
    rng = np.random.default_rng(1)
    a = quat_normalize(rng.normal(size=(5, 1, 4)))
    b = quat_normalize(rng.normal(size=(3, 4)))
    ab = quat_mul(a, b)
    assert ab.shape == (5, 3, 4)
    np.testing.assert_allclose(ab[2, 1], quat_mul(a[2, 0], b[1]), atol=1e-15)
    v = rng.normal(size=(7, 1, 1, 3))
    assert quat_apply(ab, v).shape == (7, 5, 3, 3)
    assert quat_apply(a[0, 0], rng.normal(size=(0, 3))).shape == (0, 3)
    # integer input becomes float64, float32 stays float32
    assert quat_to_matrix(np.array([1, 0, 0, 0])).dtype == np.float64
    assert quat_mul([1, 0, 0, 0], [0, 1, 0, 0]).dtype == np.float64
    assert quat_to_matrix(np.array([1, 0, 0, 0], np.float32)).dtype == np.float32
    np.testing.assert_array_equal(quat_mul([1, 0, 0, 0], [0, 1, 0, 0]), [0, 1, 0, 0])


def test_hamilton_units():
    one, i, j, k = np.eye(4)
    np.testing.assert_array_equal(quat_mul(i, j), k)
    np.testing.assert_array_equal(quat_mul(j, k), i)
    np.testing.assert_array_equal(quat_mul(k, i), j)
    np.testing.assert_array_equal(quat_mul(j, i), -k)
    np.testing.assert_array_equal(quat_mul(i, i), -one)


def test_active_rotation_direction():
    q = quat_from_axis_angle([0, 0, 1], np.pi / 2)  # +90 degrees about z: x -> y
    np.testing.assert_allclose(quat_apply(q, [1.0, 0, 0]), [0, 1, 0], atol=1e-15)
    np.testing.assert_allclose(quat_to_matrix(q) @ [1.0, 0, 0], [0, 1, 0], atol=1e-15)
    np.testing.assert_allclose(q, [np.cos(np.pi / 4), 0, 0, np.sin(np.pi / 4)], atol=1e-15)


def test_xyzw_order():
    q = np.array([0.1, 0.2, 0.3, 0.4])
    np.testing.assert_array_equal(quat_to_xyzw(q), [0.2, 0.3, 0.4, 0.1])
    np.testing.assert_array_equal(quat_from_xyzw(quat_to_xyzw(q)), q)


# ---------------------------------------------------------------- against scipy


@SETTINGS
@given(unit_quats())
def test_to_matrix_matches_scipy(q):
    np.testing.assert_allclose(quat_to_matrix(q), scipy_rot(q).as_matrix(), atol=TOL)


@SETTINGS
@given(unit_quats())
def test_from_matrix_matches_scipy(q):
    m = scipy_rot(q).as_matrix()
    got = quat_from_matrix(m)
    want = quat_canonical(quat_from_xyzw(Rotation.from_matrix(m).as_quat()))
    assert np.all(got[..., 0] >= 0)
    assert same_rotation(got, want)
    np.testing.assert_allclose(np.linalg.norm(got, axis=-1), 1.0, atol=TOL)


def test_from_matrix_180_degrees_and_near_identity():
    rv = np.concatenate(
        [
            axis_180_rotations(),
            axis_180_rotations() * (1 - 1e-9),
            axis_180_rotations() * 1e-9,
            axis_180_rotations() * 1e-14,
            np.zeros((1, 3)),
        ]
    )
    r = Rotation.from_rotvec(rv)
    got = quat_from_matrix(r.as_matrix())
    assert np.all(np.isfinite(got))
    assert same_rotation(got, quat_from_xyzw(r.as_quat()))
    np.testing.assert_allclose(quat_to_matrix(got), r.as_matrix(), atol=TOL)
    assert np.all(got[..., 0] >= 0)


@SETTINGS
@given(unit_quats(), st.floats(1e-12, np.pi))
def test_rotvec_matches_scipy(q, angle):
    r = scipy_rot(q)
    np.testing.assert_allclose(quat_to_rotvec(q), r.as_rotvec(), atol=TOL)
    # build a rotation vector of a chosen angle (tiny ones included) from the quaternion's axis
    norm = np.linalg.norm(q[..., 1:], axis=-1, keepdims=True)
    axis = np.where(norm > 1e-6, q[..., 1:] / np.maximum(norm, 1e-6), [1.0, 0.0, 0.0])
    rv = axis * angle
    want = quat_from_xyzw(Rotation.from_rotvec(rv).as_quat())
    assert same_rotation(quat_from_rotvec(rv), want)
    back = quat_to_rotvec(quat_from_rotvec(rv))
    if angle > np.pi - 1e-9:  # at pi, r and -r are the same rotation: either may come back
        back = np.where(np.sum(back * rv, axis=-1, keepdims=True) < 0, -back, back)
    np.testing.assert_allclose(back, rv, atol=TOL, rtol=1e-12)


def test_rotvec_tiny_and_pi():
    for eps in [0.0, 1e-300, 1e-20, 1e-12, 1e-8, 1e-5, 9.99e-4, 1e-3, 1.01e-3, 1e-2]:
        rv = np.array([eps, -2 * eps, 0.5 * eps])
        q = quat_from_rotvec(rv)
        want = quat_from_xyzw(Rotation.from_rotvec(rv).as_quat())
        np.testing.assert_allclose(q, want, atol=1e-16, rtol=1e-14)
        np.testing.assert_allclose(quat_to_rotvec(q), rv, atol=1e-300, rtol=1e-13)
    rv = axis_180_rotations()
    back = quat_to_rotvec(quat_from_rotvec(rv))
    # at exactly pi the sign of the rotation vector is ambiguous
    assert np.all(np.minimum(np.abs(back - rv), np.abs(back + rv)).max(axis=-1) < 1e-12)
    assert quat_exp is quat_from_rotvec and quat_log is quat_to_rotvec


@SETTINGS
@given(unit_quats(), unit_quats())
def test_mul_matches_scipy_composition(a, b):
    n = min(len(a), len(b))
    a, b = a[:n], b[:n]
    want = quat_from_xyzw((scipy_rot(a) * scipy_rot(b)).as_quat())
    assert same_rotation(quat_mul(a, b), want)
    np.testing.assert_allclose(
        quat_to_matrix(quat_mul(a, b)), quat_to_matrix(a) @ quat_to_matrix(b), atol=TOL
    )


@SETTINGS
@given(unit_quats(n=4), vectors(4))
def test_apply_matches_scipy(q, v):
    np.testing.assert_allclose(quat_apply(q, v), scipy_rot(q).apply(v), atol=TOL * 10)
    np.testing.assert_allclose(quat_apply(q, v), np.einsum("nij,nj->ni", quat_to_matrix(q), v), atol=1e-9)


@SETTINGS
@given(unit_quats(), unit_quats())
def test_angle_matches_scipy(a, b):
    n = min(len(a), len(b))
    a, b = a[:n], b[:n]
    np.testing.assert_allclose(quat_angle(a), scipy_rot(a).magnitude(), atol=TOL)
    want = (scipy_rot(a).inv() * scipy_rot(b)).magnitude()
    np.testing.assert_allclose(quat_angle(a, b), want, atol=1e-9)
    np.testing.assert_allclose(quat_angle(a, b), quat_angle(b, a), atol=1e-12)


def test_angle_tiny():
    q0 = quat_normalize(np.array([0.3, -0.5, 0.2, 0.7]))
    for eps in [1e-15, 1e-12, 1e-9]:
        q1 = quat_mul(q0, quat_from_rotvec([0, eps, 0]))
        np.testing.assert_allclose(quat_angle(q0, q1), eps, rtol=1e-3)
        np.testing.assert_allclose(quat_angle(quat_from_rotvec([eps, 0, 0])), eps, rtol=1e-14)
    assert quat_angle(quat_identity()) == 0.0
    assert np.all(quat_angle(quat_identity(3), -quat_identity(3)) == 0)


@SETTINGS
@given(unit_quats(n=3), vectors(3), st.floats(-10, 10))
def test_axis_angle_matches_scipy(q, axes, angle):
    axes = axes + np.array([0.0, 0.0, 0.5])  # keep away from the zero axis
    if np.any(np.linalg.norm(axes, axis=-1) < 1e-3):
        return
    unit = axes / np.linalg.norm(axes, axis=-1, keepdims=True)
    got = quat_from_axis_angle(axes, angle)
    want = quat_from_xyzw(Rotation.from_rotvec(unit * angle).as_quat())
    assert same_rotation(got, want)
    np.testing.assert_allclose(quat_from_axis_angle(axes, np.degrees(angle), degrees=True), got, atol=1e-12)
    ax, an = quat_to_axis_angle(q)
    np.testing.assert_allclose(np.linalg.norm(ax, axis=-1), 1.0, atol=1e-12)
    assert np.all((an >= 0) & (an <= np.pi))
    assert same_rotation(quat_from_axis_angle(ax, an), q)
    np.testing.assert_allclose(ax * an[..., None], scipy_rot(q).as_rotvec(), atol=TOL)


def test_axis_angle_identity():
    ax, an = quat_to_axis_angle(quat_identity((2,)))
    np.testing.assert_array_equal(ax, [[1, 0, 0], [1, 0, 0]])
    np.testing.assert_array_equal(an, [0, 0])
    np.testing.assert_array_equal(quat_from_axis_angle([0, 0, 0], 1.0), [1, 0, 0, 0])


# ---------------------------------------------------------------- properties: identity


@SETTINGS
@given(unit_quats(), vectors(1))
def test_identity_properties(q, v):
    e = quat_identity()
    np.testing.assert_allclose(quat_mul(e, q), q, atol=1e-15)
    np.testing.assert_allclose(quat_mul(q, e), q, atol=1e-15)
    np.testing.assert_allclose(quat_apply(e, v), v, atol=1e-15)
    np.testing.assert_allclose(quat_to_matrix(e), np.eye(3), atol=0)
    np.testing.assert_allclose(quat_to_rotvec(e), np.zeros(3), atol=0)
    np.testing.assert_allclose(quat_from_rotvec(np.zeros(3)), e, atol=0)


# ---------------------------------------------------------------- properties: inverse


@SETTINGS
@given(unit_quats(), vectors(1), st.floats(0.1, 10.0))
def test_inverse_properties(q, v, scale):
    e = np.broadcast_to(quat_identity(), q.shape)
    assert same_rotation(quat_mul(q, quat_conj(q)), e, tol=1e-15)
    assert same_rotation(quat_mul(quat_conj(q), q), e, tol=1e-15)
    np.testing.assert_allclose(quat_apply(quat_conj(q), quat_apply(q, v)), np.broadcast_to(v, (len(q), 3)),
                               atol=1e-12)  # fmt: skip
    np.testing.assert_allclose(
        quat_to_matrix(quat_conj(q)), np.swapaxes(quat_to_matrix(q), -1, -2), atol=1e-15
    )
    # non-unit: quat_inv is the true inverse
    p = q * scale
    np.testing.assert_allclose(quat_mul(p, quat_inv(p)), e, atol=1e-14)
    np.testing.assert_allclose(quat_mul(quat_inv(p), p), e, atol=1e-14)
    assert same_rotation(quat_from_rotvec(-quat_to_rotvec(q)), quat_conj(q), tol=1e-14)


# ---------------------------------------------------------------- properties: closure


@SETTINGS
@given(unit_quats(), unit_quats(), unit_quats())
def test_closure_and_associativity(a, b, c):
    n = min(len(a), len(b), len(c))
    a, b, c = a[:n], b[:n], c[:n]
    ab = quat_mul(a, b)
    np.testing.assert_allclose(np.linalg.norm(ab, axis=-1), 1.0, atol=1e-14)
    np.testing.assert_allclose(quat_mul(ab, c), quat_mul(a, quat_mul(b, c)), atol=1e-14)
    m = quat_to_matrix(ab)
    np.testing.assert_allclose(m @ np.swapaxes(m, -1, -2), np.broadcast_to(np.eye(3), m.shape), atol=1e-14)
    np.testing.assert_allclose(np.linalg.det(m), 1.0, atol=1e-14)


# ---------------------------------------------------------------- properties: round trips


@SETTINGS
@given(unit_quats())
def test_round_trips(q):
    qc = quat_canonical(q)
    assert np.all(qc[..., 0] >= 0) and same_rotation(qc, q, tol=0)
    # matrix -> quat -> matrix and quat -> matrix -> quat (w >= 0; the sign is free only at w == 0)
    back = quat_from_matrix(quat_to_matrix(q))
    assert np.all(back[..., 0] >= 0) and same_rotation(back, q, tol=1e-14)
    m = quat_to_matrix(q)
    np.testing.assert_allclose(quat_to_matrix(quat_from_matrix(m)), m, atol=1e-14)
    back = quat_from_rotvec(quat_to_rotvec(q))
    assert np.all(back[..., 0] >= -1e-15) and same_rotation(back, q, tol=1e-14)
    rv = quat_to_rotvec(q)
    assert np.all(np.linalg.norm(rv, axis=-1) <= np.pi + 1e-15)
    np.testing.assert_allclose(quat_from_xyzw(quat_to_xyzw(q)), q, atol=0)
    np.testing.assert_allclose(quat_normalize(q * 3.7), q, atol=1e-15)


def test_normalize_and_canonical_edge_cases():
    np.testing.assert_array_equal(quat_normalize(np.zeros(4)), [1, 0, 0, 0])
    np.testing.assert_array_equal(quat_canonical([0.0, -1.0, 0.0, 0.0]), [0, 1, 0, 0])
    np.testing.assert_array_equal(quat_canonical([0.0, 0.0, 0.0, -1.0]), [0, 0, 0, 1])
    np.testing.assert_array_equal(quat_canonical([-0.5, 0.5, 0.5, 0.5]), [0.5, -0.5, -0.5, -0.5])


def test_non_unit_matrix_is_normalised():
    q = np.array([0.3, -0.5, 0.2, 0.7])
    np.testing.assert_allclose(quat_to_matrix(q * 5), quat_to_matrix(quat_normalize(q)), atol=1e-15)


@pytest.mark.parametrize("rv", list(axis_180_rotations()))
def test_apply_180(rv):
    q = quat_from_rotvec(rv)
    v = np.array([0.3, -1.2, 2.0])
    np.testing.assert_allclose(quat_apply(q, v), Rotation.from_rotvec(rv).apply(v), atol=1e-14)

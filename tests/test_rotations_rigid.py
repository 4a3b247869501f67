"""mocap.rotations.rigid: rigid (Kabsch) and similarity (Umeyama) fits against scipy and closed forms."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from mocap.rotations.rigid import RigidFit, rigid_fit, svd_rotation

RNG = np.random.default_rng(7)


def rot_z(a):
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def spread_points(rng, k):
    """(k, 3) points well off any line and plane (k >= 4) or off a line (k = 3), metres."""
    while True:
        p = rng.normal(0, 0.2, (k, 3))
        sv = np.linalg.svd(p - p.mean(0), compute_uv=False)
        if sv[min(k - 2, 2)] > 0.05:
            return p


quats = st.lists(st.floats(-1, 1), min_size=4, max_size=4).filter(lambda q: np.linalg.norm(q) > 0.1)


@settings(max_examples=80, deadline=None)
@given(quats, st.lists(st.floats(-5, 5), min_size=3, max_size=3), st.integers(3, 12), st.integers(0, 2**31),
       st.booleans())
def test_recovers_a_random_rigid_transform_exactly(q, t, k, seed, with_scale):
    rng = np.random.default_rng(seed)
    R = Rotation.from_quat(q).as_matrix()
    a = spread_points(rng, k)
    s = rng.uniform(0.2, 5.0) if with_scale else 1.0
    y = s * a @ R.T + np.asarray(t)
    fit = rigid_fit(a, y, scale=with_scale)
    assert isinstance(fit, RigidFit)
    np.testing.assert_allclose(fit.R, R, atol=1e-11)
    np.testing.assert_allclose(fit.t, t, atol=1e-10)
    assert fit.scale == pytest.approx(s, rel=1e-11)
    assert fit.rms < 1e-12 * max(1.0, s) and fit.weight == k
    np.testing.assert_allclose(fit.src_mean, a.mean(0), atol=1e-15)
    np.testing.assert_allclose(fit.dst_mean, y.mean(0), atol=1e-12)


@settings(max_examples=60, deadline=None)
@given(st.integers(0, 2**31), st.integers(3, 10), st.booleans())
def test_matches_scipy_align_vectors_with_weights(seed, k, weighted):
    """Noisy points: the rotation of the centred sets is scipy's weighted Wahba solution; t puts the centroid
    on the centroid."""
    rng = np.random.default_rng(seed)
    a = spread_points(rng, k)
    R = Rotation.random(random_state=rng).as_matrix()
    y = a @ R.T + rng.normal(0, 1, 3) + rng.normal(0, 0.05, (k, 3))
    w = rng.uniform(0.1, 3.0, k) if weighted else np.ones(k)
    fit = rigid_fit(a, y, w if weighted else None)
    ca, cy = (w @ a) / w.sum(), (w @ y) / w.sum()
    ref, _ = Rotation.align_vectors(y - cy, a - ca, weights=w)
    np.testing.assert_allclose(fit.R, ref.as_matrix(), atol=1e-9)
    np.testing.assert_allclose(fit.t, cy - fit.R @ ca, atol=1e-12)
    res = y - (a @ fit.R.T + fit.t)
    assert fit.rms == pytest.approx(np.sqrt((w * (res ** 2).sum(1)).sum() / w.sum()), rel=1e-12)


@settings(max_examples=60, deadline=None)
@given(st.integers(0, 2**31), st.integers(3, 8))
def test_proper_rotation_even_for_mirrored_points(seed, k):
    """A mirror image is best fitted by a reflection; the fit stays a rotation (det +1), the best one:
    no rotation about a random axis does better."""
    rng = np.random.default_rng(seed)
    a = spread_points(rng, k)
    y = a * np.array([1.0, 1.0, -1.0]) @ Rotation.random(random_state=rng).as_matrix().T
    fit = rigid_fit(a, y)
    assert np.linalg.det(fit.R) == pytest.approx(1.0, abs=1e-12)
    np.testing.assert_allclose(fit.R @ fit.R.T, np.eye(3), atol=1e-12)
    for _ in range(20):
        other = Rotation.random(random_state=rng).as_matrix()
        worse = np.sqrt(np.mean(np.sum((y - y.mean(0) - (a - a.mean(0)) @ other.T) ** 2, axis=1)))
        assert fit.rms <= worse + 1e-12
    ref, _ = Rotation.align_vectors(y - y.mean(0), a - a.mean(0))
    np.testing.assert_allclose(fit.R, ref.as_matrix(), atol=1e-8)


def test_closed_form_planar_and_reflection_cases():
    # points in a plane turned about its normal: exactly that rotation
    a = np.array([[1.0, 0, 0], [0, 2, 0], [-1, -1, 0], [0.5, -0.3, 0]])
    fit = rigid_fit(a, a @ rot_z(0.7).T + [1, 2, 3])
    np.testing.assert_allclose(fit.R, rot_z(0.7), atol=1e-14)
    np.testing.assert_allclose(fit.t, [1, 2, 3], atol=1e-14)
    # a planar set mirrored in its own plane (y -> -y) cannot be turned onto itself, but the rotation by pi
    # about x maps every point exactly (the plane's normal flips): zero residual, det +1
    fit = rigid_fit(a, a * [1.0, -1.0, 1.0])
    np.testing.assert_allclose(fit.R, np.diag([1.0, -1.0, -1.0]), atol=1e-14)
    assert fit.rms < 1e-15
    # a solid set turned inside out (y = -a) is a reflection: of the rotations, the turn by pi about its
    # shortest axis fits best (tr(R S) with S = -2 diag(1, 4, 9)), leaving only the x points wrong
    a = np.concatenate([np.diag([1.0, 2.0, 3.0]), -np.diag([1.0, 2.0, 3.0])])
    for sc in (False, True):
        fit = rigid_fit(a, -a, scale=sc)
        np.testing.assert_allclose(fit.R, np.diag([1.0, -1.0, -1.0]), atol=1e-14)
        # Umeyama's scale: tr(D S) / var = (-2 + 8 + 18) / 28
        assert fit.scale == pytest.approx(24 / 28 if sc else 1.0, rel=1e-14)
    assert rigid_fit(a, -a).rms == pytest.approx(np.sqrt(8 / 6), rel=1e-14)


def test_weights_drop_points_and_repeat_them():
    a = spread_points(RNG, 6)
    y = a @ Rotation.random(random_state=RNG).as_matrix().T + RNG.normal(0, 0.03, (6, 3))
    w = np.array([1.0, 2.0, 0.0, 1.0, 3.0, 0.0])
    garbage = y.copy()
    garbage[w == 0] = 1e6
    fit = rigid_fit(a, garbage, w)
    rep = np.repeat(np.arange(6), w.astype(int))  # integer weights = repeated points
    ref = rigid_fit(a[rep], y[rep])
    for f in ("R", "t", "rms", "src_mean", "dst_mean"):
        np.testing.assert_allclose(getattr(fit, f), getattr(ref, f), atol=1e-12)
    assert fit.weight == 7.0
    # no weight at all: centroids 0, identity, rms 0
    none = rigid_fit(a, y, np.zeros(6))
    np.testing.assert_array_equal(none.R, np.eye(3))
    assert none.rms == 0 and none.weight == 0 and np.all(none.src_mean == 0)


def test_batched_broadcast_equals_one_at_a_time():
    F, K = 50, 5
    tpl = spread_points(RNG, K)  # one template for every frame
    Rs = Rotation.random(F, random_state=RNG).as_matrix()
    y = np.einsum("fij,kj->fki", Rs, tpl) + RNG.normal(0, 1, (F, 1, 3)) + RNG.normal(0, 0.01, (F, K, 3))
    w = RNG.uniform(0, 2, (F, K))
    for sc in (False, True):
        fit = rigid_fit(tpl, y, w, scale=sc)
        assert fit.R.shape == (F, 3, 3) and fit.t.shape == (F, 3) and fit.rms.shape == (F,)
        assert fit.scale.shape == (F,) and fit.src_mean.shape == (F, 3) and fit.weight.shape == (F,)
        for f in range(0, F, 7):
            one = rigid_fit(tpl, y[f], w[f], scale=sc)
            for name in RigidFit._fields:
                np.testing.assert_allclose(getattr(fit, name)[f], getattr(one, name), atol=1e-13)
    # two batch axes
    fit2 = rigid_fit(tpl, y.reshape(5, 10, K, 3), w.reshape(5, 10, K))
    np.testing.assert_allclose(fit2.R.reshape(F, 3, 3), rigid_fit(tpl, y, w).R, atol=1e-15)
    assert np.allclose(np.linalg.det(fit2.R), 1.0)


def test_custom_rotation_solver_agrees():
    """The solve stage passes Horn's method; on well-posed fits it gives the SVD's rotation."""
    from mocap.solve._segment_math import best_rotation

    tpl = spread_points(RNG, 5)
    y = np.einsum("fij,kj->fki", Rotation.random(40, random_state=RNG).as_matrix(), tpl)
    y = y + RNG.normal(0, 0.005, y.shape)
    a, b = rigid_fit(tpl, y, scale=True), rigid_fit(tpl, y, scale=True, rotation=best_rotation)
    for name in RigidFit._fields:
        np.testing.assert_allclose(getattr(a, name), getattr(b, name), atol=1e-10)


def test_svd_rotation_and_errors():
    S = RNG.normal(size=(4, 3, 3))
    R = svd_rotation(S)
    np.testing.assert_allclose(np.linalg.det(R), 1.0, atol=1e-12)
    for k in range(4):  # maximises tr(R S) over rotations
        for q in Rotation.random(30, random_state=RNG).as_matrix():
            assert np.trace(R[k] @ S[k]) >= np.trace(q @ S[k]) - 1e-12
    np.testing.assert_array_equal(svd_rotation(np.zeros((3, 3))), np.eye(3))
    with pytest.raises(ValueError, match=r"\(\.\.\., K, 3\)"):
        rigid_fit(np.zeros((4, 2)), np.zeros((4, 2)))
    with pytest.raises(ValueError):
        rigid_fit(np.zeros((4, 3)), np.zeros((5, 3)))


def test_jax_jit_agrees_with_numpy():
    jax = pytest.importorskip("jax")
    jax.config.update("jax_enable_x64", True)
    import jax.numpy as jnp

    tpl = spread_points(RNG, 4)
    y = np.einsum("fij,kj->fki", Rotation.random(8, random_state=RNG).as_matrix(), 1.3 * tpl) + 0.01
    w = RNG.uniform(0.5, 1.5, (8, 4))
    ref = rigid_fit(tpl, y, w, scale=True)
    out = jax.jit(lambda a, b, c: rigid_fit(a, b, c, scale=True))(jnp.asarray(tpl), jnp.asarray(y),
                                                                   jnp.asarray(w))
    for name in RigidFit._fields:
        np.testing.assert_allclose(np.asarray(getattr(out, name)), getattr(ref, name), atol=1e-12)

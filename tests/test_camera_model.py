"""mocap.camera_model: the OpenCV projection, equal to cv2.projectPoints; undistortion; JAX jit / grad."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from mocap.camera_model import (
    camera_params,
    distortion_valid_radius,
    points_in_camera,
    project_points,
    to_camera,
    undistort_points,
)
from mocap.cameras import CameraRig
from mocap.synth.rig import make_rig


def random_rig(seed=0, n=6, width=2048, height=1088):
    rng = np.random.default_rng(seed)
    K = np.zeros((n, 3, 3))
    K[:, 0, 0] = rng.uniform(800, 2400, n)
    K[:, 1, 1] = K[:, 0, 0] * rng.uniform(0.99, 1.01, n)
    K[:, 0, 2] = width / 2 + rng.uniform(-50, 50, n)
    K[:, 1, 2] = height / 2 + rng.uniform(-30, 30, n)
    K[:, 2, 2] = 1
    dist = np.column_stack([rng.uniform(-0.3, 0.1, n), rng.uniform(-0.05, 0.1, n),
                            rng.uniform(-1e-3, 1e-3, (n, 2)), rng.uniform(-0.02, 0.02, n)])
    rvec = rng.normal(size=(n, 3))
    if n >= 3:
        rvec[0] = [0, 0, 0]
        rvec[1] = [np.pi, 0, 0]  # a half turn (Rodrigues' edge case)
        rvec[2] = [1e-9, -2e-9, 0]
    tvec = rng.normal(size=(n, 3)) * 2
    return CameraRig([f"c{i}" for i in range(n)], [[width, height]] * n, K, dist, rvec, tvec)


def points_in_view(rig, n=200, seed=1):
    """(n, C) world points, each in front of its camera within +-0.8 normalised: per camera a cloud."""
    rng = np.random.default_rng(seed)
    R = rig.R
    out = []
    for c in range(rig.n_cameras):
        z = rng.uniform(0.5, 12, n)
        xc = np.column_stack([rng.uniform(-0.8, 0.8, n) * z, rng.uniform(-0.5, 0.5, n) * z, z])
        out.append((xc - rig.tvec[c]) @ R[c])  # X = R^T (x_cam - t)
    return np.stack(out, 1)


def test_equals_cv2_project_points():
    worst = 0.0
    for seed in range(4):
        rig = random_rig(seed)
        X = points_in_view(rig, seed=seed + 10)  # (n, C, 3)
        uv = project_points(rig, X.reshape(-1, 3)).reshape(X.shape[0], rig.n_cameras, rig.n_cameras, 2)
        for c in range(rig.n_cameras):
            Xc = np.ascontiguousarray(X[:, c])
            ref, _ = cv2.projectPoints(Xc, rig.rvec[c], rig.tvec[c], rig.K[c], rig.dist[c])
            err = np.abs(uv[:, c, c] - ref[:, 0]).max()
            worst = max(worst, err)
            one = project_points(rig, X[:, c], camera=c)
            np.testing.assert_allclose(one, uv[:, c, c], atol=1e-12, rtol=0)
    assert worst < 1e-9


def test_shapes_mapping_names_and_four_coefficients():
    rig = random_rig(3, n=4)
    X = np.random.default_rng(0).normal(size=(5, 7, 3)) + [0, 0, 3]
    assert project_points(rig, X).shape == (5, 7, 4, 2)
    assert project_points(rig, X, camera="c2").shape == (5, 7, 2)
    assert points_in_camera(rig, X).shape == (4, 5, 7)
    np.testing.assert_array_equal(points_in_camera(rig, X)[2], to_camera(rig, X)[..., 2, 2])
    params = {"K": rig.K, "dist": rig.dist[:, :4], "rvec": rig.rvec, "tvec": rig.tvec}
    rig4 = CameraRig(rig.names, rig.sizes, rig.K, rig.dist[:, :4], rig.rvec, rig.tvec)
    np.testing.assert_array_equal(project_points(params, X), project_points(rig4, X))
    assert camera_params(params)["dist"].shape == (4, 5)
    with pytest.raises(ValueError, match="4 or 5"):
        project_points({**params, "dist": np.zeros((4, 8))}, X)
    with pytest.raises(TypeError):
        project_points(np.zeros(3), X)


def test_depth_and_camera_frame():
    rig = random_rig(5, n=3)
    X = points_in_view(rig, n=20)
    for c in range(3):
        z = points_in_camera(rig, X[:, c], camera=c)
        R, _ = cv2.Rodrigues(rig.rvec[c])
        np.testing.assert_allclose(z, (X[:, c] @ R.T + rig.tvec[c])[:, 2], atol=1e-12)
        assert np.all(z > 0)


def test_skew_is_part_of_the_model():
    rig = random_rig(2, n=1)
    K = rig.K.copy()
    K[0, 0, 1] = 3.0
    skewed = CameraRig(rig.names, rig.sizes, K, rig.dist, rig.rvec, rig.tvec)
    X = points_in_view(rig, n=10)[:, 0]
    d = project_points(skewed, X, 0) - project_points(rig, X, 0)
    yd = (project_points(rig, X, 0)[:, 1] - K[0, 1, 2]) / K[0, 1, 1]
    np.testing.assert_allclose(d[:, 0], 3.0 * yd, atol=1e-9)
    np.testing.assert_allclose(undistort_points(skewed, 0, project_points(skewed, X, 0)),
                               undistort_points(rig, 0, project_points(rig, X, 0)), atol=1e-12)


def test_undistort_inverts_projection_and_matches_cv2():
    rig = make_rig([-1, -1, 0], [1, 1, 2], n_cameras=6, seed=3)
    rng = np.random.default_rng(4)
    for c in range(rig.n_cameras):
        w, h = rig.sizes[c]
        xy = np.column_stack([rng.uniform(0, w - 1, 300), rng.uniform(0, h - 1, 300)])
        n = undistort_points(rig, c, xy)
        X = (np.column_stack([n, np.ones(len(n))]) - rig.tvec[c]) @ rig.R[c]  # depth 1 along each ray
        back = project_points(rig, X, c)
        np.testing.assert_allclose(back, xy, atol=1e-9, rtol=0)
        crit = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 200, 1e-14)
        ref = cv2.undistortPoints(xy[:, None], rig.K[c], rig.dist[c], criteria=crit)[:, 0]
        np.testing.assert_allclose(n, ref, atol=1e-9, rtol=0)
    X = np.random.default_rng(0).uniform(-1, 1, (50, 3)) + [0, 0, 1]
    xc = to_camera(rig, X, "cam02")
    np.testing.assert_allclose(undistort_points(rig, "cam02", project_points(rig, X, "cam02")),
                               xc[:, :2] / xc[:, 2:], atol=1e-12)


def test_distortion_valid_radius():
    r = distortion_valid_radius(np.array([[0, 0, 0, 0, 0], [-0.3, 0, 0, 0, 0], [0.1, 0, 0, 0, 0]]))
    assert r[0] == 3.0 and r[2] == 3.0
    assert abs(r[1] - 1 / np.sqrt(0.9)) < 2e-3  # d/dr (r - 0.3 r^3) = 0


def test_jax_jit_and_grad():
    jax = pytest.importorskip("jax")
    jax.config.update("jax_enable_x64", True)
    import jax.numpy as jnp

    rig = random_rig(7, n=3)
    X = points_in_view(rig, n=8)[:, 0]
    params = {k: jnp.asarray(v) for k, v in camera_params(rig).items()}
    f = jax.jit(lambda p, x: project_points(p, x))
    np.testing.assert_allclose(np.asarray(f(params, jnp.asarray(X))), project_points(rig, X), atol=1e-9)

    @jax.jit
    def loss(p, x):
        return jnp.sum(project_points(p, x)[:, 0] ** 2) * 1e-6

    g = jax.jit(jax.grad(loss, argnums=(0, 1)))(params, jnp.asarray(X))
    assert all(np.all(np.isfinite(np.asarray(v))) for v in jax.tree_util.tree_leaves(g))
    # gradient with respect to the points agrees with a central difference
    eps = 1e-6
    e = np.zeros_like(X)
    e[2, 1] = eps
    fd = (loss(params, jnp.asarray(X + e)) - loss(params, jnp.asarray(X - e))) / (2 * eps)
    assert abs(float(fd) - float(g[1][2, 1])) < 1e-5 * max(1.0, abs(float(fd)))
    # a zero rotation vector (the series branch of the exponential map): still finite
    p0 = {**params, "rvec": jnp.zeros((3, 3))}
    g0 = jax.jit(jax.grad(lambda p, x: jnp.sum(project_points(p, x))))(p0, jnp.asarray(X))
    assert all(np.all(np.isfinite(np.asarray(v))) for v in jax.tree_util.tree_leaves(g0))
    uv0 = jnp.asarray(project_points(rig, X, 0))
    und = jax.jit(lambda p, xy: undistort_points(p, 0, xy))(params, uv0)
    ref = undistort_points(rig, 0, project_points(rig, X, 0))
    np.testing.assert_allclose(np.asarray(und), ref, atol=1e-12)

"""Batched triangulation: exact on noise-free views (projected by OpenCV), at the noise's Cramer-Rao level
with noise, outlier views dropped, labelled detections grouped per (frame, label). Each test runs on every
implementation: the compiled kernels (numba; vectorised across points, or point by point) and numpy."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from mocap.reconstruct import triangulation as tri
from mocap.reconstruct.triangulation import (
    to_dense,
    triangulate_dense,
    triangulate_labelled,
    undistort_detections,
)
from mocap.synth.rig import make_rig

VMIN, VMAX = np.array([-1.0, -1.0, 0.0]), np.array([1.0, 1.0, 2.0])
HAS_NUMBA = tri._kernels() is not None
BACKENDS = ["block", "point", "numpy"]


def use_backend(monkeypatch, name):
    """Select an implementation: the compiled block kernel, the compiled point-by-point one, or numpy.
    Small thread tasks, so that the thread split is exercised too."""
    if name == "numpy":
        monkeypatch.setenv("MOCAP_NUMBA", "0")
        return
    if not HAS_NUMBA:
        pytest.skip("numba is not installed: only the numpy implementation runs")
    monkeypatch.setenv("MOCAP_NUMBA", "1")
    monkeypatch.setattr(tri, "_ROWS_PER_TASK", 100)
    monkeypatch.setattr(tri, "_vectorise", (lambda n, V: True) if name == "block" else (lambda n, V: False))


@pytest.fixture(params=BACKENDS)
def backend(request, monkeypatch):
    use_backend(monkeypatch, request.param)
    return request.param


@pytest.fixture(scope="module")
def rig():
    return make_rig(VMIN, VMAX, n_cameras=6, seed=3)


def cv_project(rig, X):
    """(P, C, 2) pixels by cv2.projectPoints (an independent reference for the camera model)."""
    out = np.empty((X.shape[0], rig.n_cameras, 2))
    for c in range(rig.n_cameras):
        uv, _ = cv2.projectPoints(X.reshape(-1, 1, 3), rig.rvec[c], rig.tvec[c], rig.K[c], rig.dist[c])
        out[:, c] = uv.reshape(-1, 2)
    return out


def views(rig, uv):
    P, C = uv.shape[:2]
    cam = np.broadcast_to(np.arange(C), (P, C)).reshape(-1)
    xn = undistort_detections(rig, cam, uv.reshape(-1, 2)).reshape(P, C, 2)
    return xn


def test_undistort_matches_opencv(rig, backend):
    rng = np.random.default_rng(0)
    xy = rng.uniform([0, 0], rig.sizes[0] - 1, (2000, 2))
    xy[:4] = [[0, 0], rig.sizes[0] - 1, [0, rig.sizes[0][1] - 1], [rig.sizes[0][0] - 1, 0]]  # corners
    cam = rng.integers(0, rig.n_cameras, 2000)
    xn = undistort_detections(rig, cam, xy)
    for c in range(rig.n_cameras):  # back through cv2.projectPoints: the same pixels
        s = cam == c
        ray = np.column_stack([xn[s], np.ones(s.sum())])
        uv, _ = cv2.projectPoints(ray.reshape(-1, 1, 3), np.zeros(3), np.zeros(3), rig.K[c], rig.dist[c])
        np.testing.assert_allclose(uv.reshape(-1, 2), xy[s], atol=1e-8)


def test_exact_without_noise(rig, backend):
    rng = np.random.default_rng(1)
    X = rng.uniform(VMIN, VMAX, (500, 3))
    uv = cv_project(rig, X)
    seen = rng.random((500, rig.n_cameras)) < 0.7
    seen[:, :2] = True  # at least two views each
    r = triangulate_dense(rig, views(rig, uv), seen, xy=uv)
    np.testing.assert_allclose(r.xyz, X, atol=1e-9)
    assert np.all(r.residual < 1e-6)
    np.testing.assert_array_equal(r.n_cameras, seen.sum(1))
    np.testing.assert_array_equal(r.used, seen)


def test_noise_reaches_the_cramer_rao_bound(rig, backend):
    rng = np.random.default_rng(2)
    n = 4000
    X = rng.uniform(VMIN, VMAX, (n, 3))
    uv = cv_project(rig, X) + rng.normal(0, 0.2, (n, rig.n_cameras, 2))
    seen = np.ones((n, rig.n_cameras), bool)
    r = triangulate_dense(rig, views(rig, uv), seen, xy=uv, outlier_px=10.0)
    err = np.linalg.norm(r.xyz - X, axis=1)
    rms = np.sqrt(np.mean(err ** 2))
    # the bound: sigma^2 trace((J^T J)^-1), J the Jacobian of the pixels with respect to the point
    eps = 1e-6
    e3 = np.eye(3) * eps
    J = np.stack([(cv_project(rig, X + e3[k]) - cv_project(rig, X - e3[k])) / (2 * eps) for k in range(3)],
                 axis=-1).reshape(n, -1, 3)
    crlb = 0.2 * np.sqrt(np.mean(np.trace(np.linalg.inv(np.einsum("pki,pkj->pij", J, J)), axis1=1, axis2=2)))
    assert rms < 1.05 * crlb, (rms, crlb)
    # RMS (2D) reprojection residual: sqrt(2) sigma, times sqrt((2C - 3) / 2C) for the 3 fitted unknowns
    expect = 0.2 * np.sqrt(2 * (2 * rig.n_cameras - 3) / (2 * rig.n_cameras))
    assert abs(np.sqrt(np.mean(r.residual ** 2)) - expect) < 0.01


def test_outlier_view_is_dropped(rig, backend):
    rng = np.random.default_rng(3)
    X = rng.uniform(VMIN, VMAX, (300, 3))
    uv = cv_project(rig, X) + rng.normal(0, 0.1, (300, rig.n_cameras, 2))
    bad_cam = rng.integers(0, rig.n_cameras, 300)
    uv[np.arange(300), bad_cam] += rng.choice([-1, 1], (300, 2)) * 15.0  # a wrong blob in one camera
    seen = np.ones((300, rig.n_cameras), bool)
    r = triangulate_dense(rig, views(rig, uv), seen, xy=uv, outlier_px=1.0, min_cameras=3)
    assert not r.used[np.arange(300), bad_cam].any()
    assert r.used.sum() == 300 * (rig.n_cameras - 1)
    assert np.sqrt(np.mean(np.sum((r.xyz - X) ** 2, 1))) < 5e-4
    # a point left with min_cameras keeps its views (nothing to drop to)
    three = seen.copy()
    three[:, 3:] = False
    r2 = triangulate_dense(rig, views(rig, uv), three, xy=uv, min_cameras=3)
    assert (r2.n_cameras == 3).all()


def test_too_few_views_give_nan(rig, backend):
    X = np.array([[0.1, 0.2, 1.0], [0.0, 0.0, 1.0]])
    uv = cv_project(rig, X)
    seen = np.zeros((2, rig.n_cameras), bool)
    seen[0, :3] = True
    seen[1, 0] = True
    r = triangulate_dense(rig, views(rig, uv), seen, xy=uv)
    assert np.isfinite(r.xyz[0]).all() and np.isnan(r.xyz[1]).all()
    assert r.n_cameras.tolist() == [3, 0] and not r.used[1].any()


def test_to_dense_keeps_first():
    v, m = to_dense([0, 0, 1, 0], [1, 1, 0, 2], np.array([10, 11, 12, 13]), 3, 3)
    assert v[0, 1] == 10 and v[0, 2] == 13 and v[1, 0] == 12
    assert m.sum() == 3 and not m[2].any()


def test_labelled_points(rig, backend):
    rng = np.random.default_rng(4)
    F, M = 5, 4
    X = rng.uniform(VMIN, VMAX, (F, M, 3))
    uv = cv_project(rig, X.reshape(-1, 3)).reshape(F, M, rig.n_cameras, 2)
    f, m, c = np.meshgrid(np.arange(F), np.arange(M), np.arange(rig.n_cameras), indexing="ij")
    keep = rng.random(f.shape) < 0.8
    keep[:, 3, 1:] = False  # marker 3 only in camera 0: no point
    frame, label, cam, xy = f[keep], m[keep], c[keep], uv[keep]
    # a ghost (label -1) that must not be used
    frame, label, cam = np.append(frame, 0), np.append(label, -1), np.append(cam, 0)
    xy = np.vstack([xy, [[5.0, 5.0]]])
    xn = undistort_detections(rig, cam, xy)
    fr, lab, res, V = triangulate_labelled(rig, frame, cam, label, xy, xn, F, M)
    assert not (lab == 3).any()
    np.testing.assert_allclose(res.xyz, X[fr, lab], atol=1e-9)
    assert (np.diff(fr * M + lab) > 0).all()
    assert (V != len(frame) - 1).all()  # the ghost row is not a view
    # a sparse (frame, label) table takes the sorting path: the same points
    fr2, lab2, res2, V2 = triangulate_labelled(rig, frame, cam, label, xy, xn, F, 10 ** 6)
    np.testing.assert_array_equal(fr2, fr)
    np.testing.assert_array_equal(lab2, lab)
    np.testing.assert_array_equal(V2, V)
    np.testing.assert_allclose(res2.xyz, res.xyz, atol=1e-12)


"""The compiled triangulation kernels against the numpy implementation (the same results: vectorised
across points, point by point, split over threads), raw pixels undistorted inside the kernel, bad indices,
and the numpy fallback where numba is missing."""

from __future__ import annotations

import sys
import warnings

import numpy as np
import pytest
from test_reconstruct_triangulation import BACKENDS, HAS_NUMBA, VMAX, VMIN, cv_project, use_backend, views

from mocap.reconstruct import triangulation as tri
from mocap.reconstruct.triangulation import triangulate_dense, triangulate_labelled, undistort_detections
from mocap.synth.rig import make_rig


@pytest.fixture(params=BACKENDS)
def backend(request, monkeypatch):
    use_backend(monkeypatch, request.param)
    return request.param


@pytest.fixture(scope="module")
def rig():
    return make_rig(VMIN, VMAX, n_cameras=6, seed=3)


def _scene(rig, n=3000, seed=5):
    """Noisy views, a gross error in one view of every tenth point, a NaN view in a few points."""
    rng = np.random.default_rng(seed)
    X = rng.uniform(VMIN, VMAX, (n, 3))
    uv = cv_project(rig, X) + rng.normal(0, 0.2, (n, rig.n_cameras, 2))
    seen = rng.random((n, rig.n_cameras)) < 0.7
    seen[:, :2] = True
    bad = np.flatnonzero(rng.random(n) < 0.1)
    uv[bad, rng.integers(0, 2, bad.size)] += rng.choice([-1, 1], (bad.size, 2)) * 15.0
    uv[:5, 0] = np.nan
    seen[5:8] = False  # no views at all
    seen[8:11, 1:] = False  # one view
    return X, uv, seen


def test_implementations_agree(rig, monkeypatch):
    X, uv, seen = _scene(rig)
    out = {}
    for name in BACKENDS:
        if name != "numpy" and not HAS_NUMBA:
            continue
        use_backend(monkeypatch, name)
        out[name] = triangulate_dense(rig, views(rig, uv), seen, xy=uv, outlier_px=1.0, min_cameras=3)
    ref = out.pop("numpy")
    assert np.isnan(ref.xyz[5:11]).all() and (ref.n_cameras[5:11] == 0).all()
    # a NaN view makes every error inf: it is dropped first (the first worst), and the point recovers
    assert np.isfinite(ref.xyz[:5]).all() and not ref.used[:5, 0].any()
    np.testing.assert_allclose(ref.xyz[:5], X[:5], atol=2e-3)
    assert (ref.n_cameras[11:] >= 2).all() and (ref.used.sum(1) < seen.sum(1)).sum() > 200  # drops happened
    for r in out.values():
        np.testing.assert_allclose(r.xyz, ref.xyz, rtol=0, atol=1e-12)
        np.testing.assert_allclose(r.residual, ref.residual, rtol=1e-9, atol=1e-12)
        np.testing.assert_array_equal(r.n_cameras, ref.n_cameras)
        np.testing.assert_array_equal(r.used, ref.used)
        np.testing.assert_allclose(r.error, ref.error, rtol=1e-9, atol=1e-9)  # NaN where not seen
        assert np.isnan(r.error[~seen]).all()


def test_labelled_from_raw_pixels(rig, backend):
    """xn None: undistorted inside (fused into the compiled kernel): the same points as undistorting first."""
    X, uv, seen = _scene(rig, 1000, seed=6)
    P, C = seen.shape
    p, c = np.nonzero(seen)
    frame, label = p // 10, p % 10
    xy = uv[p, c]
    a = triangulate_labelled(rig, frame, c, label, xy, undistort_detections(rig, c, xy), 100, 10)
    b = triangulate_labelled(rig, frame, c, label, xy, None, 100, 10)
    for u, v in zip(a[:2] + a[3:], b[:2] + b[3:], strict=True):
        np.testing.assert_array_equal(u, v)
    np.testing.assert_allclose(b[2].xyz, a[2].xyz, rtol=0, atol=1e-12)
    np.testing.assert_array_equal(b[2].used, a[2].used)
    good = np.isfinite(b[2].xyz[:, 0])
    assert good.sum() > 900
    assert np.sqrt(np.mean(np.sum((b[2].xyz[good] - X[b[0] * 10 + b[1]][good]) ** 2, 1))) < 1e-3


def test_bad_indices_are_errors(rig, backend):
    xy = np.array([[100.0, 200.0], [300.0, 400.0]])
    with pytest.raises(IndexError, match="camera"):
        undistort_detections(rig, [0, rig.n_cameras], xy)
    xn = undistort_detections(rig, [0, 1], xy)
    with pytest.raises(IndexError, match="label"):
        triangulate_labelled(rig, [0, 0], [0, 1], [0, 3], xy, xn, 1, 3)
    with pytest.raises(IndexError, match="frame"):
        triangulate_labelled(rig, [0, 2], [0, 1], [0, 0], xy, xn, 2, 3)


def test_numpy_fallback_without_numba(monkeypatch):
    """Where numba is not installed the numpy implementation is used, silently; where the kernels fail to
    import for another reason, with a warning."""
    monkeypatch.delenv("MOCAP_NUMBA", raising=False)  # the import path is what is under test
    monkeypatch.setattr(tri, "_KERNELS", None)
    monkeypatch.delitem(sys.modules, "mocap.reconstruct._triangulation_kernels", raising=False)
    monkeypatch.setitem(sys.modules, "numba", None)  # import numba fails
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert tri._kernels() is None
    monkeypatch.setattr(tri, "_KERNELS", None)
    monkeypatch.setitem(sys.modules, "mocap.reconstruct._triangulation_kernels", None)
    with pytest.warns(UserWarning, match="compiled kernels unavailable"):
        assert tri._kernels() is None
    xy = np.array([[100.0, 200.0], [300.0, 400.0]])
    np.testing.assert_allclose(undistort_detections(make_rig(VMIN, VMAX, n_cameras=2, seed=1), [0, 1], xy)[0],
                               undistort_detections(make_rig(VMIN, VMAX, n_cameras=2, seed=1), [0, 0], xy)[0])


def test_bit_identical_whatever_the_split(rig, monkeypatch):
    """Deterministic: the same bits whatever the thread tasks and blocks a point falls in (strict IEEE
    arithmetic: a vectorised loop and its scalar remainder compute alike)."""
    if not HAS_NUMBA:
        pytest.skip("numba is not installed")
    X, uv, seen = _scene(rig, 2000, seed=7)
    xn = views(rig, uv)
    out = []
    for rows, threads in ((16384, 2), (100, 2), (37, 2), (100, 1)):
        monkeypatch.setattr(tri, "_ROWS_PER_TASK", rows)
        monkeypatch.setattr(tri, "_n_threads", lambda t=threads: t)
        out.append(triangulate_dense(rig, xn, seen, xy=uv, outlier_px=1.0, min_cameras=3))
    for r in out[1:]:
        for k in ("xyz", "residual", "n_cameras", "used", "error"):
            np.testing.assert_array_equal(getattr(r, k), getattr(out[0], k))

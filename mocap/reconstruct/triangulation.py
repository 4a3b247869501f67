"""Batched multi-view triangulation: linear least squares on undistorted normalised coordinates, then
Gauss-Newton on the pixel reprojection error, with cameras whose ray disagrees dropped and the point
re-solved. Everything is vectorised over all points of all frames (loops only over cameras and iterations).

A point has at most one view per camera, so the views are held densely: ``xn`` (P, C, 2) undistorted
normalised coordinates (x_cam / z_cam, y_cam / z_cam; see `undistort_detections`) and a (P, C) mask
(`to_dense` scatters flat observations into it). World: metres, Z-up; errors in pixels.

Two implementations of the same arithmetic (results equal to ~1e-15 m): compiled kernels
(`_triangulation_kernels`, numba: the views of a block of 256 points gathered once, every step vectorised
across the block's points, on all cores by threads; ~17x faster) where numba is installed, else numpy
batches (whole-array expressions: bound by memory traffic and the overhead of ~100 small array operations
per batch; XLA was no faster, it did not vectorise these loops). ``MOCAP_NUMBA=0`` forces numpy.
"""

from __future__ import annotations

import os
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass

import numpy as np

from mocap._numba import cpu_threads as _n_threads
from mocap._numba import enabled as numba_enabled
from mocap._numba import import_kernels
from mocap.camera_model import distort, undistort_points
from mocap.cameras import CameraRig

__all__ = ["TriangulationResult", "undistort_detections", "triangulate_dense", "to_dense",
           "camera_offsets", "reprojection_errors"]


_KERNELS = None  # the kernels module once loaded, False where numba is missing or turned off
_POOL = None  # (workers, pid, ThreadPoolExecutor)
_ROWS_PER_TASK = 16384  # rows per thread task: big enough to make the task overhead (~50 us) negligible


def _kernels():
    """`_triangulation_kernels`, or None (numba not installed, or ``MOCAP_NUMBA=0``: `mocap._numba`)."""
    global _KERNELS
    if not numba_enabled():
        return None
    if _KERNELS is None:
        _KERNELS = import_kernels("mocap.reconstruct._triangulation_kernels", "triangulation")
    return _KERNELS or None


def _parallel(fn, n: int, *args) -> int:
    """fn(*args, lo, hi) over [0, n) in tasks of about `_ROWS_PER_TASK` rows, spread over the cores by a
    thread pool (the kernels release the GIL); small inputs in this thread. Returns the first non-zero
    status of the tasks (a kernel's 1 + bad row), else 0."""
    global _POOL
    workers = _n_threads()
    tasks = -(-n // _ROWS_PER_TASK)
    if workers == 1 or tasks <= 1:
        return int(fn(*args, 0, n))
    tasks = max(tasks, 2 * workers)  # several tasks per worker: a core that another process slows takes fewer
    bounds = np.linspace(0, n, tasks + 1).astype(np.int64)
    if _POOL is None or _POOL[:2] != (workers, os.getpid()):  # a forked child has none of the threads
        pool = ThreadPoolExecutor(max_workers=workers, thread_name_prefix="mocap-tri")
        _POOL = (workers, os.getpid(), pool)
    futures = [_POOL[2].submit(fn, *args, int(bounds[i]), int(bounds[i + 1])) for i in range(tasks)]
    status = [int(f.result()) for f in futures]
    return next((s for s in status if s), 0)


@dataclass(frozen=True, eq=False)
class TriangulationResult:
    """xyz (P, 3) metres (NaN where fewer than 2 cameras remain); residual (P,) RMS reprojection error in
    pixels over the cameras used; n_cameras (P,) cameras used; used (P, C) bool per view (False: not seen,
    dropped as an outlier, or its point failed); error (P, C) reprojection error of each view (dropped ones
    included), px, NaN where not seen."""

    xyz: np.ndarray
    residual: np.ndarray
    n_cameras: np.ndarray
    used: np.ndarray
    error: np.ndarray


def camera_offsets(camera: np.ndarray, n_cameras: int):
    """(order, offsets): ``order`` sorts observations by camera (stable), camera c's are
    ``order[offsets[c]:offsets[c + 1]]``."""
    order = np.argsort(camera, kind="stable")
    offsets = np.searchsorted(camera[order], np.arange(n_cameras + 1))
    return order, offsets


def undistort_detections(rig: CameraRig, camera, xy) -> np.ndarray:
    """(N, 2) undistorted normalised coordinates of raw pixels ``xy`` (N, 2) seen by cameras ``camera``
    (N,): the camera model's Newton inverse. Compiled: 3 steps (vectorised), then more for the few whose
    last step was not below 1e-8 (the error is then ~1e-16), at most 20; numpy: 3 steps, then 12 for the
    few points not yet within 1e-6 px."""
    camera = np.asarray(camera, np.int64)
    xy = np.asarray(xy, np.float64).reshape(-1, 2)
    if camera.shape[0] != xy.shape[0]:
        raise ValueError(f"{camera.shape[0]} cameras for {xy.shape[0]} detections")
    kern = _kernels()
    if kern is not None:
        xy = np.ascontiguousarray(xy)
        camera = np.ascontiguousarray(camera)
        out = np.empty_like(xy)
        bad = _parallel(kern.undistort_rows, xy.shape[0], xy, camera, _cams_for(rig).par, out, 1e-8, 20)
        if bad:
            raise IndexError(f"detection {bad - 1}: camera index {camera[bad - 1]} out of range "
                             f"0..{rig.n_cameras - 1}")
        return out
    bad = np.flatnonzero((camera < 0) | (camera >= rig.n_cameras))
    if bad.size:
        raise IndexError(f"detection {bad[0]}: camera index {camera[bad[0]]} out of range "
                         f"0..{rig.n_cameras - 1}")
    out = np.empty_like(xy)
    order, off = camera_offsets(camera, rig.n_cameras)
    for c in range(rig.n_cameras):  # a loop over cameras, each vectorised
        idx = order[off[c]:off[c + 1]]
        if idx.size == 0:
            continue
        xn = undistort_points(rig, c, xy[idx], iterations=3)
        K = rig.K[c]
        xd = distort(rig.dist[c], xn)
        u = K[0, 0] * xd[:, 0] + K[0, 1] * xd[:, 1] + K[0, 2]
        v = K[1, 1] * xd[:, 1] + K[1, 2]
        slow = np.flatnonzero(~(np.hypot(u - xy[idx, 0], v - xy[idx, 1]) < 1e-6))
        if slow.size:
            xn[slow] = undistort_points(rig, c, xy[idx[slow]], iterations=12)
        out[idx] = xn
    return out


def _solve3(M: np.ndarray, r: np.ndarray) -> np.ndarray:
    """Solve the (P, 3, 3) symmetric systems M x = r (P, 3) by cofactors; NaN where singular."""
    a, b, c = M[:, 0, 0], M[:, 0, 1], M[:, 0, 2]
    d, e, f = M[:, 1, 1], M[:, 1, 2], M[:, 2, 2]
    A = d * f - e * e
    B = c * e - b * f
    C = b * e - c * d
    D = a * f - c * c
    E = b * c - a * e
    F = a * d - b * b
    det = a * A + b * B + c * C
    scale = np.maximum(np.abs(M).reshape(-1, 9).max(axis=1), 1e-300) ** 3
    ok = np.abs(det) > 1e-12 * scale
    inv = np.where(ok, 1.0 / np.where(ok, det, 1.0), np.nan)
    x = (A * r[:, 0] + B * r[:, 1] + C * r[:, 2]) * inv
    y = (B * r[:, 0] + D * r[:, 1] + E * r[:, 2]) * inv
    z = (C * r[:, 0] + E * r[:, 1] + F * r[:, 2]) * inv
    return np.stack([x, y, z], axis=1)


def _normal_equations(rows, rhs):
    """Per point: M = sum over views of rows rows^T, r = sum of rows * rhs. rows: 3 lists (one per unknown)
    of (P, k) arrays (k views x equations, already weighted), rhs (P, k). Returns M (P, 3, 3), r (P, 3)."""
    P = rhs.shape[0]
    M = np.empty((P, 3, 3))
    r = np.empty((P, 3))
    for i in range(3):  # 6 distinct entries and 3 right-hand sides
        for j in range(i, 3):
            M[:, i, j] = M[:, j, i] = np.einsum("pk,pk->p", rows[i], rows[j])
        r[:, i] = np.einsum("pk,pk->p", rows[i], rhs)
    return M, r


class _Cams:
    """Per-camera parameters as (C,) arrays that broadcast against (P, C) views."""

    def __init__(self, rig: CameraRig):
        self.rig = rig
        self.R = np.ascontiguousarray(rig.R, np.float64)
        self.t = np.ascontiguousarray(rig.tvec, np.float64)
        self.fx, self.fy = rig.K[:, 0, 0], rig.K[:, 1, 1]
        # the compiled kernels' camera table: fx, skew, cx, fy, cy, k1, k2, p1, p2, k3
        self.par = np.ascontiguousarray(np.concatenate([rig.K[:, 0, 0:3], rig.K[:, 1, 1:3], rig.dist[:, :5]],
                                                       axis=1), np.float64)
        C = self.R.shape[0]
        # X @ W + b gives the camera coordinates of all cameras at once, x of every camera first
        self._W = np.ascontiguousarray(self.R.transpose(1, 0, 2).reshape(3 * C, 3).T)
        self._b = self.t.T.reshape(-1)

    def to_camera(self, X):
        """Camera coordinates (3 arrays (P, C)) of world points X (P, 3)."""
        C = self.R.shape[0]
        W = self._W  # broadcasting, not matmul: BLAS is slow on tall (P, 3) @ (3, 3C) products
        xc = X[:, 0:1] * W[0] + X[:, 1:2] * W[1] + X[:, 2:3] * W[2] + self._b
        return xc[:, :C], xc[:, C:2 * C], xc[:, 2 * C:]

    def pixels(self, x, y):
        """(P, C, 2) raw pixels of undistorted normalised coordinates (x, y), each (P, C)."""
        d = self.rig.dist
        k1, k2, p1, p2, k3 = d[:, 0], d[:, 1], d[:, 2], d[:, 3], d[:, 4]
        r2 = x * x + y * y
        radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
        xy2 = 2.0 * x * y
        xd = x * radial + p1 * xy2 + p2 * (r2 + 2.0 * x * x)
        yd = y * radial + p1 * (r2 + 2.0 * y * y) + p2 * xy2
        K = self.rig.K
        return np.stack([K[:, 0, 0] * xd + K[:, 0, 1] * yd + K[:, 0, 2], K[:, 1, 1] * yd + K[:, 1, 2]], -1)


_CAMS_CACHE: dict = {}


def _cams_for(rig: CameraRig) -> _Cams:
    """`_Cams` of ``rig``, cached by identity (a few kept): batches share it."""
    hit = _CAMS_CACHE.get(id(rig))
    if hit is not None and hit.rig is rig:
        return hit
    if len(_CAMS_CACHE) > 4:
        _CAMS_CACHE.clear()
    cams = _CAMS_CACHE[id(rig)] = _Cams(rig)
    return cams


def _linear(cams: _Cams, xn, w):
    """Linear least squares per point: x (R2 X + t2) = R0 X + t0, y (R2 X + t2) = R1 X + t1 over the
    cameras with weight ``w`` (P, C) (0: not seen)."""
    R, t = cams.R, cams.t
    x, y = xn[..., 0], xn[..., 1]
    rows = [np.concatenate([(x * R[:, 2, i] - R[:, 0, i]) * w, (y * R[:, 2, i] - R[:, 1, i]) * w], axis=1)
            for i in range(3)]
    rhs = np.concatenate([(t[:, 0] - x * t[:, 2]) * w, (t[:, 1] - y * t[:, 2]) * w], axis=1)
    M, r = _normal_equations(rows, rhs)
    return _solve3(M, r)


def _gauss_newton(cams: _Cams, xn, w, X, iterations: int):
    """Gauss-Newton steps on the reprojection error in f-scaled normalised coordinates (pixels, up to the
    lens distortion's local scale), weights ``w`` (P, C)."""
    R = cams.R
    for _ in range(iterations):
        xc, yc, zc = cams.to_camera(X)
        zs = np.where(np.abs(zc) > 1e-9, zc, 1e-9)
        u, v = xc / zs, yc / zs
        s0, s1 = cams.fx * w / zs, cams.fy * w / zs
        rows = [np.concatenate([(R[:, 0, i] - u * R[:, 2, i]) * s0, (R[:, 1, i] - v * R[:, 2, i]) * s1], 1)
                for i in range(3)]
        e = np.concatenate([(u - xn[..., 0]) * (cams.fx * w), (v - xn[..., 1]) * (cams.fy * w)], axis=1)
        M, r = _normal_equations(rows, e)
        step = _solve3(M, r)
        X = X - np.where(np.isfinite(step), step, 0.0)
    return X


def reprojection_errors(cams: _Cams, X, xy) -> np.ndarray:
    """(P, C) distance in raw pixels between the observations ``xy`` (P, C, 2) and the projections of the
    points X (P, 3) (full distortion model); inf behind a camera."""
    xc, yc, zc = cams.to_camera(X)
    zs = np.where(zc > 1e-9, zc, 1e-9)
    uv = cams.pixels(xc / zs, yc / zs)
    err = np.hypot(uv[..., 0] - xy[..., 0], uv[..., 1] - xy[..., 1])
    return np.where(zc > 1e-9, err, np.inf)


_CHUNK = 8192  # points per numpy batch: the (P, C) temporaries then stay in the CPU caches


def _vectorise(n_views: int, V) -> bool:
    """Whether the block kernel (vectorised across points, every camera of every point) beats the one
    that goes point by point (only their views): where at least a fifth of the (point, camera) slots are
    views (measured: 1.6x faster at 5 views of 8 cameras)."""
    return n_views >= 0.2 * V.size


def _compiled(kern, cams: _Cams, xn, xy, V, iterations, outlier_px, min_cameras, max_drops, n_views=None):
    """The compiled kernel over views ``V`` (P, C) (rows of the flat xn (N, 2) and xy (N, 2), -1: not
    seen), on all cores: (`TriangulationResult`, views (P, C): V where used, else -1). ``xn`` None: the
    views are undistorted inside the kernel (only where `_vectorise` holds)."""
    V = np.ascontiguousarray(V, np.int64)
    P, C = V.shape
    if n_views is None:
        n_views = np.count_nonzero(V >= 0)
    xy = np.ascontiguousarray(xy, np.float64).reshape(-1, 2)
    if xn is None:
        if not _vectorise(n_views, V):
            raise ValueError("undistorted views are needed where the kernel goes point by point")
        xn = np.empty((0, 2))
    else:
        xn = np.ascontiguousarray(xn, np.float64).reshape(-1, 2)
    fn = kern.triangulate_block_rows if _vectorise(n_views, V) else kern.triangulate_rows
    X = np.empty((P, 3))
    residual = np.empty(P)
    ncam = np.empty(P, np.int64)
    used = np.empty((P, C), bool)
    error = np.empty((P, C))
    views = np.empty((P, C), np.int64)
    bad = _parallel(fn, P, xn, xy, V, cams.R, cams.t, cams.par, int(iterations), float(outlier_px),
                    int(min_cameras), int(max_drops), X, residual, ncam, used, error, views)
    if bad:
        n = xy.shape[0] if xn.shape[0] == 0 else min(xn.shape[0], xy.shape[0])
        raise IndexError(f"point {bad - 1}: a view's row is beyond the {n} detections")
    return TriangulationResult(X, residual, ncam, used, error), views


def triangulate_dense(rig: CameraRig, xn, seen, *, xy=None, iterations: int = 1, outlier_px: float = 2.0,
                      min_cameras: int = 2, max_drops: int = 2, chunk: int = _CHUNK) -> TriangulationResult:
    """Triangulate P points from their views in a dense layout: ``xn`` (P, C, 2) undistorted normalised
    coordinates (anything where not seen), ``seen`` (P, C) bool; ``xy`` (P, C, 2) raw pixels for the
    residuals (default: ``xn`` distorted again).

    Linear least squares, ``iterations`` Gauss-Newton steps; then, up to ``max_drops`` rounds, each point
    whose worst view is off by more than ``outlier_px`` pixels and that keeps at least ``min_cameras``
    cameras without it drops that view and is re-solved. Points with fewer than 2 cameras get NaN.
    Returns a `TriangulationResult` whose ``used`` and ``error`` are (P, C). The numpy implementation
    processes points in batches of ``chunk`` (the same results, faster: memory traffic bounds it)."""
    seen = np.asarray(seen, bool)
    P = seen.shape[0]
    min_cameras = max(2, int(min_cameras))
    kern = _kernels()
    if kern is not None:
        cams = _cams_for(rig)
        C = seen.shape[1]
        xn = np.asarray(xn, np.float64)
        if xy is None:
            xy = cams.pixels(np.where(seen, xn[..., 0], 0.0), np.where(seen, xn[..., 1], 0.0))
        V = np.where(seen, np.arange(P * C, dtype=np.int64).reshape(P, C), -1)
        return _compiled(kern, cams, xn.reshape(P * C, 2), np.asarray(xy, np.float64).reshape(P * C, 2), V,
                         iterations, outlier_px, min_cameras, max_drops, np.count_nonzero(seen))[0]
    if P > chunk:
        parts = [triangulate_dense(rig, xn[s:s + chunk], seen[s:s + chunk],
                                   xy=None if xy is None else xy[s:s + chunk], iterations=iterations,
                                   outlier_px=outlier_px, min_cameras=min_cameras, max_drops=max_drops,
                                   chunk=chunk) for s in range(0, P, chunk)]  # a loop over batches
        return TriangulationResult(*(np.concatenate([getattr(r, k) for r in parts])
                                     for k in ("xyz", "residual", "n_cameras", "used", "error")))
    cams = _cams_for(rig)
    xn = np.where(seen[..., None], np.asarray(xn, np.float64), 0.0)
    xy = cams.pixels(xn[..., 0], xn[..., 1]) if xy is None else np.asarray(xy, np.float64)
    used = seen.copy()
    X = _gauss_newton(cams, xn, used.astype(np.float64), _linear(cams, xn, used.astype(np.float64)),
                      iterations)
    err = reprojection_errors(cams, X, xy)
    P = X.shape[0]
    for _ in range(max_drops):
        e = np.where(used, err, -1.0)
        worst = e.argmax(axis=1)
        ncam = used.sum(axis=1)
        bad = np.flatnonzero((e[np.arange(P), worst] > outlier_px) & (ncam > min_cameras))
        if bad.size == 0:
            break
        used[bad, worst[bad]] = False
        w = used[bad].astype(np.float64)
        xb = np.where(used[bad][..., None], xn[bad], 0.0)  # a dropped view adds nothing, even a NaN
        Xb = _gauss_newton(cams, xb, w, _linear(cams, xb, w), iterations)
        X[bad] = Xb
        err[bad] = reprojection_errors(cams, Xb, xy[bad])
    ncam = used.sum(axis=1)
    with np.errstate(invalid="ignore", divide="ignore"):
        residual = np.sqrt(np.where(used, err, 0.0).__pow__(2).sum(axis=1) / ncam)
    bad_pt = (ncam < 2) | ~np.isfinite(X).all(axis=1) | ~np.isfinite(residual)
    X[bad_pt] = np.nan
    residual[bad_pt] = np.nan
    used &= ~bad_pt[:, None]
    err[~seen] = np.nan
    return TriangulationResult(X, residual, np.where(bad_pt, 0, ncam).astype(np.int64), used, err)


def to_dense(point, camera, values, n_points: int, n_cameras: int):
    """Scatter per-observation ``values`` (K, ...) into (n_points, n_cameras, ...) with a (n_points,
    n_cameras) mask; where a point has two observations in one camera the first is kept."""
    point = np.asarray(point, np.int64)
    camera = np.asarray(camera, np.int64)
    values = np.asarray(values)
    key = point * n_cameras + camera
    uniq, first = np.unique(key, return_index=True)
    out = np.zeros((n_points * n_cameras,) + values.shape[1:], values.dtype)
    out[uniq] = values[first]
    mask = np.zeros(n_points * n_cameras, bool)
    mask[uniq] = True
    return out.reshape((n_points, n_cameras) + values.shape[1:]), mask.reshape(n_points, n_cameras)


def _out_of_range(n, frame, camera, label, n_frames, n_labels, n_cameras):
    raise IndexError(f"detection {n}: frame {frame[n]}, label {label[n]} or camera {camera[n]} out of range "
                     f"(frames 0..{n_frames - 1}, labels 0..{n_labels - 1}, cameras 0..{n_cameras - 1})")


def triangulate_labelled(rig: CameraRig, frame, camera, label, xy, xn, n_frames: int, n_labels: int, *,
                         min_cameras: int = 2, outlier_px: float = 1.0, iterations: int = 1):
    """Triangulate labelled detections: one point per (frame, label) seen by at least ``min_cameras``
    cameras (a second detection of a label in one camera and frame is ignored; label -1 is skipped).
    ``xy`` (N, 2) raw pixels; ``xn`` (N, 2) their `undistort_detections`, or None to have them undistorted
    here (fused into the triangulation kernel where it is compiled: the fastest way from raw pixels).

    Returns (frame (P,), label (P,), `TriangulationResult`, views (P, C) detection rows, -1 where none),
    points sorted by frame then label."""
    frame = np.asarray(frame, np.int64)
    label = np.asarray(label, np.int64)
    camera = np.asarray(camera, np.int64)
    C = rig.n_cameras
    min_cameras = max(2, int(min_cameras))
    kern = _kernels()
    dense = n_frames * n_labels <= 4 * max(int(np.count_nonzero(label >= 0)), 1) + 1024
    if kern is not None and dense:  # one pass to the (frame, label) table, one over it; then the kernel
        if not frame.shape == camera.shape == label.shape:
            raise ValueError(f"frame, camera and label differ in length: {frame.shape[0]}, "
                             f"{camera.shape[0]}, {label.shape[0]}")
        uk, V, n_views, bad = kern.label_table(np.ascontiguousarray(frame), np.ascontiguousarray(camera),
                                               np.ascontiguousarray(label), int(n_frames), int(n_labels), C,
                                               min_cameras, np.empty(n_frames * n_labels * C, np.int64))
        if bad:
            _out_of_range(bad - 1, frame, camera, label, n_frames, n_labels, C)
        if xn is None and not _vectorise(n_views, V):
            xn = undistort_detections(rig, camera, xy)
        res, views = _compiled(kern, _cams_for(rig), xn, xy, V, iterations, outlier_px, min_cameras, 2,
                               n_views)
        return uk // n_labels, uk % n_labels, res, views
    if xn is None:
        xn = undistort_detections(rig, camera, xy)
    rows = np.flatnonzero(label >= 0)
    bad = rows[(frame[rows] < 0) | (frame[rows] >= n_frames) | (label[rows] >= n_labels) | (camera[rows] < 0)
               | (camera[rows] >= C)]
    if bad.size:
        _out_of_range(bad[0], frame, camera, label, n_frames, n_labels, C)
    key = frame[rows] * n_labels + label[rows]
    if dense:  # a dense (frame, label) table: no sorting
        slot = key * C + camera[rows]
        table = np.full(n_frames * n_labels * C, -1, np.int64)
        table[slot[::-1]] = rows[::-1]  # the first row of a (frame, label, camera) wins
        V = table.reshape(-1, C)
        uk = np.flatnonzero((V >= 0).sum(axis=1) >= min_cameras)
        V = V[uk]
        seen = V >= 0
    else:
        uk, inv = np.unique(key, return_inverse=True)
        V, seen = to_dense(inv, camera[rows], rows, uk.size, C)
        ok = seen.sum(axis=1) >= min_cameras
        V, seen, uk = V[ok], seen[ok], uk[ok]
        V = np.where(seen, V, -1)
    if kern is not None:  # the kernel reads the views' rows itself: no (P, C, 2) copies
        res, views = _compiled(kern, _cams_for(rig), xn, xy, V, iterations, outlier_px, min_cameras, 2)
        return uk // n_labels, uk % n_labels, res, views
    Vi = np.maximum(V, 0)
    res = triangulate_dense(rig, np.asarray(xn)[Vi], seen, xy=np.asarray(xy)[Vi], iterations=iterations,
                            outlier_px=outlier_px, min_cameras=min_cameras)
    return uk // n_labels, uk % n_labels, res, np.where(res.used, V, -1)

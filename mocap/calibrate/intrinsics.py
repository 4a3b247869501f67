"""Per-camera intrinsics from board views: ``cv2.calibrateCamera``, outlier views dropped, recalibrated.

K (3, 3) px, OpenCV's convention; dist (5,) k1 k2 p1 p2 k3 with the coefficients the model leaves out at 0.
Board poses (rvec, tvec) take board points (metres) into the camera.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["DISTORTION_MODELS", "IntrinsicsFit", "calibrate_intrinsics", "view_pose", "distortion_flags"]

# model name -> the coefficients it fits (the others are held at 0)
DISTORTION_MODELS = {
    "none": (),
    "k1": ("k1",),
    "k1k2": ("k1", "k2"),
    "k1k2p1p2": ("k1", "k2", "p1", "p2"),
    "k1k2p1p2k3": ("k1", "k2", "p1", "p2", "k3"),
}


def distortion_flags(model: str) -> int:
    """``cv2.calibrateCamera`` flags for a model of `DISTORTION_MODELS`."""
    import cv2

    if model not in DISTORTION_MODELS:
        raise ValueError(f"unknown distortion model {model!r}; allowed: {', '.join(DISTORTION_MODELS)}")
    fit = DISTORTION_MODELS[model]
    flags = 0
    if "k1" not in fit:
        flags |= cv2.CALIB_FIX_K1
    if "k2" not in fit:
        flags |= cv2.CALIB_FIX_K2
    if "k3" not in fit:
        flags |= cv2.CALIB_FIX_K3
    if "p1" not in fit:
        flags |= cv2.CALIB_ZERO_TANGENT_DIST
    return flags


@dataclass
class IntrinsicsFit:
    """K (3, 3), dist (5,), rms px over the used views, used (V,) bool per input view, view_rms (V,) px
    per view (with the final intrinsics; NaN where the pose failed), rvecs/tvecs (V, 3) board -> camera."""

    K: np.ndarray
    dist: np.ndarray
    rms: float
    used: np.ndarray
    view_rms: np.ndarray
    rvecs: np.ndarray
    tvecs: np.ndarray


def view_pose(obj: np.ndarray, xy: np.ndarray, K: np.ndarray, dist: np.ndarray):
    """(rvec, tvec, rms px) of a planar board view with known intrinsics: IPPE then Levenberg-Marquardt."""
    import cv2

    obj = np.ascontiguousarray(obj, np.float64).reshape(-1, 1, 3)
    img = np.ascontiguousarray(xy, np.float64).reshape(-1, 1, 2)
    ok, rvecs, tvecs, _ = cv2.solvePnPGeneric(obj, img, K, dist, flags=cv2.SOLVEPNP_IPPE)
    if not ok or len(rvecs) == 0:
        ok, rvec, tvec = cv2.solvePnP(obj, img, K, dist, flags=cv2.SOLVEPNP_ITERATIVE)
        if not ok:
            return None, None, np.nan
        rvecs, tvecs = [rvec], [tvec]
    best = None
    for r, t in zip(rvecs, tvecs, strict=True):
        r, t = cv2.solvePnPRefineLM(obj, img, K, dist, r.copy(), t.copy())
        proj, _ = cv2.projectPoints(obj, r, t, K, dist)
        e = float(np.sqrt(np.mean(np.sum((proj - img) ** 2, axis=-1))))
        if best is None or e < best[2]:
            best = (r.reshape(3), t.reshape(3), e)
    return best


def calibrate_intrinsics(obj_points: list[np.ndarray], img_points: list[np.ndarray], size, *,
                         model: str = "k1k2p1p2k3", outlier_factor: float = 3.0,
                         outlier_floor_px: float = 0.5,
                         max_rounds: int = 3, K0: np.ndarray | None = None, fix_aspect: bool = False,
                         fix_principal_point: bool = False) -> IntrinsicsFit:
    """Intrinsics of one camera from its board views (obj (n, 3) metres, img (n, 2) px per view).

    A view whose RMS error exceeds ``max(outlier_factor * median, outlier_floor_px)`` is dropped and the
    camera recalibrated, up to ``max_rounds`` times. ``K0``: an initial guess (else OpenCV's planar start)."""
    import cv2

    V = len(obj_points)
    flags = distortion_flags(model)
    if K0 is not None:
        flags |= cv2.CALIB_USE_INTRINSIC_GUESS
    if fix_aspect:
        flags |= cv2.CALIB_FIX_ASPECT_RATIO
    if fix_principal_point:
        flags |= cv2.CALIB_FIX_PRINCIPAL_POINT
    obj = [np.ascontiguousarray(o, np.float32).reshape(-1, 1, 3) for o in obj_points]
    img = [np.ascontiguousarray(p, np.float32).reshape(-1, 1, 2) for p in img_points]
    used = np.ones(V, bool)
    crit = (cv2.TERM_CRITERIA_COUNT + cv2.TERM_CRITERIA_EPS, 100, 1e-10)
    K = None if K0 is None else np.array(K0, np.float64)
    rv = np.full((V, 3), np.nan)
    tv = np.full((V, 3), np.nan)
    view_rms = np.full(V, np.nan)
    for _ in range(max_rounds + 1):
        idx = np.flatnonzero(used)
        K_in = np.array(K if K is not None else np.eye(3), np.float64)
        _, K_out, d_out, rvecs, tvecs = cv2.calibrateCamera([obj[i] for i in idx], [img[i] for i in idx],
                                                            (int(size[0]), int(size[1])), K_in, np.zeros(5),
                                                            flags=flags, criteria=crit)
        K, dist = np.array(K_out, np.float64), np.array(d_out, np.float64).reshape(-1)[:5]
        rv[idx] = np.array(rvecs).reshape(-1, 3)
        tv[idx] = np.array(tvecs).reshape(-1, 3)
        view_rms[idx] = _view_errors([obj_points[i] for i in idx], [img_points[i] for i in idx], K, dist,
                                     rv[idx], tv[idx])
        med = float(np.median(view_rms[idx]))
        bad = used & ~(view_rms <= max(outlier_factor * med, outlier_floor_px))
        if not bad.any() or used.sum() - bad.sum() < 3:
            break
        used &= ~bad
        flags |= cv2.CALIB_USE_INTRINSIC_GUESS  # the next round starts from this one
    # the dropped views: their poses and errors with the final intrinsics
    for i in np.flatnonzero(~used):
        r, t, e = view_pose(obj_points[i], img_points[i], K, dist)
        if r is not None:
            rv[i], tv[i], view_rms[i] = r, t, e
    rms = float(np.sqrt(np.mean(view_rms[used] ** 2)))
    return IntrinsicsFit(K, dist, rms, used, view_rms, rv, tv)


def _view_errors(obj_points, img_points, K, dist, rv, tv) -> np.ndarray:
    """RMS reprojection error (px) of each view at its pose, all views projected at once."""
    from mocap.calibrate.bundle import rotation_matrix

    n = np.array([len(o) for o in obj_points])
    view = np.repeat(np.arange(len(n)), n)
    obj = np.concatenate(obj_points).astype(np.float64)
    img = np.concatenate(img_points).astype(np.float64)
    Xc = np.einsum("nij,nj->ni", rotation_matrix(rv)[view], obj) + tv[view]
    x, y = Xc[:, 0] / Xc[:, 2], Xc[:, 1] / Xc[:, 2]
    k1, k2, p1, p2, k3 = dist
    r2 = x * x + y * y
    radial = 1 + r2 * (k1 + r2 * (k2 + r2 * k3))
    xd = x * radial + 2 * p1 * x * y + p2 * (r2 + 2 * x * x)
    yd = y * radial + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y
    e2 = (K[0, 0] * xd + K[0, 1] * yd + K[0, 2] - img[:, 0]) ** 2 + (K[1, 1] * yd + K[1, 2] - img[:, 1]) ** 2
    return np.sqrt(np.bincount(view, e2, len(n)) / n)

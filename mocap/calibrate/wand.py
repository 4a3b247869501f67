"""Wand detections: three collinear markers at known spacing, seen as unlabelled blobs.

Per camera and frame with exactly three blobs that lie on a line, the middle blob is the middle marker;
the end nearer the middle (in the image) is taken as the end of the shorter gap, checked and flipped
later against the triangulated wand. Initial camera poses for a wand alone come from essential matrices
between camera pairs (undistorted with the given intrinsics), scaled by the wand's length, chained along a
maximum spanning tree of shared frames.
"""

from __future__ import annotations

import numpy as np

from mocap.errors import MocapError

__all__ = ["read_wand", "label_wand", "undistort", "triangulate", "init_from_wand", "fit_wand_frames",
           "flip_ends"]


def read_wand(path, camera_names):
    """(frame (N,), cam (N,), xy (N, 2)) of a wand CSV (``frame,camera,x,y[,marker]``; markers ignored)."""
    from mocap.io.wand_csv import read_wand_csv

    try:
        w = read_wand_csv(path, camera_names)
    except (ValueError, OSError, UnicodeDecodeError) as e:
        raise MocapError(f"{path}: {e}".replace(f"{path}: {path}: ", f"{path}: ")) from None
    return w.frame, w.camera, w.xy


def label_wand(frame, cam, xy, spacing, *, collinear_px: float = 3.0, collinear_frac: float = 0.03):
    """Frames and cameras that show the wand: (frame (K,), cam (K,), xy (K, 3, 2)) with the blobs ordered
    as the markers (spacing order). Keeps (frame, camera) groups of exactly 3 blobs whose middle one is
    within max(collinear_px, collinear_frac x length) of the line through the ends."""
    frame, cam, xy = np.asarray(frame), np.asarray(cam), np.asarray(xy, np.float64)
    key = frame.astype(np.int64) * 4096 + cam
    order = np.argsort(key, kind="stable")
    key, xy_s = key[order], xy[order]
    uk, start, count = np.unique(key, return_index=True, return_counts=True)
    sel = count == 3
    idx = start[sel][:, None] + np.arange(3)
    pts = xy_s[idx]  # (K, 3, 2)
    # order along the line: project on the direction between the two farthest blobs
    d = np.linalg.norm(pts[:, :, None] - pts[:, None], axis=-1)
    far = np.argmax(d.reshape(-1, 9), axis=1)
    i0, i1 = far // 3, far % 3
    k = np.arange(len(pts))
    u = pts[k, i1] - pts[k, i0]
    length = np.linalg.norm(u, axis=1)
    u = u / np.maximum(length, 1e-9)[:, None]
    s = np.einsum("kij,kj->ki", pts - pts[k, i0][:, None], u)
    o = np.argsort(s, axis=1)
    pts = np.take_along_axis(pts, o[:, :, None], axis=1)
    n = np.stack([-u[:, 1], u[:, 0]], axis=1)
    off = np.abs(np.einsum("kj,kj->k", pts[:, 1] - pts[:, 0], n))
    ok = (off <= np.maximum(collinear_px, collinear_frac * length)) & (length > 1e-6)
    # ends: the shorter image gap is taken as the shorter wand gap
    sp = np.sort(np.asarray(spacing, np.float64))
    g_first_short = (sp[1] - sp[0]) <= (sp[2] - sp[1])
    d01 = np.linalg.norm(pts[:, 1] - pts[:, 0], axis=1)
    d12 = np.linalg.norm(pts[:, 2] - pts[:, 1], axis=1)
    flip = (d01 > d12) if g_first_short else (d01 < d12)
    pts[flip] = pts[flip][:, ::-1]
    fr, cm = uk[sel] // 4096, uk[sel] % 4096
    return fr[ok], cm[ok], pts[ok]


def undistort(K, dist, xy):
    """Normalised undistorted coordinates (..., 2) of raw pixels (..., 2) for one camera."""
    import cv2

    shp = np.shape(xy)
    pts = np.ascontiguousarray(np.reshape(xy, (-1, 1, 2)), np.float64)
    crit = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 50, 1e-12)
    out = cv2.undistortPoints(pts, K, dist, None, None, criteria=crit)
    return out.reshape(shp)


def triangulate(Ps: np.ndarray, xn: np.ndarray, valid: np.ndarray) -> np.ndarray:
    """Linear (DLT) triangulation: Ps (C, 3, 4) normalised projection matrices [R|t], xn (N, C, 2)
    undistorted normalised coordinates, valid (N, C) bool -> (N, 3) (NaN with fewer than 2 views)."""
    xn = np.asarray(xn, np.float64)
    valid = np.asarray(valid, bool)
    out = np.full((xn.shape[0], 3), np.nan)
    ok = valid.sum(axis=1) >= 2
    if not ok.any():
        return out
    x, v = xn[ok], valid[ok]
    x = np.where(v[..., None], x, 0.0)  # an unseen point may hold NaN: it must not reach the SVD
    A1 = x[..., 0, None] * Ps[None, :, 2] - Ps[None, :, 0]  # (n, C, 4)
    A2 = x[..., 1, None] * Ps[None, :, 2] - Ps[None, :, 1]
    A = np.concatenate([A1, A2], axis=1) * np.concatenate([v, v], axis=1)[..., None]
    _, _, Vt = np.linalg.svd(A)
    X = Vt[:, -1]
    w = X[:, 3]
    finite = np.abs(w) > 1e-12 * np.linalg.norm(X, axis=1)  # else a point at infinity: NaN
    Xs = np.full((len(X), 3), np.nan)
    Xs[finite] = X[finite, :3] / w[finite, None]
    out[ok] = Xs
    return out


def _pair_pose(xa, xb, wand_len):
    """(T b-camera -> a-camera 4x4, inlier count) from matched normalised points (n, 3, 2) of the wand in
    two cameras, scaled so the triangulated wand has length ``wand_len``."""
    import cv2

    pa, pb = xa.reshape(-1, 2), xb.reshape(-1, 2)
    E, mask = cv2.findEssentialMat(pa, pb, np.eye(3), method=cv2.RANSAC, prob=0.9999, threshold=1e-3)
    if E is None or E.shape != (3, 3):
        return None, 0
    n, R, t, mask2 = cv2.recoverPose(E, pa, pb, np.eye(3), mask=mask)
    # R, t: x_a = R x_b + t? recoverPose gives the pose of camera b relative to a: x_b = R x_a + t
    Pa = np.hstack([np.eye(3), np.zeros((3, 1))])
    Pb = np.hstack([R, t.reshape(3, 1)])
    X = triangulate(np.stack([Pa, Pb]), np.stack([pa, pb], axis=1), np.ones((len(pa), 2), bool))
    X = X.reshape(-1, 3, 3)
    L = np.linalg.norm(X[:, 2] - X[:, 0], axis=1)
    good = np.isfinite(L) & (L > 0)
    if good.sum() < 5:
        return None, 0
    scale = wand_len / np.median(L[good])
    T_ba = np.eye(4)  # a-camera -> b-camera
    T_ba[:3, :3] = R
    T_ba[:3, 3] = t.reshape(3) * scale
    from mocap.calibrate.extrinsics import inv

    return inv(T_ba), int(n)


def init_from_wand(n_cams, frames, cams, pts_n, spacing, *, min_shared: int = 20, root: int | None = None):
    """Initial rig -> camera transforms (list of 4x4 or None) from labelled wand views (normalised,
    undistorted points (K, 3, 2) per (frame, camera)); and the shared-frame counts {(a, b): n}."""
    from mocap.calibrate.extrinsics import inv, spanning_tree

    wand_len = float(np.max(spacing) - np.min(spacing))
    by = {}
    for i, (f, c) in enumerate(zip(frames.tolist(), cams.tolist(), strict=True)):
        by.setdefault(f, {})[c] = i
    shared: dict = {}
    for m in by.values():
        cs = sorted(m)
        for i, a in enumerate(cs):
            for b in cs[i + 1:]:
                shared.setdefault((a, b), []).append((m[a], m[b]))
    edges, rel = {}, {}
    for (a, b), pairs in shared.items():
        if len(pairs) < min_shared:
            continue
        ia, ib = np.array(pairs).T
        T, n = _pair_pose(pts_n[ia], pts_n[ib], wand_len)
        if T is None:
            continue
        rel[(a, b)] = T
        edges[(a, b)] = n
    if root is None:
        deg = np.zeros(n_cams)
        for (a, b), n in edges.items():
            deg[a] += n
            deg[b] += n
        root = int(np.argmax(deg))
    T_cam: list = [None] * n_cams
    T_cam[root] = np.eye(4)
    for a, b in spanning_tree(n_cams, edges, root):
        T_ab = rel[(a, b)] if (a, b) in rel else inv(rel[(b, a)])
        T_cam[b] = inv(T_ab) @ T_cam[a]
    return T_cam, edges, root


def _projections(T_cam):
    return np.stack([T[:3, :] for T in T_cam])


def fit_wand_frames(T_cam, frames, cams, pts_n, spacing):
    """Triangulate each frame's markers from every camera that sees it: (uframes (F,), X (F, 3, 3))."""
    uf, inv_idx = np.unique(frames, return_inverse=True)
    C = len(T_cam)
    xn = np.zeros((len(uf), C, 3, 2))
    valid = np.zeros((len(uf), C), bool)
    xn[inv_idx, cams] = pts_n
    valid[inv_idx, cams] = True
    Ps = _projections(T_cam)
    X = np.stack([triangulate(Ps, xn[:, :, k], valid) for k in range(3)], axis=1)
    return uf, X


def flip_ends(T_cam, frames, cams, pts_n, X_by_frame: dict) -> np.ndarray:
    """(K,) bool: views whose reversed marker order reprojects much closer to the triangulated wand (the
    image-gap rule fails under strong foreshortening)."""
    Ps = _projections(T_cam)
    Xs = np.stack([X_by_frame.get(int(f), np.full((3, 3), np.nan)) for f in frames])  # (K, 3, 3)
    P = Ps[cams]  # (K, 3, 4)
    Xh = np.concatenate([Xs, np.ones(Xs.shape[:2] + (1,))], axis=2)
    x = np.einsum("kij,kmj->kmi", P, Xh)
    proj = x[..., :2] / x[..., 2:3]
    e_fwd = np.sum(np.linalg.norm(proj - pts_n, axis=2), axis=1)
    e_rev = np.sum(np.linalg.norm(proj - pts_n[:, ::-1], axis=2), axis=1)
    return np.isfinite(Xs).all(axis=(1, 2)) & (e_rev < 0.5 * e_fwd)

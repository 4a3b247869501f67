"""Correspondence of unlabelled 2D blobs across cameras, vectorised over all frames of a capture.

1. **Epipolar pairs**, per camera pair (i, j): every blob a of camera i defines a line in camera j; all
   those lines pass through the epipole, so each line (and each blob b of camera j, through the line
   joining it to the epipole) has an angle in the pencil of lines. Sorting the blobs of camera j by
   (frame, angle) turns the search for b near a's line into two ``searchsorted`` calls per blob; the
   angular window of each blob follows from the pixel tolerance and its distance to the epipole (blobs
   near the epipole, whose angle is ill-defined, are paired with every blob of their frame). The
   candidates are then checked by the symmetric epipolar distance in pixels.
2. **Triangles**: a pair (a, b) of cameras (i, j) is triangulated and projected into every camera k > j;
   a blob c of camera k that is an epipolar candidate of a and lies within the reprojection tolerance of
   the projection closes a triangle (a, b, c): three views that agree on one 3D point. Wrong pairings
   (two markers on one epipolar line, stray reflections) rarely close a triangle.
3. **Points**: blobs linked by triangle edges form connected components (scipy's ``csgraph``). A
   component with at most one blob per camera is one point: triangulated with outlier-camera dropping.
   Components with two blobs in one camera (two markers joined by a wrong triangle, or a merged blob)
   are split: every triangle becomes a hypothesis, extended with the component's blobs that it
   reprojects onto, and hypotheses are accepted greedily (most cameras, then smallest residual), each
   blob used at most once, in vectorised rounds.
4. Points with fewer than ``min_cameras`` cameras or a residual above ``max_residual_px`` are rejected;
   the detections left unused go through steps 1-4 again (``passes``).
5. Two-camera points: the leftover blobs paired by mutual best epipolar pairs, kept where they continue a
   trajectory from the neighbouring frames (`_bridges`; or every unambiguous pair when ``min_cameras``
   is 2).

Frames are independent: the capture is processed in blocks of whole frames (``chunk`` detections).
Loops run over blocks, camera pairs and triples, and acceptance rounds only; never over frames, points or
blobs.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from mocap.cameras import CameraRig
from mocap.reconstruct.triangulation import _cams_for, _linear, triangulate_dense

__all__ = ["CorrespondenceResult", "epipolar_pairs", "correspond"]

_KEY_SPAN = 10.0  # frame * _KEY_SPAN + pi + angle: angles (shifted copies in [-pi, 2pi)) fit in one frame


@dataclass(frozen=True, eq=False)
class CorrespondenceResult:
    """frame (P,), xyz (P, 3) metres, residual (P,) px, n_cameras (P,); views (P, C) int: the detection
    row used by each point in each camera (-1 none); assignment (N,) int: each detection's point (-1:
    unused, e.g. a ghost); stats: counts for the report."""

    frame: np.ndarray
    xyz: np.ndarray
    residual: np.ndarray
    n_cameras: np.ndarray
    views: np.ndarray
    assignment: np.ndarray
    stats: dict


def _relative(rig: CameraRig, i: int, j: int, R_all=None):
    """Rotation and translation from camera i's frame to camera j's: X_j = R X_i + t; essential matrix."""
    R_all = np.asarray(rig.R) if R_all is None else R_all
    R = R_all[j] @ R_all[i].T
    t = rig.tvec[j] - R @ rig.tvec[i]
    tx = np.array([[0, -t[2], t[1]], [t[2], 0, -t[0]], [-t[1], t[0], 0]])
    return R, t, tx @ R


def _pencil_basis(e: np.ndarray):
    """Orthonormal u, v spanning the lines through the (homogeneous) epipole e (lines l with l . e = 0)."""
    e = e / np.linalg.norm(e)
    a = np.eye(3)[np.argmin(np.abs(e))]
    u = np.cross(e, a)
    u /= np.linalg.norm(u)
    return u, np.cross(e, u)


def _mm(A, M):
    """A (K, 3) @ M (3, n) by broadcasting (BLAS is slow on such tall products, more so on a busy machine)."""
    return A[:, 0:1] * M[0] + A[:, 1:2] * M[1] + A[:, 2:3] * M[2]


def _homog(xn):
    return np.column_stack([xn, np.ones(xn.shape[0])])


def _pair_geometry(rig: CameraRig, i: int, j: int, R_all=None) -> dict:
    """Constants of the epipolar search of cameras (i, j): essential matrix, epipole, pencil basis."""
    _, t, E = _relative(rig, i, j, R_all)
    u, v = _pencil_basis(t)  # the epipole in camera j is t (camera i's centre seen from j)
    return {"t": t, "E": E, "u": u, "v": v, "ut": np.cross(u, t), "vt": np.cross(v, t), "Eu": E.T @ u,
            "Ev": E.T @ v, "fi": 0.5 * (rig.K[i, 0, 0] + rig.K[i, 1, 1]),
            "fj": 0.5 * (rig.K[j, 0, 0] + rig.K[j, 1, 1])}


def epipolar_pairs(rig: CameraRig, i: int, j: int, frame_a, xn_a, frame_b, xn_b, tol_px: float,
                   geometry: dict | None = None):
    """Candidate pairs between blobs A of camera i and B of camera j (undistorted normalised ``xn_*``,
    ``frame_*`` each): (ia, ib) index arrays into A and B of the pairs in the same frame whose symmetric
    epipolar distance is below ``tol_px`` pixels (in each camera's focal length). ``geometry``: the pair's
    `_pair_geometry` (computed when not given)."""
    g_ = geometry or _pair_geometry(rig, i, j)
    E, u, v, fi, fj = g_["E"], g_["u"], g_["v"], g_["fi"], g_["fj"]
    xa, ya, xb, yb = xn_a[:, 0], xn_a[:, 1], xn_b[:, 0], xn_b[:, 1]
    # a's line E a in the pencil basis: (p, q) = (a . E^T u, a . E^T v); its angle and the angle's
    # half-width from a's own tolerance, |d phi / d a| * tol
    Eu, Ev = g_["Eu"], g_["Ev"]
    pa = xa * Eu[0] + ya * Eu[1] + Eu[2]
    qa = xa * Ev[0] + ya * Ev[1] + Ev[2]
    phi_a = np.arctan2(qa, pa) % np.pi
    n2 = np.maximum(pa * pa + qa * qa, 1e-300)
    da = np.hypot(pa * Ev[0] - qa * Eu[0], pa * Ev[1] - qa * Eu[1]) / n2 * (tol_px / fi)
    # b's line through the epipole, t x b: (p, q) = (b . (u x t), b . (v x t))
    ut, vt = g_["ut"], g_["vt"]
    pb = xb * ut[0] + yb * ut[1] + ut[2]
    qb = xb * vt[0] + yb * vt[1] + vt[2]
    phi_b = np.arctan2(qb, pb) % np.pi
    # distance of b from the line at angle phi + d: d * |w . b| / |line_xy|, w = d line / d phi
    r = np.maximum(np.hypot(pb, qb), 1e-300)
    c, s_ = pb / r, qb / r
    ub = xb * u[0] + yb * u[1] + u[2]
    vb = xb * v[0] + yb * v[1] + v[2]
    lxy = np.hypot(c * u[0] + s_ * v[0], c * u[1] + s_ * v[1])
    db = (tol_px / fj) * lxy / np.maximum(np.abs(c * vb - s_ * ub), 1e-300)
    q = int(0.99 * (db.size - 1))
    cap = float(np.partition(db, q)[q]) if db.size else 0.0  # the 99th percentile
    cap = min(cap, 0.25)
    wide = db > cap
    # narrow b's: sorted keys with copies shifted by -pi and +pi for the wrap-around of the angle
    nb = np.flatnonzero(~wide)
    key_b = (frame_b[nb] * _KEY_SPAN + np.pi + phi_b[nb])[None, :] + np.array([-np.pi, 0.0, np.pi])[:, None]
    key_b = key_b.reshape(-1)
    idx_b = np.tile(nb, 3)
    o = np.argsort(key_b, kind="stable")
    key_b, idx_b = key_b[o], idx_b[o]
    half = np.minimum(da + cap, 0.5 * np.pi - 1e-9)
    centre = frame_a * _KEY_SPAN + np.pi + phi_a
    lo = np.searchsorted(key_b, centre - half, "left")
    hi = np.searchsorted(key_b, centre + half, "right")
    cnt = hi - lo
    ia = np.repeat(np.arange(xn_a.shape[0]), cnt)
    start = np.repeat(lo - np.concatenate([[0], np.cumsum(cnt)[:-1]]), cnt)
    ib = idx_b[np.arange(ia.size) + start]
    # wide b's (near the epipole): every a of the same frame
    wb = np.flatnonzero(wide)
    if wb.size:
        fa_sorted = np.argsort(frame_a, kind="stable")
        fa = frame_a[fa_sorted]
        lo2 = np.searchsorted(fa, frame_b[wb], "left")
        hi2 = np.searchsorted(fa, frame_b[wb], "right")
        c2 = hi2 - lo2
        ib2 = np.repeat(wb, c2)
        s2 = np.repeat(lo2 - np.concatenate([[0], np.cumsum(c2)[:-1]]), c2)
        ia2 = fa_sorted[np.arange(ib2.size) + s2]
        ia, ib = np.concatenate([ia, ia2]), np.concatenate([ib, ib2])
    # exact test: symmetric epipolar distance in pixels
    l_j = _mm(_homog(xn_a), E.T)[ia]  # a's line in camera j (all a first: a gather beats a product)
    xb = xn_b[ib]
    d_j = np.abs(l_j[:, 0] * xb[:, 0] + l_j[:, 1] * xb[:, 1] + l_j[:, 2]) * fj / np.hypot(l_j[:, 0],
                                                                                      l_j[:, 1])
    ok = d_j < tol_px
    ia, ib = ia[ok], ib[ok]
    l_i = _mm(_homog(xn_b), E)[ib]
    xa = xn_a[ia]
    d_i = np.abs(l_i[:, 0] * xa[:, 0] + l_i[:, 1] * xa[:, 1] + l_i[:, 2]) * fi / np.hypot(l_i[:, 0],
                                                                                      l_i[:, 1])
    ok = d_i < tol_px
    return ia[ok], ib[ok]


def _dot(u, v):
    return u[:, 0] * v[:, 0] + u[:, 1] * v[:, 1] + u[:, 2] * v[:, 2]


def _midpoints(O1, d1, O2, d2):
    """Closest-approach midpoints of rays O1 + s d1, O2 + t d2 (d (K, 3); O (3,) or (K, 3)), and s, t (depth
    along d)."""
    w = O1 - O2
    a = _dot(d1, d1)
    b = _dot(d1, d2)
    c = _dot(d2, d2)
    if w.ndim == 1:
        d = d1[:, 0] * w[0] + d1[:, 1] * w[1] + d1[:, 2] * w[2]
        e = d2[:, 0] * w[0] + d2[:, 1] * w[1] + d2[:, 2] * w[2]
    else:
        d, e = _dot(d1, w), _dot(d2, w)
    den = a * c - b * b
    den = np.where(np.abs(den) > 1e-15, den, np.nan)
    s = (b * e - c * d) / den
    t = (a * e - b * d) / den
    return 0.5 * (O1 + s[:, None] * d1 + O2 + t[:, None] * d2), s, t


def _project_norm(rig_R, rig_t, k, X):
    """Undistorted normalised coordinates and depth of X (K, 3) in camera k."""
    Rk = rig_R[k]  # broadcasting, not matmul: BLAS is slow on tall (K, 3) @ (3, 3) products
    xc = X[:, 0:1] * Rk[:, 0] + X[:, 1:2] * Rk[:, 1] + X[:, 2:3] * Rk[:, 2] + rig_t[k]
    z = xc[:, 2]
    zs = np.where(z > 1e-9, z, 1e-9)
    return xc[:, :2] / zs[:, None], z


_CHUNK_DETECTIONS = 40_000  # detections per block of whole frames (the arrays then stay in the caches)


def correspond(rig: CameraRig, frame, camera, xy, xn, n_frames: int, *, epipolar_px: float = 2.0,
               reprojection_px: float = 2.0, min_cameras: int = 3, max_residual_px: float = 1.5,
               outlier_px: float = 1.0, iterations: int = 1, passes: int = 2, two_camera_gate: float = 0.05,
               chunk: int = _CHUNK_DETECTIONS) -> CorrespondenceResult:
    """3D points from unlabelled detections (rows ``frame``, ``camera``, raw pixels ``xy``, undistorted
    normalised ``xn``; sorted by frame); see the module docstring. Thresholds in pixels. After the first
    pass, the detections left unused are matched again (``passes`` in all): blobs freed by a rejected or
    split hypothesis get a second chance. Then the blobs still unused that pair unambiguously between two
    cameras make 2-camera points where they bridge a one-frame hole: a point of 3+ cameras lies within
    ``two_camera_gate`` metres in the previous or next frame and its marker has no point in this frame
    (0: no 2-camera points, unless ``min_cameras`` is 2). Frames are independent, so the capture is
    processed in blocks of whole frames holding about ``chunk`` detections each (memory traffic, not
    arithmetic, bounds numpy)."""
    frame = np.asarray(frame, np.int64)
    camera = np.asarray(camera, np.int64)
    xy = np.asarray(xy, np.float64)
    xn = np.asarray(xn, np.float64)
    kw = dict(epipolar_px=epipolar_px, reprojection_px=reprojection_px, min_cameras=min_cameras,
              max_residual_px=max_residual_px, outlier_px=outlier_px, iterations=iterations, passes=passes,
              two_camera_gate=two_camera_gate)
    N = frame.shape[0]
    if N and (np.diff(frame) < 0).any():
        raise ValueError("detections must be sorted by frame")
    if N <= chunk:
        return _correspond_block(rig, frame, camera, xy, xn, **kw)
    # block boundaries on frame changes near multiples of chunk rows
    starts = np.searchsorted(frame, frame[np.arange(0, N, chunk)], "left")
    bounds = np.unique(np.concatenate([starts, [N]]))
    parts = [(_correspond_block(rig, frame[a:b], camera[a:b], xy[a:b], xn[a:b], **kw), a)
             for a, b in zip(bounds[:-1], bounds[1:], strict=True)]  # a loop over blocks of frames
    stats: dict = {}
    for r, _ in parts:
        for k, v in r.stats.items():
            stats[k] = stats.get(k, 0) + v
    V = np.concatenate([np.where(r.views >= 0, r.views + a, -1) for r, a in parts])
    assignment = np.full(N, -1, np.int64)
    pr, pc = np.nonzero(V >= 0)
    assignment[V[pr, pc]] = pr
    cat = lambda name: np.concatenate([getattr(r, name) for r, _ in parts])  # noqa: E731
    return CorrespondenceResult(cat("frame"), cat("xyz"), cat("residual"), cat("n_cameras"), V, assignment,
                                stats)


def _bridges(r: CorrespondenceResult, frame, xyz, gate: float, max_rounds: int = 240) -> np.ndarray:
    """(len(r.frame),) bool: the 2-camera points of ``r`` that continue a trajectory: a point of (frame,
    xyz), or an already accepted 2-camera point, lies within ``gate`` metres in the previous or next frame
    and no point of this frame is nearer to it (its marker is missing there). Rounds accept the
    points next to accepted ones (a stretch seen by two cameras grows one frame per round from each end);
    of two candidates continuing one point, the nearer wins."""
    n = len(r.frame)
    acc = np.zeros(n, bool)
    if n == 0 or len(frame) == 0 or gate <= 0:
        return acc
    from scipy.spatial import cKDTree

    S = 1000.0 * gate  # frames apart by one are farther apart than the gate
    base = np.column_stack([xyz, frame * S])
    base_tree = cKDTree(base)
    cand_pts = np.column_stack([r.xyz, r.frame * S])
    anchors, tree = base, base_tree  # the points accepted in the last round (at first: all of 3+ cameras)
    for _ in range(max_rounds):  # rounds along stretches, each vectorised
        todo = np.flatnonzero(~acc)
        if todo.size == 0:
            break
        acc_tree = cKDTree(cand_pts[acc]) if acc.any() else None
        best_d = np.full(todo.size, np.inf)
        best_a = np.full(todo.size, -1, np.int64)
        for df in (-1, 1):
            d, idx = tree.query(np.column_stack([r.xyz[todo], (r.frame[todo] + df) * S]),
                                distance_upper_bound=gate)
            hit = np.flatnonzero(np.isfinite(d))
            # the anchor's marker has no point in the candidate's frame: no point there is nearer to it
            q = np.column_stack([anchors[idx[hit], :3], r.frame[todo[hit]] * S])
            d2, _ = base_tree.query(q, distance_upper_bound=gate)
            if acc_tree is not None:
                d2 = np.minimum(d2, acc_tree.query(q, distance_upper_bound=gate)[0])
            good = hit[d[hit] < d2]
            better = d[good] < best_d[good]
            best_d[good[better]] = d[good][better]
            best_a[good[better]] = idx[good][better] + (0 if df < 0 else len(anchors))
        cand = np.flatnonzero(best_a >= 0)
        if cand.size == 0:
            break
        o = np.lexsort((best_d[cand], best_a[cand]))  # one candidate per anchor (and side): the nearest
        first = np.ones(o.size, bool)
        first[1:] = best_a[cand][o][1:] != best_a[cand][o][:-1]
        win = todo[cand[o][first]]
        acc[win] = True
        anchors = cand_pts[win]
        tree = cKDTree(anchors)
    return acc


def _select_points(r: CorrespondenceResult, keep: np.ndarray) -> CorrespondenceResult:
    V = r.views[keep]
    assignment = np.full(r.assignment.shape[0], -1, np.int64)
    pr, pc = np.nonzero(V >= 0)
    assignment[V[pr, pc]] = pr
    return CorrespondenceResult(r.frame[keep], r.xyz[keep], r.residual[keep], r.n_cameras[keep], V,
                                assignment, {"points": int(keep.sum())})


def _correspond_block(rig: CameraRig, frame, camera, xy, xn, *, epipolar_px, reprojection_px, min_cameras,
                      max_residual_px, outlier_px, iterations, passes, two_camera_gate
                      ) -> CorrespondenceResult:
    N = frame.shape[0]
    kw = dict(epipolar_px=epipolar_px, reprojection_px=reprojection_px, min_cameras=min_cameras,
              max_residual_px=max_residual_px, outlier_px=outlier_px, iterations=iterations)
    rows = np.arange(N)
    parts, stats = [], {}
    for p in range(max(1, passes)):
        r = _correspond_once(rig, frame[rows], camera[rows], xy[rows], xn[rows], **kw)
        parts.append((r, rows))
        for k, v in r.stats.items():
            stats[k] = stats.get(k, 0) + v if p else v
        rows = rows[r.assignment < 0]
        if rows.size == 0 or r.stats["points"] == 0:
            break
    if rows.size and min_cameras <= 2:
        r = _two_view_points(rig, frame[rows], camera[rows], xy[rows], xn[rows], epipolar_px, max_residual_px,
                             iterations)
        parts.append((r, rows))
        stats["two_camera_points"] = int(len(r.frame))
    elif rows.size and two_camera_gate > 0:  # only where they continue a trajectory of points
        # First each blob's mutual best pair; then, among the blobs left, every pair: a marker's blob whose
        # best pair is with a stray blob of another camera (a point that continues nothing) was lost for
        # as long as that blob lay on its epipolar line (jumping-jacks 1 s: RUPA for 17 frames, RELB for
        # 15). The trajectory check decides; a blob in two accepted pairs keeps the one of lower residual.
        n_two = 0
        for every in (False, True):
            r = _two_view_points(rig, frame[rows], camera[rows], xy[rows], xn[rows], epipolar_px,
                                 max_residual_px, iterations, mutual=not every, every=every)
            keep = _bridges(r, np.concatenate([q.frame for q, _ in parts]),
                            np.concatenate([q.xyz for q, _ in parts]), two_camera_gate)
            k = np.flatnonzero(keep)
            if every and k.size:
                vk = np.sort(r.views[k], axis=1)[:, -2:]  # the two blobs of each accepted pair
                blob, pair = vk.ravel(), np.repeat(k, 2)
                o = np.lexsort((r.residual[pair], blob))
                first = np.ones(o.size, bool)
                first[1:] = blob[o][1:] != blob[o][:-1]
                best = np.full(rows.size, -1, np.int64)
                best[blob[o][first]] = pair[o][first]
                keep[k] = (best[vk[:, 0]] == k) & (best[vk[:, 1]] == k)
            if not keep.any():
                continue
            r = _select_points(r, keep)
            parts.append((r, rows))
            n_two += len(r.frame)
            rows = rows[r.assignment < 0]
            if rows.size == 0:
                break
        stats["two_camera_points"] = n_two
    stats["detections"] = int(N)
    fr = np.concatenate([r.frame for r, _ in parts])
    order = np.argsort(fr, kind="stable")
    V = np.concatenate([np.where(r.views >= 0, rw[np.maximum(r.views, 0)], -1) for r, rw in parts])[order]
    assignment = np.full(N, -1, np.int64)
    pr, pc = np.nonzero(V >= 0)
    assignment[V[pr, pc]] = pr
    stats["points"] = int(V.shape[0])
    stats["unused_detections"] = int((assignment < 0).sum())
    cat = lambda name: np.concatenate([getattr(r, name) for r, _ in parts])[order]  # noqa: E731
    return CorrespondenceResult(fr[order], cat("xyz"), cat("residual"), cat("n_cameras"), V, assignment,
                                stats)


_GEOMETRY_CACHE: dict = {}


def _rig_geometry(rig: CameraRig) -> dict:
    """Per rig (cached by identity, a few kept): rotations, centres and every pair's `_pair_geometry`."""
    key = id(rig)
    hit = _GEOMETRY_CACHE.get(key)
    if hit is not None and hit["rig"] is rig:
        return hit
    R = np.asarray(rig.R)
    C = rig.n_cameras
    g = {"rig": rig, "R": R, "centers": np.asarray(rig.centers),
         "pairs": {(i, j): _pair_geometry(rig, i, j, R) for i in range(C) for j in range(i + 1, C)}}
    if len(_GEOMETRY_CACHE) > 4:
        _GEOMETRY_CACHE.clear()
    _GEOMETRY_CACHE[key] = g
    return g


def _all_pairs(rig, frame, camera, xn, epipolar_px, dirs=None):
    """Epipolar candidate pairs (a, b) of every camera pair (camera a < camera b); with ``dirs`` (N, 3) the
    world ray directions, also their midpoints (K, 3) and whether they lie in front of both cameras."""
    C = rig.n_cameras
    geo = _rig_geometry(rig)
    centers = geo["centers"]
    rows_of = [np.flatnonzero(camera == c) for c in range(C)]
    pair_a, pair_b = [np.zeros(0, np.int64)], [np.zeros(0, np.int64)]
    mids, fronts = [np.zeros((0, 3))], [np.zeros(0, bool)]
    for i in range(C):  # a loop over camera pairs; each pair is vectorised over all frames
        for j in range(i + 1, C):
            A, B = rows_of[i], rows_of[j]
            if A.size == 0 or B.size == 0:
                continue
            ia, ib = epipolar_pairs(rig, i, j, frame[A], xn[A], frame[B], xn[B], epipolar_px,
                                    geo["pairs"][(i, j)])
            pair_a.append(A[ia])
            pair_b.append(B[ib])
            if dirs is not None:
                X, s, t = _midpoints(centers[i], dirs[A[ia]], centers[j], dirs[B[ib]])
                mids.append(X)
                fronts.append((s > 0) & (t > 0))
    if dirs is None:
        return np.concatenate(pair_a), np.concatenate(pair_b)
    return np.concatenate(pair_a), np.concatenate(pair_b), np.concatenate(mids), np.concatenate(fronts)


def _two_view_points(rig, frame, camera, xy, xn, epipolar_px, max_residual_px, iterations,
                     mutual: bool = False, every: bool = False):
    """Points seen by two cameras only: epipolar pairs whose two blobs have no other candidate in any
    camera (an unambiguous pair), or with ``mutual`` each blob's best pair (smallest residual) where it is
    also the other blob's best, or with ``every`` all pairs (a blob may be in several); triangulated and
    checked by their residual."""
    N, C = frame.shape[0], rig.n_cameras
    ea, eb = _all_pairs(rig, frame, camera, xn, epipolar_px)
    if not mutual and not every:
        cnt = np.bincount(np.concatenate([ea, eb]), minlength=N)
        ok = (cnt[ea] == 1) & (cnt[eb] == 1)
        ea, eb = ea[ok], eb[ok]
    V = np.full((ea.size, C), -1, np.int64)
    V[np.arange(ea.size), camera[ea]] = ea
    V[np.arange(ea.size), camera[eb]] = eb
    res = _triangulate_views(rig, V, xn, xy, 2, np.inf, iterations)
    keep = (res.n_cameras == 2) & (res.residual <= max_residual_px)
    if mutual and keep.any():
        k = np.flatnonzero(keep)
        blob = np.concatenate([ea[k], eb[k]])
        pair = np.concatenate([k, k])
        o = np.lexsort((res.residual[pair], blob))
        first = np.ones(o.size, bool)
        first[1:] = blob[o][1:] != blob[o][:-1]
        best = np.full(N, -1, np.int64)
        best[blob[o][first]] = pair[o][first]
        keep[k] = (best[ea[k]] == k) & (best[eb[k]] == k)
    V = V[keep]
    fr = frame[ea[keep]]
    o = np.argsort(fr, kind="stable")
    assignment = np.full(N, -1, np.int64)
    pr, pc = np.nonzero(V[o] >= 0)
    assignment[V[o][pr, pc]] = pr
    return CorrespondenceResult(fr[o], res.xyz[keep][o], res.residual[keep][o], res.n_cameras[keep][o], V[o],
                                assignment, {"points": int(keep.sum())})


def _correspond_once(rig: CameraRig, frame, camera, xy, xn, *, epipolar_px, reprojection_px, min_cameras,
                     max_residual_px, outlier_px, iterations) -> CorrespondenceResult:
    frame = np.asarray(frame, np.int64)
    camera = np.asarray(camera, np.int64)
    xy = np.asarray(xy, np.float64)
    xn = np.asarray(xn, np.float64)
    N, C = frame.shape[0], rig.n_cameras
    R, tv = _rig_geometry(rig)["R"], np.asarray(rig.tvec)
    f = 0.5 * (rig.K[:, 0, 0] + rig.K[:, 1, 1])
    rows_of = [np.flatnonzero(camera == c) for c in range(C)]
    # world ray directions of every detection
    dirs = np.empty((N, 3))
    for c in range(C):
        r = rows_of[c]
        dirs[r] = _mm(_homog(xn[r]), R[c])  # R^T [x, y, 1]
    stats = {"detections": int(N)}

    # 1. epipolar candidates for every camera pair
    ea, eb, X_ab, front = _all_pairs(rig, frame, camera, xn, epipolar_px, dirs)
    stats["epipolar_pairs"] = int(ea.size)

    # CSR of candidates per (blob, other camera), both directions
    src = np.concatenate([ea, eb])
    dst = np.concatenate([eb, ea])
    key = src * C + camera[dst]
    o = np.argsort(key, kind="stable")
    dst_sorted = dst[o]
    csr = np.searchsorted(key[o], np.arange(N * C + 1))

    # 2. triangles: pair (a, b) in cameras i < j, third blob c of camera k > j among a's candidates
    tri = []
    for k in range(C):
        sel = np.flatnonzero(front & (camera[eb] < k))
        if sel.size == 0:
            continue
        a = ea[sel]
        lo, hi = csr[a * C + k], csr[a * C + k + 1]
        cnt = hi - lo
        e_idx = np.repeat(sel, cnt)
        start = np.repeat(lo - np.concatenate([[0], np.cumsum(cnt)[:-1]]), cnt)
        c_idx = dst_sorted[np.arange(e_idx.size) + start]
        p, z = _project_norm(R, tv, k, X_ab[e_idx])
        d = np.hypot(*(p - xn[c_idx]).T) * f[k]
        ok = (z > 0) & (d < reprojection_px)
        tri.append(np.column_stack([ea[e_idx[ok]], eb[e_idx[ok]], c_idx[ok]]))
    tri = np.concatenate(tri) if tri else np.zeros((0, 3), np.int64)
    stats["triangles"] = int(tri.shape[0])

    # 3. components of the blob graph linked by triangle edges
    members, cinv, conflict = _components(N, C, tri, camera)
    if conflict.any():
        # a wrong triangle joining two markers has edges that no other triangle confirms; inside
        # conflicting components keep only the triangles whose three edges all belong to two triangles
        t_conf = conflict[cinv[np.searchsorted(members, tri[:, 0])]]
        ct = tri[t_conf]
        lo = np.minimum(ct[:, [0, 0, 1]], ct[:, [1, 2, 2]])
        hi = np.maximum(ct[:, [0, 0, 1]], ct[:, [1, 2, 2]])
        _, inv, cnt = np.unique(lo * N + hi, return_inverse=True, return_counts=True)
        strong = (cnt[inv.reshape(-1)].reshape(-1, 3) >= 2).all(axis=1)
        stats["weak_triangles"] = int((~strong).sum())
        tri = np.concatenate([tri[~t_conf], ct[strong]])
        members, cinv, conflict = _components(N, C, tri, camera)
    n_comp = int(cinv.max()) + 1 if cinv.size else 0
    stats["components"] = int(n_comp)
    stats["conflicts"] = int(conflict.sum())
    views_list = []
    # clean components: one point each
    clean = np.flatnonzero(~conflict)
    cm = members[~conflict[cinv]]
    cidx = np.searchsorted(clean, cinv[~conflict[cinv]])
    V = np.full((clean.size, C), -1, np.int64)
    V[cidx, camera[cm]] = cm
    views_list.append(V)

    # conflicting components: hypotheses from their triangles, accepted greedily
    if conflict.any():
        t_comp = cinv[np.searchsorted(members, tri[:, 0])]
        tsel = np.flatnonzero(conflict[t_comp])
        H = _split_conflicts(rig, tri[tsel], t_comp[tsel], members, cinv, camera, xn, xy, f, R, tv,
                             reprojection_px, min_cameras, outlier_px, iterations)
        views_list.append(H)
    V = np.concatenate(views_list)

    # 4. triangulate, reject, and make sure each blob is used once (conflict hypotheses already are)
    res = _triangulate_views(rig, V, xn, xy, min_cameras, outlier_px, iterations)
    keep = (res.n_cameras >= min_cameras) & (res.residual <= max_residual_px)
    stats["rejected_points"] = int((~keep).sum())
    V = np.where(res.used, V, -1)[keep]
    frames_pt = frame[V.max(axis=1)]
    order = np.argsort(frames_pt, kind="stable")
    V = V[order]
    assignment = np.full(N, -1, np.int64)
    rr, cc_ = np.nonzero(V >= 0)
    assignment[V[rr, cc_]] = rr
    stats["points"] = int(V.shape[0])
    stats["unused_detections"] = int((assignment < 0).sum())
    return CorrespondenceResult(frames_pt[order], res.xyz[keep][order], res.residual[keep][order],
                                res.n_cameras[keep][order], V, assignment, stats)


def _components(N, C, tri, camera):
    """Connected components of the blobs joined by the edges of triangles ``tri`` (T, 3): (members (sorted
    blob rows), component index of each member, conflict (n_comp,) bool: a camera twice in it)."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    ei = np.concatenate([tri[:, 0], tri[:, 0], tri[:, 1]])
    ej = np.concatenate([tri[:, 1], tri[:, 2], tri[:, 2]])
    g = coo_matrix((np.ones(ei.size, np.int8), (ei, ej)), shape=(N, N)).tocsr()
    _, comp = connected_components(g, directed=False)
    in_tri = np.zeros(N, bool)
    in_tri[tri.reshape(-1)] = True
    members = np.flatnonzero(in_tri)
    _, cinv = np.unique(comp[members], return_inverse=True)
    n_comp = int(cinv.max()) + 1 if cinv.size else 0
    cc = np.bincount(cinv * C + camera[members], minlength=n_comp * C).reshape(n_comp, C)
    return members, cinv.reshape(-1), (cc > 1).any(axis=1)


def _triangulate_views(rig, V, xn, xy, min_cameras, outlier_px, iterations):
    seen = V >= 0
    Vi = np.where(seen, V, 0)
    return triangulate_dense(rig, xn[Vi], seen, xy=xy[Vi], iterations=iterations, outlier_px=outlier_px,
                             min_cameras=min_cameras)


def _split_conflicts(rig, tri, t_comp, members, cinv, camera, xn, xy, f, R, tv, reprojection_px,
                     min_cameras, outlier_px, iterations):
    """Views (H, C) of non-overlapping points from the triangles ``tri`` of conflicting components."""
    C = rig.n_cameras
    T = tri.shape[0]
    V3 = np.full((T, C), -1, np.int64)
    for k in range(3):
        V3[np.arange(T), camera[tri[:, k]]] = tri[:, k]
    seen3 = V3 >= 0
    w3 = seen3.astype(np.float64)
    # the linear point only serves to find the other views
    X = _linear(_cams_for(rig), np.where(seen3[..., None], xn[np.maximum(V3, 0)], 0.0), w3)
    # extend each triangle with the blobs of its component that it reprojects onto (the best per camera)
    order = np.argsort(cinv, kind="stable")
    mem_sorted = members[order]
    off = np.searchsorted(cinv[order], np.arange(cinv.max() + 2))
    lo, hi = off[t_comp], off[t_comp + 1]
    cnt = hi - lo
    ti = np.repeat(np.arange(T), cnt)
    start = np.repeat(lo - np.concatenate([[0], np.cumsum(cnt)[:-1]]), cnt)
    blob = mem_sorted[np.arange(ti.size) + start]
    cam = camera[blob]
    free = V3[ti, cam] < 0
    ti, blob, cam = ti[free], blob[free], cam[free]
    X = X[ti]
    d = np.full(ti.size, np.inf)
    for k in range(C):
        s = np.flatnonzero(cam == k)
        if s.size:
            p, z = _project_norm(R, tv, k, X[s])
            d[s] = np.where(z > 0, np.hypot(*(p - xn[blob[s]]).T) * f[k], np.inf)
    ok = d < reprojection_px
    ti, blob, cam, d = ti[ok], blob[ok], cam[ok], d[ok]
    o = np.lexsort((d, cam, ti))
    ti, blob, cam = ti[o], blob[o], cam[o]
    first = np.ones(ti.size, bool)
    first[1:] = (ti[1:] != ti[:-1]) | (cam[1:] != cam[:-1])
    Vh = V3.copy()
    Vh[ti[first], cam[first]] = blob[first]
    # the triangles of one marker mostly extend to the same views: keep one of each (rows hashed)
    h = np.zeros(Vh.shape[0], np.uint64)
    with np.errstate(over="ignore"):
        for c in range(C):
            h = (h ^ (Vh[:, c] + 1).astype(np.uint64)) * np.uint64(0x9E3779B97F4A7C15)
    _, first_row = np.unique(h, return_index=True)
    Vh = Vh[np.sort(first_row)]
    res = _triangulate_views(rig, Vh, xn, xy, min_cameras, outlier_px, iterations)
    Vh = np.where(res.used, Vh, -1)
    score = res.n_cameras * 1000.0 - np.nan_to_num(res.residual, nan=999.0)
    alive = res.n_cameras >= min_cameras
    accepted = []
    taken = np.zeros(xn.shape[0], bool)
    n_blobs = xn.shape[0]
    for _ in range(50):  # rounds of parallel greedy acceptance (each round vectorised)
        alive &= ~(taken[np.where(Vh >= 0, Vh, 0)] & (Vh >= 0)).any(axis=1)
        if not alive.any():
            break
        h = np.flatnonzero(alive)
        hr, hc = np.nonzero(Vh[h] >= 0)
        b = Vh[h][hr, hc]
        hid = h[hr]
        # best hypothesis of each blob: highest score, ties by index
        best = np.full(n_blobs, -1, np.int64)
        o = np.lexsort((hid, -score[hid], b))
        bfirst = np.ones(b.size, bool)
        bfirst[1:] = b[o][1:] != b[o][:-1]
        best[b[o][bfirst]] = hid[o][bfirst]
        win = np.ones(Vh.shape[0], bool)
        lose = hid[best[b] != hid]
        win[lose] = False
        win &= alive
        wi = np.flatnonzero(win)
        accepted.append(wi)
        vb = Vh[wi]
        taken[vb[vb >= 0]] = True
        alive[wi] = False
    acc = np.concatenate(accepted) if accepted else np.zeros(0, np.int64)
    return Vh[acc]

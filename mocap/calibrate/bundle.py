"""One bundle adjustment of all cameras, all board poses and all wand positions.

Camera parameters, per camera (15): rvec (3), tvec (3) rig -> camera, fx, fy, cx, cy (px), k1 k2 p1 p2 k3.
Board poses (6): rvec, tvec board -> rig. Wand frames (5): the centre c (3, metres, the point at the mean of
the marker spacings) and a 2-parameter direction d = normalize(d0 + a e1 + b e2) about a fixed start d0;
marker k sits at c + (spacing[k] - mean spacing) d, so the wand's lengths and collinearity hold exactly.

Residuals are reprojection errors in pixels (the full OpenCV model of `mocap.camera_model`). The Jacobian
is exact and analytic (the derivative of R(rvec) v after Gallego & Yezzi 2015), numpy-vectorised over the
observations; the tests check it against JAX autodiff. The solver is Levenberg-Marquardt with a robust loss
(iteratively reweighted); the board poses and wand frames are eliminated by the Schur complement, so each
step solves one dense system in the free camera parameters (at most 15 per camera). Every observation
touches one camera and one pose or frame, so all the blocks are accumulated with sorted segment sums
(``np.add.reduceat``): no sparse matrix products and no Python loop over observations.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["BoardObs", "WandObs", "BAProblem", "bundle_adjust", "cam_vector", "rotation_matrix",
           "board_residuals", "wand_residuals", "noise_sigmas"]

N_CAM = 15


@dataclass
class BoardObs:
    """Board corner observations: cam (N,), pose (N,) index into the poses, obj (N, 3) board-frame
    metres, xy (N, 2) px."""

    cam: np.ndarray
    pose: np.ndarray
    obj: np.ndarray
    xy: np.ndarray


@dataclass
class WandObs:
    """Wand marker observations: cam (M,), frame (M,) index into the wand frames, offset (M,) metres along
    the wand from its centre, xy (M, 2) px."""

    cam: np.ndarray
    frame: np.ndarray
    offset: np.ndarray
    xy: np.ndarray


@dataclass
class BAProblem:
    cams: np.ndarray  # (C, 15)
    cam_free: np.ndarray  # (C, 15) bool
    poses: np.ndarray  # (P, 6)
    board: BoardObs | None
    wand_c: np.ndarray  # (F, 3) wand centres
    wand_d: np.ndarray  # (F, 3) start directions (unit)
    wand: WandObs | None


def cam_vector(K, dist, rvec, tvec) -> np.ndarray:
    """(C, 15) parameter vectors from (C, 3, 3) K, (C, 5) dist, (C, 3) rvec and tvec."""
    K = np.asarray(K, np.float64).reshape(-1, 3, 3)
    return np.column_stack([np.asarray(rvec, np.float64).reshape(-1, 3),
                            np.asarray(tvec, np.float64).reshape(-1, 3),
                            K[:, 0, 0], K[:, 1, 1], K[:, 0, 2], K[:, 1, 2], np.asarray(dist).reshape(-1, 5)])


def rotation_matrix(rvec):
    """(..., 3, 3) rotation matrices of Rodrigues vectors (numpy or JAX)."""
    from mocap.rotations import quat_from_rotvec, quat_to_matrix

    return quat_to_matrix(quat_from_rotvec(rvec))


def _skew(v: np.ndarray) -> np.ndarray:
    z = np.zeros(v.shape[:-1])
    return np.stack([np.stack([z, -v[..., 2], v[..., 1]], -1), np.stack([v[..., 2], z, -v[..., 0]], -1),
                     np.stack([-v[..., 1], v[..., 0], z], -1)], -2)


def _drot(rvec: np.ndarray, R: np.ndarray, v: np.ndarray) -> np.ndarray:
    """(N, 3, 3) derivative of R(rvec) v with respect to rvec (Gallego & Yezzi 2015, eq. 9):
    -R [v]x (w w^T + (R^T - I) [w]x) / |w|^2, and -[v]x at w = 0."""
    t2 = np.sum(rvec * rvec, axis=-1)
    small = t2 < 1e-16
    t2s = np.where(small, 1.0, t2)
    Rt = np.swapaxes(R, -1, -2)
    M = (rvec[..., :, None] * rvec[..., None, :] + (Rt - np.eye(3)) @ _skew(rvec)) / t2s[..., None, None]
    M = np.where(small[..., None, None], np.eye(3), M)
    return -R @ _skew(v) @ M


def _project(cams: np.ndarray, cam: np.ndarray, X: np.ndarray, jac: bool):
    """Pixels (N, 2) of world points X (N, 3) in cameras cams[cam]; with jac also d pixels / d camera
    parameters (N, 2, 15) and d pixels / d X (N, 2, 3)."""
    cp = cams[cam]
    Rall = rotation_matrix(cams[:, :3])
    R = Rall[cam]
    Xc = np.einsum("nij,nj->ni", R, X) + cp[:, 3:6]
    z = np.where(np.abs(Xc[:, 2]) < 1e-9, 1e-9, Xc[:, 2])
    x, y = Xc[:, 0] / z, Xc[:, 1] / z
    k1, k2, p1, p2, k3 = (cp[:, 10 + i] for i in range(5))
    fx, fy = cp[:, 6], cp[:, 7]
    r2 = x * x + y * y
    radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
    xd = x * radial + 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x)
    yd = y * radial + p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y
    uv = np.stack([fx * xd + cp[:, 8], fy * yd + cp[:, 9]], axis=1)
    if not jac:
        return uv, None, None
    n = len(cam)
    drad = k1 + r2 * (2.0 * k2 + 3.0 * k3 * r2)
    Jd = np.empty((n, 2, 2))  # d (xd, yd) / d (x, y)
    Jd[:, 0, 0] = radial + 2.0 * x * x * drad + 2.0 * p1 * y + 6.0 * p2 * x
    Jd[:, 0, 1] = 2.0 * x * y * drad + 2.0 * p1 * x + 2.0 * p2 * y
    Jd[:, 1, 0] = Jd[:, 0, 1]
    Jd[:, 1, 1] = radial + 2.0 * y * y * drad + 6.0 * p1 * y + 2.0 * p2 * x
    Jn = np.zeros((n, 2, 3))  # d (x, y) / d Xc
    Jn[:, 0, 0] = 1.0 / z
    Jn[:, 0, 2] = -x / z
    Jn[:, 1, 1] = 1.0 / z
    Jn[:, 1, 2] = -y / z
    F = np.zeros((n, 2, 2))
    F[:, 0, 0], F[:, 1, 1] = fx, fy
    A = F @ Jd @ Jn  # d uv / d Xc (N, 2, 3)
    Jc = np.zeros((n, 2, N_CAM))
    Jc[:, :, 0:3] = A @ _drot(cp[:, :3], R, X)
    Jc[:, :, 3:6] = A
    Jc[:, 0, 6], Jc[:, 1, 7] = xd, yd
    Jc[:, 0, 8], Jc[:, 1, 9] = 1.0, 1.0
    r4 = r2 * r2
    Jc[:, 0, 10], Jc[:, 1, 10] = fx * x * r2, fy * y * r2
    Jc[:, 0, 11], Jc[:, 1, 11] = fx * x * r4, fy * y * r4
    Jc[:, 0, 12], Jc[:, 1, 12] = fx * 2.0 * x * y, fy * (r2 + 2.0 * y * y)
    Jc[:, 0, 13], Jc[:, 1, 13] = fx * (r2 + 2.0 * x * x), fy * 2.0 * x * y
    Jc[:, 0, 14], Jc[:, 1, 14] = fx * x * r4 * r2, fy * y * r4 * r2
    return uv, Jc, A @ R


def board_residuals(cams, poses, obs: BoardObs, jac: bool = False):
    """Residuals (N, 2) px; with jac also (N, 2, 15) camera and (N, 2, 6) pose Jacobians."""
    Rp = rotation_matrix(poses[:, :3])[obs.pose]
    X = np.einsum("nij,nj->ni", Rp, obs.obj) + poses[obs.pose, 3:6]
    uv, Jc, JX = _project(cams, obs.cam, X, jac)
    r = uv - obs.xy
    if not jac:
        return r
    Jp = np.concatenate([JX @ _drot(poses[obs.pose, :3], Rp, obs.obj), JX], axis=2)
    return r, Jc, Jp


def _wand_points(wv, d0, e1, e2, obs: WandObs, jac: bool):
    f = obs.frame
    d = d0[f] + wv[f, 3:4] * e1[f] + wv[f, 4:5] * e2[f]
    nd = np.linalg.norm(d, axis=1)
    u = d / nd[:, None]
    X = wv[f, :3] + obs.offset[:, None] * u
    if not jac:
        return X, None
    P = (np.eye(3) - u[:, :, None] * u[:, None, :]) / nd[:, None, None]  # d u / d d
    dX = np.zeros((len(f), 3, 5))
    dX[:, :, :3] = np.eye(3)
    dX[:, :, 3] = obs.offset[:, None] * np.einsum("nij,nj->ni", P, e1[f])
    dX[:, :, 4] = obs.offset[:, None] * np.einsum("nij,nj->ni", P, e2[f])
    return X, dX


def wand_residuals(cams, wv, d0, e1, e2, obs: WandObs, jac: bool = False):
    """Residuals (M, 2) px; with jac also (M, 2, 15) camera and (M, 2, 5) wand-frame Jacobians."""
    X, dX = _wand_points(wv, d0, e1, e2, obs, jac)
    uv, Jc, JX = _project(cams, obs.cam, X, jac)
    r = uv - obs.xy
    if not jac:
        return r
    return r, Jc, JX @ dX


def _basis(d: np.ndarray):
    """Two unit vectors (F, 3) orthogonal to unit d (F, 3) and to each other."""
    a = np.where(np.abs(d[:, :1]) < 0.9, np.array([[1.0, 0, 0]]), np.array([[0, 1.0, 0]]))
    e1 = np.cross(d, a)
    e1 /= np.linalg.norm(e1, axis=1, keepdims=True)
    return e1, np.cross(d, e1)


def _weights(e: np.ndarray, loss: str, k: float):
    """IRLS weights and robust cost per 2D residual norm e (px)."""
    if loss == "linear":
        return np.ones_like(e), e * e
    z = (e / k) ** 2
    if loss == "huber":
        w = np.where(e <= k, 1.0, k / np.maximum(e, 1e-300))
        rho = np.where(e <= k, e * e, 2 * k * e - k * k)
    elif loss == "soft_l1":
        w = 1.0 / np.sqrt(1 + z)
        rho = 2 * k * k * (np.sqrt(1 + z) - 1)
    elif loss == "cauchy":
        w = 1.0 / (1 + z)
        rho = k * k * np.log1p(z)
    elif loss == "arctan":
        w = 1.0 / (1 + z * z)
        rho = k * k * np.arctan(z)
    else:
        raise ValueError(f"unknown loss {loss!r}")
    return w, rho


class _Seg:
    """Sums of consecutive rows grouped by a sorted index in [0, n) (``np.add.reduceat``; ``np.add.at`` is
    an order of magnitude slower)."""

    def __init__(self, index: np.ndarray, n: int):
        self.uniq, self.starts = np.unique(index, return_index=True)
        self.n = n

    def sum(self, values: np.ndarray) -> np.ndarray:
        out = np.zeros((self.n,) + values.shape[1:])
        if len(values):
            out[self.uniq] = np.add.reduceat(values, self.starts, axis=0)
        return out


class _Part:
    """One kind of observation (board corners or wand markers) in the normal equations; the observations
    must be sorted by (point, camera), so every point's and every (point, camera) pair's rows are
    consecutive."""

    def __init__(self, cam, point, n_points, size, C):
        self.size, self.n_points, self.C = size, n_points, C
        self.cam_rows = [np.flatnonzero(cam == c) for c in range(C)]
        self.by_point = _Seg(point, n_points)
        self.by_pair = _Seg(point.astype(np.int64) * C + cam, n_points * C)

    def accumulate(self, r, Jc, Jp, w):
        wr = w[:, None] * r
        Hc = np.zeros((self.C, N_CAM, N_CAM))
        gc = np.zeros((self.C, N_CAM))
        for c, rows in enumerate(self.cam_rows):  # one matrix product per camera
            if len(rows):
                J = Jc[rows].reshape(-1, N_CAM)
                ww = np.repeat(w[rows], 2)
                Hc[c] = (J * ww[:, None]).T @ J
                gc[c] = J.T @ wr[rows].reshape(-1)
        JpT = np.swapaxes(Jp, 1, 2)
        Hp = self.by_point.sum((w[:, None, None] * JpT) @ Jp)
        gp = self.by_point.sum(np.einsum("nir,nr->ni", JpT, wr))
        wJcT = np.swapaxes(Jc, 1, 2) * w[:, None, None]
        B = self.by_pair.sum(wJcT @ Jp).reshape(self.n_points, self.C, N_CAM, self.size)
        return Hc, gc, Hp, gp, B

    def schur(self, Hp, gp, B, lam):
        """(S (C*15, C*15) to subtract, rhs (C*15,) to subtract, Vinv (P, s, s)): with B (P, C, 15, s) the
        camera-point blocks, S = sum_p B_p V_p^-1 B_p^T as one matrix product."""
        s, C, P = self.size, self.C, self.n_points
        D = lam * np.maximum(np.einsum("pii->pi", Hp), 1e-9)
        Vinv = np.linalg.inv(Hp + D[:, :, None] * np.eye(s))
        Bp = B.reshape(P, C * N_CAM, s)
        Y = np.matmul(Bp, Vinv)  # (P, C*15, s): one small product per point
        BpT = Bp.transpose(0, 2, 1)
        S = np.zeros((C * N_CAM, C * N_CAM))
        # batched small products in chunks of points: on a loaded machine one big GEMM is slower (BLAS
        # threads), and all points at once would not fit in memory for large rigs
        for a in range(0, P, 32):
            S += np.matmul(Y[a:a + 32], BpT[a:a + 32]).sum(axis=0)
        rhs = np.einsum("pis,ps->i", Y, gp)
        return S, rhs, Vinv

    def back(self, Vinv, gp, B, dc):
        """Point steps (P, s) given the camera steps dc (C, 15)."""
        t = -gp - np.einsum("pcis,ci->ps", B, dc)
        return np.einsum("pij,pj->pi", Vinv, t)


def noise_sigmas(r: np.ndarray, group: np.ndarray, pool: np.ndarray | None = None, *, min_points: int = 20,
                 floor_px: float = 1e-3):
    """Robust noise level per group of 2D residuals r (N, 2) px, group (N,) non-negative ints: 1.4826 x the
    median absolute deviation of the coordinates (x and y pooled). Returns (sigma per observation (N,) px,
    {group: sigma px}). A group with fewer than ``min_points`` observations (its own level would be noise)
    takes its pool's level (``pool`` (N,): a coarser grouping, such as the kind of observation over all
    cameras), else the level of all residuals; no level is below ``floor_px``."""
    r = np.asarray(r, np.float64).reshape(-1, 2)
    group = np.asarray(group, np.int64).reshape(-1)
    pool = np.zeros(len(group), np.int64) if pool is None else np.asarray(pool, np.int64).reshape(-1)

    def mad(x):
        x = x.reshape(-1)
        return max(1.4826 * float(np.median(np.abs(x - np.median(x)))), floor_px)

    overall = mad(r) if len(r) else 1.0
    pooled = {int(q): (mad(r[pool == q]) if np.sum(pool == q) >= min_points else overall)
              for q in np.unique(pool)}
    levels = {}
    for g in np.unique(group):  # a handful of groups (cameras x kinds), not a loop over observations
        m = group == g
        levels[int(g)] = mad(r[m]) if m.sum() >= min_points else pooled[int(pool[m][0])]
    out = np.full(len(r), overall)
    if levels:
        keys = np.array(sorted(levels))
        out = np.array([levels[k] for k in keys])[np.searchsorted(keys, group)]
    return out, levels


def bundle_adjust(prob: BAProblem, *, loss: str = "huber", f_scale: float = 1.0, max_nfev: int = 100,
                  tol: float = 1e-10, verbose: int = 0, sigma_board: np.ndarray | None = None,
                  sigma_wand: np.ndarray | None = None):
    """Refine the free camera parameters, every board pose and every wand frame; returns
    (cams (C, 15), poses (P, 6), wand_c (F, 3), wand_d (F, 3) unit, info dict with residuals px per
    observation, iterations, cost, seconds).

    sigma_board (N,), sigma_wand (M,): the noise level of each observation (px, in the observations'
    order; see `noise_sigmas`); given, every residual is divided by its sigma, so the cost is a sum of
    squared standardised errors and ``f_scale`` is in sigma units. The residuals returned stay in px."""
    import time

    from scipy.linalg import cho_factor, cho_solve

    t0 = time.perf_counter()
    C = prob.cams.shape[0]
    free = np.asarray(prob.cam_free, bool)
    fidx = np.flatnonzero(free.reshape(-1))
    b, w = prob.board, prob.wand
    order_b = order_w = None
    inv_b = inv_w = None
    if b is not None and len(b.cam):
        order_b = np.lexsort((b.cam, b.pose))
        b = BoardObs(b.cam[order_b], b.pose[order_b], b.obj[order_b], b.xy[order_b])
        if sigma_board is not None:
            inv_b = 1.0 / np.asarray(sigma_board, np.float64).reshape(-1)[order_b]
    if w is not None and len(w.cam):
        order_w = np.lexsort((w.cam, w.frame))
        w = WandObs(w.cam[order_w], w.frame[order_w], w.offset[order_w], w.xy[order_w])
        if sigma_wand is not None:
            inv_w = 1.0 / np.asarray(sigma_wand, np.float64).reshape(-1)[order_w]
    F = prob.wand_c.shape[0]
    d0 = prob.wand_d
    e1, e2 = _basis(d0) if F else (np.zeros((0, 3)), np.zeros((0, 3)))
    parts = []
    if b is not None and len(b.cam):
        parts.append(("b", _Part(b.cam, b.pose, prob.poses.shape[0], 6, C)))
    if w is not None and len(w.cam):
        parts.append(("w", _Part(w.cam, w.frame, F, 5, C)))

    def residuals(cams, poses, wv, jac, scaled=True):
        out = []
        for kind, _ in parts:
            if kind == "b":
                rr, s = board_residuals(cams, poses, b, jac), inv_b
            else:
                rr, s = wand_residuals(cams, wv, d0, e1, e2, w, jac), inv_w
            if scaled and s is not None:  # standardised residuals (and their Jacobians)
                rr = tuple(x * s.reshape((-1,) + (1,) * (x.ndim - 1)) for x in rr) if jac else rr * s[:, None]
            out.append(rr)
        return out

    def robust(res_list):
        r = np.concatenate([(x[0] if isinstance(x, tuple) else x) for x in res_list])
        e = np.linalg.norm(r, axis=1)
        wts, rho = _weights(e, loss, f_scale)
        return wts, float(rho.sum())

    cams = prob.cams.astype(np.float64).copy()
    poses = prob.poses.astype(np.float64).copy()
    wv = np.column_stack([prob.wand_c, np.zeros((F, 2))]) if F else np.zeros((0, 5))
    res = residuals(cams, poses, wv, True)
    wts, cost = robust(res)
    lam, it, n_eval, status = 1e-3, 0, 0, "max iterations"
    while it < max_nfev:
        it += 1
        Hc = np.zeros((C, N_CAM, N_CAM))
        gc = np.zeros((C, N_CAM))
        acc, o = [], 0
        for (_, part), rr in zip(parts, res, strict=True):
            r, Jc, Jp = rr
            n = len(r)
            h, g, Hp, gp, B = part.accumulate(r, Jc, Jp, wts[o:o + n])
            o += n
            Hc += h
            gc += g
            acc.append((part, Hp, gp, B))
        accepted = False
        for _ in range(12):
            S = np.zeros((C * N_CAM, C * N_CAM))
            Hd = np.zeros((C * N_CAM, C * N_CAM))
            for c in range(C):  # block-diagonal camera part, one block per camera
                Hd[c * N_CAM:(c + 1) * N_CAM, c * N_CAM:(c + 1) * N_CAM] = Hc[c]
            rhs = gc.reshape(-1).copy()
            backs = []
            for part, Hp, gp, B in acc:
                Sp, rp, Vinv = part.schur(Hp, gp, B, lam)
                S -= Sp
                rhs -= rp
                backs.append(Vinv)
            S += Hd
            Sf = S[np.ix_(fidx, fidx)]
            Sf[np.diag_indices_from(Sf)] += lam * np.maximum(np.diag(Hd)[fidx], 1e-9)
            dc = np.zeros(C * N_CAM)
            try:
                dc[fidx] = cho_solve(cho_factor(Sf), -rhs[fidx])
            except np.linalg.LinAlgError:
                lam *= 10.0
                continue
            dc = dc.reshape(C, N_CAM)
            steps = [part.back(Vinv, gp, B, dc) for (part, _, gp, B), Vinv in zip(acc, backs, strict=True)]
            cams_n = cams + dc
            poses_n, wv_n = poses.copy(), wv.copy()
            for (kind, _), st in zip(parts, steps, strict=True):
                if kind == "b":
                    poses_n = poses + st
                else:
                    wv_n = wv + st
            res_n = residuals(cams_n, poses_n, wv_n, False)
            n_eval += 1
            _, cost_n = robust(res_n)
            if np.isfinite(cost_n) and cost_n < cost:
                accepted = True
                break
            lam *= 4.0
        if not accepted:
            status = "converged (no decrease)"
            break
        rel = (cost - cost_n) / max(cost, 1e-300)
        cams, poses, wv, cost = cams_n, poses_n, wv_n, cost_n
        lam = max(lam / 3.0, 1e-12)
        res = residuals(cams, poses, wv, True)
        wts, _ = robust(res)
        if verbose:
            print(f"iteration {it}: cost {cost:.6g}, lambda {lam:.2g}")
        if rel < tol:
            status = "converged"
            break
    final = residuals(cams, poses, wv, False, scaled=False)
    rb = np.zeros((0, 2))
    rw = np.zeros((0, 2))
    if parts and parts[0][0] == "b":
        rb = np.empty_like(final[0])
        rb[order_b] = final[0]  # back in the caller's order
    if parts and parts[-1][0] == "w":
        rw = np.empty_like(final[-1])
        rw[order_w] = final[-1]
    wd = d0 + wv[:, 3:4] * e1 + wv[:, 4:5] * e2 if F else np.zeros((0, 3))
    if F:
        wd = wd / np.linalg.norm(wd, axis=1, keepdims=True)
    n_x = len(fidx) + poses.size + wv.size
    info = {"board_residuals": rb, "wand_residuals": rw, "iterations": it, "evaluations": n_eval,
            "cost": cost, "status": status, "seconds": time.perf_counter() - t0, "compile_seconds": 0.0,
            "parameters": int(n_x), "residuals": int(2 * (len(rb) + len(rw)))}
    return cams, poses, wv[:, :3].copy(), wd, info

"""Initial camera poses from board views seen by several cameras: a graph of cameras linked by shared
views, robust averages of the relative poses along its edges, a maximum spanning tree from a root camera.

Poses are 4x4 homogeneous transforms: ``T_cam`` rig -> camera (x_cam = R x_rig + t), ``T_view`` board ->
camera. A checkerboard's corners may be reported from either end (a 180-degree turn of the board in its
plane; 90 degrees too for a square grid): the symmetry that makes each view agree with the other cameras
is chosen and the corner ids relabelled.
"""

from __future__ import annotations

import numpy as np

__all__ = ["rt_to_T", "T_to_rt", "rotation_angle", "average_rotation", "components", "spanning_tree",
           "board_symmetries", "init_cameras"]


def rt_to_T(rvec, tvec) -> np.ndarray:
    from mocap.calibrate.bundle import rotation_matrix

    T = np.eye(4)
    T[:3, :3] = rotation_matrix(np.asarray(rvec, np.float64).reshape(3))
    T[:3, 3] = np.asarray(tvec, np.float64).reshape(3)
    return T


def T_to_rt(T) -> tuple[np.ndarray, np.ndarray]:
    from mocap.rotations import quat_from_matrix, quat_to_rotvec

    return quat_to_rotvec(quat_from_matrix(T[:3, :3])), T[:3, 3].copy()


def inv(T) -> np.ndarray:
    out = np.eye(4)
    out[:3, :3] = T[:3, :3].T
    out[:3, 3] = -T[:3, :3].T @ T[:3, 3]
    return out


def rotation_angle(Ra, Rb) -> np.ndarray:
    """Angle (radians) between rotation matrices (..., 3, 3)."""
    c = (np.einsum("...ij,...ij->...", Ra, Rb) - 1.0) / 2.0
    return np.arccos(np.clip(c, -1.0, 1.0))


def _project_so3(M) -> np.ndarray:
    U, _, Vt = np.linalg.svd(M)
    D = np.diag([1.0, 1.0, np.sign(np.linalg.det(U @ Vt))])
    return U @ D @ Vt


def average_rotation(Rs: np.ndarray, weights=None, iters: int = 5):
    """Robust mean (3, 3) of rotations (n, 3, 3) and the inlier mask: start from the medoid, then the
    chordal mean of those within max(3 x median, 0.5 deg) of the current mean, repeated."""
    Rs = np.asarray(Rs)
    n = len(Rs)
    w = np.ones(n) if weights is None else np.asarray(weights, np.float64)
    if n == 1:
        return Rs[0], np.ones(1, bool)
    d = rotation_angle(Rs[:, None], Rs[None])
    R = Rs[int(np.argmin(np.median(d, axis=1)))]
    inl = np.ones(n, bool)
    for _ in range(iters):
        a = rotation_angle(Rs, R[None])
        inl = a <= max(3.0 * np.median(a), np.radians(0.5))
        R = _project_so3(np.einsum("n,nij->ij", w * inl, Rs))
    return R, inl


def components(n: int, edges) -> list[list[int]]:
    """Connected components (sorted lists of nodes) of an undirected graph on n nodes."""
    parent = list(range(n))

    def find(a):
        while parent[a] != a:
            parent[a] = parent[parent[a]]
            a = parent[a]
        return a

    for a, b in edges:
        parent[find(a)] = find(b)
    groups: dict[int, list[int]] = {}
    for i in range(n):
        groups.setdefault(find(i), []).append(i)
    return sorted(groups.values(), key=lambda g: (-len(g), g))


def spanning_tree(n: int, weights: dict, root: int):
    """Maximum spanning tree (Prim) of the graph with edge weights {(a, b): w}: [(parent, child)] in the
    order the nodes join, starting from ``root``."""
    adj: dict[int, dict[int, float]] = {i: {} for i in range(n)}
    for (a, b), w in weights.items():
        adj[a][b] = adj[b][a] = max(w, adj[a].get(b, 0.0))
    inside = {root}
    order = []
    while len(inside) < n:
        best = None
        for a in inside:
            for b, w in adj[a].items():
                if b not in inside and (best is None or w > best[0] or (w == best[0] and (a, b) < best[1:])):
                    best = (w, a, b)
        if best is None:
            break
        order.append((best[1], best[2]))
        inside.add(best[2])
    return order


def board_symmetries(spec) -> list[tuple[np.ndarray, np.ndarray]]:
    """[(S 4x4 in the board frame, perm)]: the in-plane turns about the board's centre that map the corner
    grid onto itself (identity first), ``perm[i]`` the id of the corner that S moves corner i to. ChArUco
    corners have unique ids: identity only."""
    P = spec.object_points()
    if spec.kind == "charuco":
        return [(np.eye(4), np.arange(len(P)))]
    nx, ny = spec.corner_grid
    c = np.array([(nx + 1) * spec.square / 2, (ny + 1) * spec.square / 2, 0.0])
    angles = (0.0, np.pi / 2, np.pi, 3 * np.pi / 2) if nx == ny else (0.0, np.pi)
    out = []
    for a in angles:
        R = np.array([[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1.0]])
        S = np.eye(4)
        S[:3, :3] = R
        S[:3, 3] = c - R @ c
        Q = P @ R.T + S[:3, 3]
        d = np.linalg.norm(Q[:, None] - P[None], axis=2)
        out.append((S, np.argmin(d, axis=1)))
    return out


def init_cameras(n_cams: int, view_T: dict, quality: dict, symmetries, root: int | None = None):
    """Initial rig -> camera transforms from per-camera board poses.

    view_T: {(cam, view): T board -> camera}; quality: {(cam, view): corner count} (the better estimate of a
    view's board pose is the one with more corners). Returns (T_cam list of (4, 4), T_board {view: (4, 4)
    board -> rig}, sym {(cam, view): index into symmetries}, edges {(a, b): shared views}, root).
    Cameras not connected to the root get None."""
    by_view: dict = {}
    for (c, v) in view_T:
        by_view.setdefault(v, []).append(c)
    shared: dict = {}
    for v, cams in by_view.items():
        for i, a in enumerate(sorted(cams)):
            for b in sorted(cams)[i + 1:]:
                shared.setdefault((a, b), []).append(v)
    edges = {e: len(vs) for e, vs in shared.items()}
    if root is None:
        deg = np.zeros(n_cams)
        for (a, b), n in edges.items():
            deg[a] += n
            deg[b] += n
        root = int(np.argmax(deg))
    Sinv = [inv(S) for S, _ in symmetries]
    rel: dict = {}
    for (a, b), vs in shared.items():
        # candidates T_a,v S_m T_b,v^-1 (b-camera -> a-camera) for each symmetry m; the true relative pose is
        # among every view's candidates, the wrong ones scatter with the board's orientation
        cand = np.array([[view_T[(a, v)] @ S @ inv(view_T[(b, v)]) for S, _ in symmetries] for v in vs])
        Rc = cand[:, :, :3, :3]
        flat = Rc.reshape(-1, 3, 3)
        d = rotation_angle(flat[:, None], flat[None])
        support = (d < np.radians(3.0)).sum(axis=1)
        seed = flat[int(np.argmax(support))]
        pick = np.argmin(rotation_angle(Rc, seed[None, None]), axis=1)
        chosen = cand[np.arange(len(vs)), pick]
        w = np.array([min(quality[(a, v)], quality[(b, v)]) for v in vs], np.float64)
        R, inl = average_rotation(chosen[:, :3, :3], w)
        t = chosen[:, :3, 3]
        t_med = np.median(t[inl], axis=0)
        dt = np.linalg.norm(t - t_med, axis=1)
        ok = inl & (dt <= max(3.0 * np.median(dt[inl]), 1e-3))
        T = np.eye(4)
        T[:3, :3] = R
        T[:3, 3] = np.average(t[ok], axis=0, weights=w[ok])
        rel[(a, b)] = T
    T_cam: list = [None] * n_cams
    T_cam[root] = np.eye(4)
    for a, b in spanning_tree(n_cams, edges, root):
        T_ab = rel[(a, b)] if (a, b) in rel else inv(rel[(b, a)])  # b-camera -> a-camera
        T_cam[b] = inv(T_ab) @ T_cam[a]
    order = [root] + [b for _, b in spanning_tree(n_cams, edges, root)]
    rank = {c: i for i, c in enumerate(order)}
    T_board: dict = {}
    sym: dict = {}
    for v, cams in by_view.items():
        cams = [c for c in cams if T_cam[c] is not None]
        if not cams:
            continue
        ref = max(cams, key=lambda c: (quality[(c, v)], -rank[c]))
        T_board[v] = inv(T_cam[ref]) @ view_T[(ref, v)]
        for c in cams:
            pred = T_cam[c] @ T_board[v]
            ang = [rotation_angle(pred[:3, :3], (view_T[(c, v)] @ Si)[:3, :3]) for Si in Sinv]
            sym[(c, v)] = int(np.argmin(ang))
    return T_cam, T_board, sym, edges, root

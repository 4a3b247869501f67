"""The initial solution: labelled markers to joint angles without an optimiser (issue 6, item 3).

`initial_motion(markers, skeleton, markerset) -> Motion` and `initial_motion_with_flags(...)`, which also
returns an (F, J) bool array: True where a joint's rotation in that frame is estimated, not observed.
Library frame (metres, Z-up) for the markers and the marker set; the skeleton may be in any length unit
(its offsets are converted, the root positions come back in its units), but must be Z-up.

Method (everything batched over frames; the only Python loops are over joints and sweeps):

1. **Direct segment frames.** Every segment with three or more markers in the set (not collinear) gets its
   world frame by a weighted Kabsch / Soederkvist-Wedin fit of the marker set's local offsets to the
   visible markers, in every frame where three or more (not collinear) are visible.
2. **Top-down pass.** Joint centres come from the skeleton (a child's world position is its parent's frame
   applied to its offset). A segment with a direct frame takes its rotation from it (the root its position
   too). Any other segment is rotated about its joint centre, from its parent's frame (local rotation
   identity) by the rotation that best aligns (least squares, closed form) the vectors from the joint
   centre to its visible markers and to the joint centres of its children that have direct frames (e.g.
   the elbow for the upper arm, the chest joint for the lower spine): with one such vector that is the
   minimal rotation pointing it right (the axial twist is kept from the parent). A joint without markers
   above a single line of descent that ends in a segment with a direct frame (the lower spine under the
   chest, the neck under the head) takes an equal share (1/L of the rotation vector, for L joints) of the
   rotation from its parent to that segment; any other segment without information keeps its parent's
   orientation. A segment with two markers whose parent has no direct frame (a foot
   below the thigh and shank estimates) uses the vector between its two markers instead of the vectors
   from its (less certain) joint centre. Frames where a segment had no information at all take the local
   rotation interpolated (slerp) from the nearest frames before and after that had some (held at the
   ends); a root without a fit likewise (its position linearly).
3. **Sweeps** (``sweeps``, default 2). Block-coordinate-descent sweeps over the whole skeleton, top-down,
   on the total weighted squared marker residual: the root's rotation and translation by a Kabsch fit of
   all visible markers, every other joint's rotation about its centre from all visible markers of its
   subtree (a Gauss-Newton step for ball joints, the exact closed-form angle for hinges). This settles
   chains of segments with fewer than three markers (thigh and shank around the knee, the spine between
   pelvis and chest, the neck under the head). Frames where a segment carrying markers had none visible
   but its subtree had some (a thigh placed through the knee by the shank) get ``extra_sweeps`` (20) more,
   on those frames only. Every block fit carries a tiny proximal term (1e-6 m^2) towards the current
   estimate, so directions no marker sees (the axial twist of a hand with one marker, the split of a
   twist between neck and head) keep the top-down estimate.

Joints with one or two rotation channels (a hinge knee: ``Xrotation``; an elbow: ``Yrotation Xrotation``)
are solved as such: one closed-form angle per channel axis (alternating for two), the axes being the BVH
file's axes (a Z-up skeleton's channels are those of its Y-up file: file X, Y, Z are library X, Z, -Y).
Joints without rotation channels keep the identity. Joints with three rotation channels are ball joints.

Flags: True where the segment carries markers in the set but none is visible in that frame, or where no
marker of its whole subtree is visible (its rotation is then interpolated in time or a guess, such as a toe
without markers); the root also where its own frame could not be fitted.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from mocap.markerset import Markers, MarkerSet
from mocap.motion import Motion
from mocap.skeleton import ROTATION_CHANNELS, Skeleton, length_scale
from mocap.solve._segment_math import (
    best_rotation,
    kabsch,
    mat_to_quat,
    quat_to_mat,
)

__all__ = ["initial_motion", "initial_motion_with_flags", "channel_axes", "observed_markers",
           "segment_poses"]

PRIOR_WEIGHT = 1e-6  # m^2: the proximal term of every block fit (a marker 1 mm from the joint centre)
MIN_SPREAD = 2.5e-5  # m^2: second principal variance below which a segment's markers count as collinear
_FILE_TO_LIBRARY = {"X": (1.0, 0.0, 0.0), "Y": (0.0, 0.0, 1.0), "Z": (0.0, -1.0, 0.0)}
_SAME = {"X": (1.0, 0.0, 0.0), "Y": (0.0, 1.0, 0.0), "Z": (0.0, 0.0, 1.0)}


def channel_axes(skeleton: Skeleton, j: int) -> np.ndarray:
    """(K, 3) unit axes, in the skeleton's (library) frame, of joint j's rotation channels in file order.
    A Z-up skeleton's channels are those of its Y-up BVH file (file X, Y, Z = library X, Z, -Y)."""
    table = _FILE_TO_LIBRARY if skeleton.up == "z" else _SAME
    return np.array([table[c[0]] for c in skeleton.channels[j] if c in ROTATION_CHANNELS],
                    dtype=np.float64).reshape(-1, 3)


@dataclass(frozen=True)
class _Plan:
    parents: np.ndarray
    offsets: np.ndarray  # (J, 3) metres
    translates: np.ndarray  # (J,) bool: the joint's position is free (root with position channels)
    mjoint: np.ndarray  # (M,) joint index of each marker
    moff: np.ndarray  # (M, 3) metres
    mweight: np.ndarray  # (M,)
    own: tuple  # per joint: marker indices on it
    sub_markers: tuple  # per joint: marker indices in its subtree
    sub_joints: tuple  # per joint: joint indices in its subtree, itself first
    children: tuple
    axes: tuple  # per joint: None (ball), (0, 3) (fixed) or (K, 3) channel axes (K = 1, 2)
    direct: np.ndarray  # (J,) bool: three or more non-collinear markers in the set
    sub_order: tuple  # per joint: its subtree's markers, own first, then each child's sub_order

    @property
    def own_count(self) -> np.ndarray:
        return np.array([m.size for m in self.own])


def _spread(offsets: np.ndarray, weights: np.ndarray) -> np.ndarray:
    """Second principal variance (...,) of weighted points (..., K, 3) (an underestimate-free proxy: the
    sum of the 2x2 principal minors of the covariance over its trace, ~lambda2 when lambda3 is small)."""
    w = weights / np.maximum(weights.sum(axis=-1, keepdims=True), 1e-300)
    c = np.einsum("...k,...ki->...i", w, offsets)
    d = offsets - c[..., None, :]
    cov = np.einsum("...k,...ki,...kj->...ij", w, d, d)
    tr = np.trace(cov, axis1=-2, axis2=-1)
    minors = (cov[..., 0, 0] * cov[..., 1, 1] - cov[..., 0, 1] ** 2 + cov[..., 0, 0] * cov[..., 2, 2]
              - cov[..., 0, 2] ** 2 + cov[..., 1, 1] * cov[..., 2, 2] - cov[..., 1, 2] ** 2)
    return minors / np.maximum(tr, 1e-300)


def _make_plan(skeleton: Skeleton, markerset: MarkerSet) -> _Plan:
    if skeleton.up != "z":
        raise ValueError(f"the skeleton must be Z-up like the markers (library frame), not "
                         f"{skeleton.up!r}-up")
    n = skeleton.n_joints
    mjoint = markerset.check(skeleton)
    offsets = skeleton.offsets * length_scale(skeleton.units, "m")
    own = tuple(np.flatnonzero(mjoint == j) for j in range(n))
    sub_joints: list[list[int]] = [[j] for j in range(n)]
    for j in range(n - 1, -1, -1):  # children after parents: accumulate bottom-up
        p = skeleton.parents[j]
        if p >= 0:
            sub_joints[p].extend(sub_joints[j])
    sub_joints_a = tuple(np.array([j] + sorted(set(s) - {j}), np.int64) for j, s in enumerate(sub_joints))
    sub_markers = tuple(np.flatnonzero(np.isin(mjoint, s)) for s in sub_joints_a)
    axes = []
    for j in range(n):
        a = channel_axes(skeleton, j)
        axes.append(None if a.shape[0] >= 3 else a)
    translates = np.zeros(n, bool)
    translates[skeleton.position_joints] = skeleton.parents[skeleton.position_joints] < 0
    direct = np.array([own[j].size >= 3 and _spread(markerset.offsets[own[j]], np.ones(own[j].size))
                       > MIN_SPREAD for j in range(n)])
    children = tuple(skeleton.children(j) for j in range(n))
    sub_order: list = [None] * n
    for j in range(n - 1, -1, -1):
        sub_order[j] = np.concatenate([own[j]] + [sub_order[c] for c in children[j]]).astype(np.int64)
    return _Plan(skeleton.parents, offsets, translates, mjoint, markerset.offsets, markerset.weights, own,
                 sub_markers, sub_joints_a, children, tuple(axes), direct, tuple(sub_order))


def observed_markers(markers: Markers, markerset: MarkerSet) -> tuple[np.ndarray, np.ndarray]:
    """(F, M, 3) positions of the marker set's markers (in its order; 0 where missing) and (F, M) bool
    visibility (finite in the take). Marker-set markers absent from the take are never visible; take
    markers not in the set are ignored."""
    index = {n: i for i, n in enumerate(markers.names)}
    y = np.zeros((markers.n_frames, len(markerset), 3))
    vis = np.zeros((markers.n_frames, len(markerset)), bool)
    cols = [(m, index[n]) for m, n in enumerate(markerset.names) if n in index]
    if cols:
        mi, ti = np.array(cols).T
        pos = markers.positions[:, ti]
        ok = np.isfinite(pos).all(axis=-1)
        y[:, mi] = np.where(ok[..., None], pos, 0.0)
        vis[:, mi] = ok
    return y, vis


def _fill_in_time(q: np.ndarray, ok: np.ndarray) -> np.ndarray:
    """(F, 4) quaternions with frames where ``ok`` is False replaced by the slerp between the nearest ok
    frames before and after (held at the ends); unchanged when no frame (or every frame) is ok."""
    if ok.all() or not ok.any():
        return q
    from mocap.rotations import quat_slerp

    f = np.arange(ok.size)
    prev = np.maximum.accumulate(np.where(ok, f, -1))
    nxt = np.minimum.accumulate(np.where(ok, f, ok.size)[::-1])[::-1]
    lo = np.where(prev >= 0, prev, nxt)
    hi = np.where(nxt < ok.size, nxt, prev)
    t = np.where(hi > lo, (f - lo) / np.maximum(hi - lo, 1), 0.0)
    out = q.copy()
    bad = ~ok
    out[bad] = quat_slerp(q[lo[bad]], q[hi[bad]], t[bad])
    return out


def _fill_vectors(v: np.ndarray, ok: np.ndarray) -> np.ndarray:
    """(F, 3) with frames where ``ok`` is False linearly interpolated (held at the ends)."""
    if ok.all() or not ok.any():
        return v
    f = np.arange(ok.size)
    return np.stack([np.interp(f, f[ok], v[ok, k]) for k in range(3)], axis=-1)


def _mv(r: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Component-major (3, 3, F) matrices times a constant vector (3,) -> (3, F)."""
    return r[:, 0] * v[0] + r[:, 1] * v[1] + r[:, 2] * v[2]


def _mm(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Component-major matrix product: (3, 3, F) x (3, 3, F) -> (3, 3, F)."""
    return a[:, 0, None] * b[0][None] + a[:, 1, None] * b[1][None] + a[:, 2, None] * b[2][None]


def _fit_restricted_cm(S: np.ndarray, axes: np.ndarray, r_parent: np.ndarray, r_cur: np.ndarray,
                       rounds: int = 3) -> np.ndarray:
    """World increment (3, 3, F) for a joint with 1 or 2 rotation channels (local axes ``axes`` (K, 3) in
    channel order), component-major S (3, 3, F), r_parent and r_cur (3, 3, F): the closed-form angle about
    each channel's world axis in turn (alternating for K = 2). ``r_cur`` must lie on the joint's manifold
    R_parent R1(t1) R2(t2)."""
    F = S.shape[-1]
    total = np.broadcast_to(np.eye(3)[:, :, None], (3, 3, F)).copy()
    if axes.shape[0] == 0:
        return total
    r = r_cur
    for _ in range(rounds if axes.shape[0] > 1 else 1):
        for k in range(axes.shape[0]):
            # d/d theta_k acts about R_parent R_1 .. R_{k-1} e_k: R_parent e_1 for the first channel and
            # R_cur e_K for the last one (R_K leaves e_K fixed).
            base = r_parent if k == 0 else r
            u = _mv(base, axes[k])
            su = S[:, 0] * u[0] + S[:, 1] * u[1] + S[:, 2] * u[2]
            a = S[0, 0] + S[1, 1] + S[2, 2] - (u[0] * su[0] + u[1] * su[1] + u[2] * su[2])
            b = u[0] * (S[1, 2] - S[2, 1]) + u[1] * (S[2, 0] - S[0, 2]) + u[2] * (S[0, 1] - S[1, 0])
            d = _rodrigues(u * np.arctan2(b, a))
            if axes.shape[0] > 1:
                S = _mm(d, S)
                r = _mm(d, r)
            total = _mm(d, total)
    return total


def _fit_restricted(S: np.ndarray, axes: np.ndarray, r_parent: np.ndarray, r_cur: np.ndarray) -> np.ndarray:
    """`_fit_restricted_cm` on frame-major (F, 3, 3) arrays."""
    cm = [np.ascontiguousarray(np.broadcast_to(x, S.shape).transpose(1, 2, 0)) for x in (S, r_parent, r_cur)]
    return _fit_restricted_cm(cm[0], axes, cm[1], cm[2]).transpose(2, 0, 1)


def _solve_block(S: np.ndarray, axes, r_parent: np.ndarray, r_cur: np.ndarray) -> np.ndarray:
    S = S + PRIOR_WEIGHT * np.eye(3)
    if axes is None:
        return best_rotation(S)
    return _fit_restricted(S, axes, r_parent, r_cur)


def _cross_cov(a: np.ndarray, y: np.ndarray, w: np.ndarray) -> np.ndarray:
    """S = sum_k w a y^T: a, y (F, K, 3), w (F, K) -> (F, 3, 3)."""
    return np.matmul((a * w[..., None]).swapaxes(-1, -2), y)


def _chain_to_direct(plan: _Plan, j: int, max_length: int = 4):
    """(d, L) when joint j's markers all lie below a single line of descent that reaches a segment d with
    a direct frame after L joints (j and d included), else None."""
    k, length = j, 1
    while length < max_length:
        kids = [int(c) for c in plan.children[k] if plan.sub_markers[c].size]
        if len(kids) != 1:
            return None
        k = kids[0]
        length += 1
        if plan.direct[k]:
            return k, length
    return None


def _top_down(plan: _Plan, y: np.ndarray, w: np.ndarray):
    """Steps 1 and 2 of the module doc: world rotations (F, J, 3, 3) and positions (F, J, 3) (metres),
    and per joint the frames where it had information of its own (F, J) bool."""
    F, n = y.shape[0], plan.parents.size
    eye = np.broadcast_to(np.eye(3), (F, 3, 3))
    direct_r, direct_t, direct_ok = {}, {}, {}
    for j in np.flatnonzero(plan.direct):
        m = plan.own[j]
        wj = w[:, m]
        r, t, _ = kabsch(plan.moff[m], y[:, m], wj)
        ok = ((wj > 0).sum(axis=1) >= 3) & (_spread(np.broadcast_to(plan.moff[m], (F, m.size, 3)),
                                                     (wj > 0).astype(float)) > MIN_SPREAD)
        direct_r[j], direct_t[j], direct_ok[j] = r, t, ok
    rw = np.empty((F, n, 3, 3))
    pw = np.empty((F, n, 3))
    informed = np.zeros((F, n), bool)
    for j in range(n):
        par = plan.parents[j]
        r_par = eye if par < 0 else rw[:, par]
        pivot = (np.broadcast_to(plan.offsets[j], (F, 3)) if par < 0
                 else pw[:, par] + np.einsum("fij,j->fi", r_par, plan.offsets[j]))
        if plan.axes[j] is not None and plan.axes[j].shape[0] == 0:
            rw[:, j], pw[:, j] = r_par, pivot  # no rotation channels: fixed
            continue
        # Vectors from the joint centre: own markers and the centres of children with direct frames.
        m = plan.own[j]
        a_list = [plan.moff[m]]  # local vectors (K, 3), their targets (F, K, 3) and weights (F, K)
        y_list, w_list = [y[:, m]], [w[:, m]]
        if m.size == 2 and par >= 0 and not plan.direct[par]:
            # The joint centre comes down a chain of estimates (an ankle below a thigh and a shank): where
            # both markers are seen, use the vector between them, which does not depend on it (with the
            # prior, the minimal rotation from the parent's orientation that points it right).
            both = (w[:, m] > 0).all(axis=1)
            a_list.append((plan.moff[m[1]] - plan.moff[m[0]])[None])
            y_list.append((y[:, m[1]] - y[:, m[0]] + pivot)[:, None])
            w_list.append(np.where(both, w[:, m].sum(axis=1), 0.0)[:, None])
            w_list[0] = np.where(both[:, None], 0.0, w[:, m])
        for c in plan.children[j]:
            if c in direct_ok:
                a_list.append(plan.offsets[c][None])
                y_list.append(direct_t[c][:, None])
                w_list.append(direct_ok[c][:, None].astype(float))
        a_local = np.concatenate(a_list, axis=0)
        a = np.einsum("fij,kj->fki", r_par, a_local)
        yy = np.concatenate(y_list, axis=1)
        ww = np.concatenate(w_list, axis=1)
        info = (ww > 0).any(axis=1)
        if par < 0 and plan.translates[j]:
            # A free root: rigid fit (rotation and translation) of the same points, centred.
            r_fit, t_fit, _ = kabsch(np.concatenate([plan.moff[m]] + [plan.offsets[c][None] for c in
                                                                       plan.children[j] if c in direct_ok]),
                                     yy, ww)
            ok = ((ww > 0).sum(axis=1) >= 3)
            if j in direct_ok:
                r_fit = np.where(direct_ok[j][:, None, None], direct_r[j], r_fit)
                t_fit = np.where(direct_ok[j][:, None], direct_t[j], t_fit)
                ok = ok | direct_ok[j]
            q = _fill_in_time(mat_to_quat(r_fit), ok)
            rw[:, j] = quat_to_mat(q) if ok.any() else eye
            pw[:, j] = _fill_vectors(t_fit, ok) if ok.any() else pivot
            informed[:, j] = ok
            continue
        chain = _chain_to_direct(plan, j) if m.size == 0 and plan.axes[j] is None else None
        need = info & ~direct_ok[j] if j in direct_ok else info  # frames the direct frame does not cover
        if need.all():
            S = _cross_cov(a, yy - pivot[:, None], ww)
            r_new = np.matmul(_solve_block(S, plan.axes[j], r_par, r_par), r_par)
        elif need.any():
            r_new = np.array(r_par)
            rp = r_par[need]
            S = _cross_cov(a[need], yy[need] - pivot[need, None], ww[need])
            r_new[need] = np.matmul(_solve_block(S, plan.axes[j], rp, rp), rp)
        elif info.any():
            r_new = np.array(r_par)  # every informed frame has a direct frame, set below
        elif chain is not None and chain[0] in direct_ok:
            # A joint without markers above a chain ending in a segment with a direct frame (the lower
            # spine under the chest, the neck under the head): an equal share of the rotation between the
            # parent and that segment for each joint of the chain (the sweeps settle the rest).
            from mocap.rotations import quat_from_rotvec, quat_to_rotvec

            d, length = chain
            rel = mat_to_quat(np.matmul(r_par.swapaxes(-1, -2), direct_r[d]))
            share = quat_to_mat(quat_from_rotvec(quat_to_rotvec(rel) / length))
            r_new = np.where(direct_ok[d][:, None, None], np.matmul(r_par, share), r_par)
            info = direct_ok[d].copy()
        else:
            r_new = np.array(r_par)
        npts = (ww > 0).sum(axis=1)
        full = npts >= 2
        if j in direct_ok:
            full = full | direct_ok[j]
        partial = (npts == 1) & ~full
        if partial.any() and full.any():
            # One vector fixes two of three rotations: rotate minimally from the local rotation interpolated
            # in time between the frames around that were fully determined, not from the parent's.
            filled = _fill_in_time(mat_to_quat(np.matmul(r_par.swapaxes(-1, -2), r_new)), full)
            rp = r_par[partial]
            prior = np.matmul(rp, quat_to_mat(filled[partial]))
            Sp = _cross_cov(np.einsum("fij,kj->fki", prior, a_local), yy[partial] - pivot[partial, None],
                            ww[partial])
            r_new[partial] = np.matmul(_solve_block(Sp, plan.axes[j], rp, prior), prior)
        if j in direct_ok:
            target = direct_r[j]
            if plan.axes[j] is not None:  # project the direct frame onto the joint's channels
                target = np.matmul(_fit_restricted(np.matmul(r_par, target.swapaxes(-1, -2)), plan.axes[j],
                                                   r_par, r_par), r_par)
            r_new = np.where(direct_ok[j][:, None, None], target, r_new)
            info = info | direct_ok[j]
        if info.any() and not info.all():
            local = mat_to_quat(np.matmul(r_par.swapaxes(-1, -2), r_new))
            r_new = np.matmul(r_par, quat_to_mat(_fill_in_time(local, info)))
        rw[:, j] = r_new
        pw[:, j] = pivot
        informed[:, j] = info
    return rw, pw, informed


def _rot_vecs(r: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Rotate component-major vectors: r (3, 3, F), v (3, F, K) -> (3, F, K)."""
    return (r[:, 0, :, None] * v[0] + r[:, 1, :, None] * v[1] + r[:, 2, :, None] * v[2])


def _rodrigues(omega: np.ndarray) -> np.ndarray:
    """(3, F) rotation vectors -> (3, 3, F) matrices."""
    th = np.sqrt(np.sum(omega * omega, axis=0))
    small = th < 1e-8
    ths = np.where(small, 1.0, th)
    a = np.where(small, 1.0 - th * th / 6.0, np.sin(ths) / ths)
    b = np.where(small, 0.5 - th * th / 24.0, (1.0 - np.cos(ths)) / (ths * ths))
    x, y, z = omega
    r = np.empty((3, 3) + omega.shape[1:])
    r[0, 0] = 1 - b * (y * y + z * z)
    r[1, 1] = 1 - b * (x * x + z * z)
    r[2, 2] = 1 - b * (x * x + y * y)
    r[0, 1], r[1, 0] = b * x * y - a * z, b * x * y + a * z
    r[0, 2], r[2, 0] = b * x * z + a * y, b * x * z - a * y
    r[1, 2], r[2, 1] = b * y * z - a * x, b * y * z + a * x
    return r


def _mv3(r: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Component-major (3, 3, F) matrices times (3, F) vectors -> (3, F)."""
    return r[:, 0] * v[0] + r[:, 1] * v[1] + r[:, 2] * v[2]


def _gn_step(c: np.ndarray, b: np.ndarray) -> np.ndarray:
    """One Gauss-Newton step for the world rotation increment of a ball joint from the moments of its
    vectors a (from the joint centre) and targets y: c = sum w a a^T, b = sum w a y^T (3, 3, F). Normal
    equations (sum w (|a|^2 I - a a^T) + prior I) omega = sum w a x y, solved per frame in closed form
    (symmetric 3x3 by cofactors); returns the rotation (3, 3, F)."""
    g = np.stack([b[1, 2] - b[2, 1], b[2, 0] - b[0, 2], b[0, 1] - b[1, 0]])
    tr = c[0, 0] + c[1, 1] + c[2, 2] + PRIOR_WEIGHT
    m00, m11, m22 = tr - c[0, 0], tr - c[1, 1], tr - c[2, 2]
    m01, m02, m12 = -c[0, 1], -c[0, 2], -c[1, 2]
    i00 = m11 * m22 - m12 * m12
    i01 = m02 * m12 - m01 * m22
    i02 = m01 * m12 - m02 * m11
    i11 = m00 * m22 - m02 * m02
    i12 = m01 * m02 - m00 * m12
    i22 = m00 * m11 - m01 * m01
    det = m00 * i00 + m01 * i01 + m02 * i02
    det = np.where(det > 0, det, 1.0)
    omega = np.stack([i00 * g[0] + i01 * g[1] + i02 * g[2], i01 * g[0] + i11 * g[1] + i12 * g[2],
                      i02 * g[0] + i12 * g[1] + i22 * g[2]]) / det
    return _rodrigues(omega)


def _sweeps(plan: _Plan, y: np.ndarray, w: np.ndarray, local: list, root_pos: dict, n_sweeps: int) -> None:
    """Block-coordinate-descent sweeps on the total weighted squared marker residual, in place on the local
    rotations ``local`` (per joint (3, 3, F)) and ``root_pos`` (root joint -> (3, F)).

    Before each top-down sweep, a bottom-up pass expresses every joint's subtree markers in its own frame
    (they move rigidly with it while it is updated); the top-down pass then fits each joint's rotation
    about its centre to its subtree's visible markers: ball joints by a Gauss-Newton step, hinges by their
    closed-form angles, a free root by a Kabsch fit (rotation and translation)."""
    n = plan.parents.size
    F = y.shape[1]
    eye = np.broadcast_to(np.eye(3)[:, :, None], (3, 3, F))
    y_sub = [y[:, :, plan.sub_order[j]] for j in range(n)]
    w_sub = [w[:, plan.sub_order[j]] for j in range(n)]
    for _ in range(n_sweeps):
        sub = [None] * n  # per joint: (3, F, K) subtree markers in the joint's frame, order plan.sub_order
        for j in range(n - 1, -1, -1):
            parts = []
            m = plan.own[j]
            if m.size:
                parts.append(np.broadcast_to(plan.moff[m].T[:, None, :], (3, F, m.size)))
            for c in plan.children[j]:
                if sub[c] is not None and sub[c].shape[2]:
                    parts.append(plan.offsets[c][:, None, None] + _rot_vecs(local[c], sub[c]))
            sub[j] = np.concatenate(parts, axis=2) if parts else np.zeros((3, F, 0))
        world = [None] * n
        wpos = [None] * n
        for j in range(n):
            par = plan.parents[j]
            r_par = eye if par < 0 else world[par]
            if par < 0:
                pivot = root_pos[j] if j in root_pos else np.broadcast_to(plan.offsets[j][:, None], (3, F))
            else:
                pivot = wpos[par] + _mv(r_par, plan.offsets[j])
            rj = _mm(r_par, local[j])
            order = plan.sub_order[j]
            fixed = plan.axes[j] is not None and plan.axes[j].shape[0] == 0
            if order.size and not (fixed and not plan.translates[j]):
                # Moments in the joint's frame, rotated once: sum w a y^T = R (sum w L y^T - (sum w L) p^T)
                # for a = R L (L: the subtree markers in the joint's frame), y relative to the centre p.
                ws = w_sub[j]
                wl = sub[j] * ws
                sl = wl.sum(axis=2)  # (3, F)
                bl = np.einsum("ifk,jfk->ijf", wl, y_sub[j]) - sl[:, None] * pivot[None]
                sa = _mv3(rj, sl)  # sum w a
                S = _mm(rj, bl)  # sum w a (y - p)^T
                if par < 0 and plan.translates[j]:
                    wsum = ws.sum(axis=1)
                    wn = np.where(wsum > 0, wsum, 1.0)
                    ca = sa / wn
                    cy = (np.einsum("fk,ifk->if", ws, y_sub[j]) - wsum * pivot) / wn
                    S = S - wsum * ca[:, None] * cy[None] + PRIOR_WEIGHT * np.eye(3)[:, :, None]
                    if fixed:
                        d = np.broadcast_to(np.eye(3)[:, :, None], S.shape)
                    elif plan.axes[j] is None:
                        d = np.ascontiguousarray(best_rotation(S.transpose(2, 0, 1)).transpose(1, 2, 0))
                    else:
                        d = _fit_restricted_cm(S, plan.axes[j], eye, rj)
                    # x' = cy + d (x - ca) for every vector from the old root position.
                    pivot = pivot + cy - _mv3(d, ca)
                    root_pos[j] = np.ascontiguousarray(pivot)
                elif plan.axes[j] is None:
                    cl = np.einsum("ifk,jfk->ijf", wl, sub[j])
                    d = _gn_step(_mm(_mm(rj, cl), rj.transpose(1, 0, 2)), S)
                else:
                    d = _fit_restricted_cm(S + PRIOR_WEIGHT * np.eye(3)[:, :, None], plan.axes[j], r_par, rj)
                rj = _mm(d, rj)
                local[j] = _mm(r_par.transpose(1, 0, 2), rj)
            world[j] = rj
            wpos[j] = pivot


def segment_poses(markers: Markers, skeleton: Skeleton, markerset: MarkerSet, *, sweeps: int = 2,
                  extra_sweeps: int = 20):
    """Local rotations (F, J, 3, 3), root positions {root joint: (F, 3)} in metres, and flags (F, J) of
    the initial solution (see the module doc)."""
    plan = _make_plan(skeleton, markerset)
    y, vis = observed_markers(markers, markerset)
    w = vis * plan.mweight
    rw, pw, informed = _top_down(plan, y, w)
    par = plan.parents
    n = par.size
    local = []
    for j in range(n):
        lr = rw[:, j] if par[j] < 0 else np.matmul(rw[:, par[j]].swapaxes(-1, -2), rw[:, j])
        local.append(np.ascontiguousarray(lr.transpose(1, 2, 0)))
    root_pos = {int(j): np.ascontiguousarray(pw[:, j].T) for j in range(n)
                if par[j] < 0 and plan.translates[j]}
    yc = np.ascontiguousarray(y.transpose(2, 0, 1))
    if sweeps:
        _sweeps(plan, yc, w, local, root_pos, sweeps)
    # Frames where a segment had nothing of its own in the top-down pass (its markers hidden) but its
    # subtree had markers: the sweeps converge slowly there (a thigh placed through the knee by the shank),
    # so they get more sweeps, on those frames only.
    seen_below = np.stack([w[:, plan.sub_markers[j]].any(axis=1) if plan.sub_markers[j].size
                           else np.zeros(w.shape[0], bool) for j in range(n)], axis=1)
    hard = np.flatnonzero((~informed & seen_below & (plan.own_count > 0)).any(axis=1))
    if extra_sweeps and hard.size:
        sub_local = [np.ascontiguousarray(lr[:, :, hard]) for lr in local]
        sub_root = {j: np.ascontiguousarray(p[:, hard]) for j, p in root_pos.items()}
        _sweeps(plan, np.ascontiguousarray(yc[:, hard]), w[hard], sub_local, sub_root, extra_sweeps)
        for j in range(n):
            local[j][:, :, hard] = sub_local[j]
        for j in root_pos:
            root_pos[j][:, hard] = sub_root[j]
    flags = np.zeros((markers.n_frames, n), bool)
    for j in range(n):
        if plan.own[j].size:
            flags[:, j] |= ~vis[:, plan.own[j]].any(axis=1)
        flags[:, j] |= ~vis[:, plan.sub_markers[j]].any(axis=1) if plan.sub_markers[j].size else True
        if par[j] < 0 and plan.translates[j]:
            flags[:, j] |= ~informed[:, j]
    local = np.stack([lr.transpose(2, 0, 1) for lr in local], axis=1)
    return local, {j: p.T for j, p in root_pos.items()}, flags


def initial_motion_with_flags(markers: Markers, skeleton: Skeleton, markerset: MarkerSet, *,
                              sweeps: int = 2) -> tuple[Motion, np.ndarray]:
    """The initial solution as a Motion on ``skeleton`` (local rotations (F, J, 4) wxyz, continuous in
    time; root positions in the skeleton's units; frame time 1 / rate) and the (F, J) bool flags:
    True where the joint's rotation is estimated, not observed (see the module doc)."""
    from mocap.rotations import quat_continuous

    local, root_pos, flags = segment_poses(markers, skeleton, markerset, sweeps=sweeps)
    q = quat_continuous(mat_to_quat(local), axis=0)
    scale = length_scale("m", skeleton.units)
    pj = skeleton.position_joints
    positions = np.empty((markers.n_frames, pj.size, 3))
    for i, j in enumerate(pj):
        positions[:, i] = root_pos[int(j)] * scale if int(j) in root_pos else skeleton.offsets[j]
    return Motion(skeleton, q, positions, 1.0 / markers.rate), flags


def initial_motion(markers: Markers, skeleton: Skeleton, markerset: MarkerSet) -> Motion:
    """Markers to joint angles without an optimiser: segment frames by SVD fits, joint centres from the
    skeleton, closed-form sweeps for segments with fewer than three markers (see the module doc)."""
    return initial_motion_with_flags(markers, skeleton, markerset)[0]

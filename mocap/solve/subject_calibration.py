"""Subject calibration (``--fit-skeleton``; issue 6, item 2): bone lengths (segment offsets) and marker
offsets of a subject from a range-of-motion take (or the take itself) and, optionally, a static trial.

`fit_subject(markers, skeleton, markerset, *, static=None) -> (Skeleton, MarkerSet, report)`.
Markers in metres, Z-up; the skeleton in any length unit (Z-up), returned in the same units with the same
names, hierarchy, channels and end sites (end-site offsets scaled, see below); the marker set's offsets in
metres.

Method, on up to ``max_frames`` frames of the take and the static trial (if given) pooled, chosen to cover
every pose they visit (farthest-point sampling of the markers in the pelvis frame):

1. **Functional centres where two segments are tracked.** Where a joint's segment and its parent each carry
   three or more markers, the segment frames from Kabsch fits give the joint centre by SCoRE (Ehrig et al.
   2006: the point fixed in both frames, linear least squares over the frames, closed form) for ball joints
   and the axis by SARA (Ehrig et al. 2007) for hinges (the centre is then only known along the axis: the
   point of it nearest the skeleton's). That is the starting bone offset (`mocap.solve._calib_functional`).
2. **Poses.** The initial solution (`mocap.solve.segment_frames`) with that skeleton.
3. **Poses and bone offsets together by Levenberg-Marquardt** (`mocap.solve._calib_bundle`): per frame the
   root translation and every joint's rotation (its channels' degrees of freedom), for the take every observed
   bone offset; residuals every visible marker; analytic derivatives; the per-frame pose blocks eliminated by
   a Schur complement, so the normal equations are as small as the geometry. This is SCoRE / SARA generalised
   to whole chains (a joint centre is the point that the offsets of both segments meet at), so it also
   calibrates segments with one or two markers (a thigh between pelvis and shank) and chains through joints
   without markers (a neck). A Tikhonov term ``regularisation |o - o_given|^2`` pulls the offsets towards the
   given ones; its default 0.01 is (1 mm marker noise / 1 cm prior uncertainty of a bone)^2, so it only
   decides what the frames do not (the position of a hinge's centre along its axis, the split of a chain whose
   joints always move together). After the first third of the iterations, a ball joint under a segment with
   two or more markers whose parent carries two or more (the ankle under the heel and toe markers) is
   restarted from an algebraic sphere fit of its markers in the parent's frame (`sphere_centre`): from a far
   start the first poses roll a two-marker foot to make up for a wrong shank, and the descent then crawls or
   stops in the mirrored solution.
4. **Marker offsets** (``fit_markers``): each marker's mean position in its segment's frame over the
   frames, the poses fixed (least squares per marker).

Bones whose subtree carries no marker (a toe joint without toe markers) cannot be observed: they are scaled by
the median length ratio of the observed bones; end sites by their joint's own bone ratio. Joints between two
segments that always move together (in the synthetic takes the three spine joints share their angles) are only
weakly determined: their sum is, the split between them is left to the noise and the prior (see
docs/solving.md). A pair of markers straddling a joint (medial and lateral) needs no special case: the joint
centre is fitted from both.
"""

from __future__ import annotations

import numpy as np

from mocap.markerset import Markers, MarkerSet
from mocap.skeleton import Skeleton, length_scale
from mocap.solve._calib_bundle import _fk, bundle_adjust
from mocap.solve._calib_functional import sara_axis, score_centre
from mocap.solve._segment_math import kabsch
from mocap.solve.segment_frames import _make_plan, observed_markers, segment_poses

__all__ = ["fit_subject", "select_frames", "sphere_centre"]


def select_frames(markers: Markers, max_frames: int, min_visible: float = 0.5,
                  features: np.ndarray | None = None) -> np.ndarray:
    """Indices (sorted) of up to ``max_frames`` frames among those where at least ``min_visible`` of the
    markers are visible. Without ``features``: evenly spread over the take. With ``features`` (F, K) (a pose
    description per frame, e.g. the markers in the pelvis frame): farthest-point sampling, so that every
    pose the take visits is represented and long still stretches do not crowd out short exercises (an
    ankle's range of motion)."""
    vis = markers.visible().mean(axis=1) >= min_visible
    good = np.flatnonzero(vis)
    if good.size <= max_frames:
        return good
    if features is None:
        return good[np.round(np.linspace(0, good.size - 1, max_frames)).astype(np.int64)]
    x = np.asarray(features, dtype=np.float64)[good]
    chosen = [0]
    dist = np.sum((x - x[0]) ** 2, axis=1)
    for _ in range(max_frames - 1):
        i = int(np.argmax(dist))
        chosen.append(i)
        dist = np.minimum(dist, np.sum((x - x[i]) ** 2, axis=1))
    return np.sort(good[np.array(chosen)])


def _pose_features(markers: Markers, markerset: MarkerSet, plan) -> np.ndarray:
    """(F, 3M) the markers in the frame of the root segment's markers (Kabsch), or centred per frame when
    the root has fewer than three; missing markers 0."""
    y, vis = observed_markers(markers, markerset)
    roots = [j for j in range(plan.parents.size) if plan.parents[j] < 0 and plan.direct[j]]
    w = vis.astype(float)
    if roots:
        m = plan.own[roots[0]]
        r, t, _ = kabsch(markerset.offsets[m], y[:, m], w[:, m])
    else:
        r = np.broadcast_to(np.eye(3), (y.shape[0], 3, 3))
        t = np.einsum("fm,fmi->fi", w, y) / np.maximum(w.sum(axis=1), 1)[:, None]
    rel = np.einsum("fji,fmj->fmi", r, y - t[:, None])
    return np.where(vis[..., None], rel, 0.0).reshape(y.shape[0], -1)


def _subset(markers: Markers, idx: np.ndarray, names) -> Markers:
    index = {n: i for i, n in enumerate(markers.names)}
    pos = np.full((idx.size, len(names), 3), np.nan)
    for m, n in enumerate(names):
        if n in index:
            pos[:, m] = markers.positions[idx, index[n]]
    return Markers(tuple(names), pos, markers.rate)


def _world_rotations(parents: np.ndarray, local: np.ndarray) -> np.ndarray:
    rw = np.empty_like(local)
    for j, p in enumerate(parents):
        rw[:, j] = local[:, j] if p < 0 else np.matmul(rw[:, p], local[:, j])
    return rw


def _paths(parents: np.ndarray, joint: int, bone_col: dict) -> list[int]:
    out = []
    k = joint
    while k >= 0 and parents[k] >= 0:
        if k in bone_col:
            out.append(k)
        k = parents[k]
    return out


def _marker_residuals(plan, parents, local, root_pos, offsets, moff, y, vis):
    """(F, M) distances (m) between the model's and the observed markers (NaN where not visible)."""
    F, n = local.shape[0], parents.size
    rw = np.empty_like(local)
    pw = np.empty((F, n, 3))
    for j, p in enumerate(parents):
        if p < 0:
            rw[:, j] = local[:, j]
            pw[:, j] = root_pos.get(j, np.broadcast_to(offsets[j], (F, 3)))
        else:
            rw[:, j] = np.matmul(rw[:, p], local[:, j])
            pw[:, j] = pw[:, p] + np.einsum("fij,j->fi", rw[:, p], offsets[j])
    xm = pw[:, plan.mjoint] + np.einsum("fmij,mj->fmi", rw[:, plan.mjoint], moff)
    d = np.linalg.norm(xm - y, axis=-1)
    return np.where(vis, d, np.nan)


def sphere_centre(points: np.ndarray, weights: np.ndarray):
    """Common centre of K spheres, each point track on its own sphere: points (F, K, 3), weights (F, K).
    Algebraic least squares, closed form: 2 x.c + s_k = |x|^2 with s_k = r_k^2 - |c|^2. Returns (c (3,),
    radii (K,), conditioning: smallest over largest singular value of the column-scaled system)."""
    F, K = weights.shape
    keep = weights > 0
    rows = []
    rhs = []
    for k in range(K):
        x = points[keep[:, k], k]
        sw = np.sqrt(weights[keep[:, k], k])[:, None]
        a = np.zeros((x.shape[0], 3 + K))
        a[:, :3] = 2 * x
        a[:, 3 + k] = 1.0
        rows.append(a * sw)
        rhs.append(np.sum(x * x, axis=1) * sw[:, 0])
    a = np.concatenate(rows)
    b = np.concatenate(rhs)
    if a.shape[0] < 3 + K:
        return None, None, 0.0
    scale = np.maximum(np.linalg.norm(a, axis=0), 1e-300)
    sol, *_ = np.linalg.lstsq(a / scale, b, rcond=None)
    sol = sol / scale
    s = np.linalg.svd(a / scale, compute_uv=False)
    c = sol[:3]
    radii = np.sqrt(np.maximum(sol[3:] + c @ c, 0.0))
    return c, radii, float(s[-1] / s[0])


def _sphere_restart(plan, parents, local, root_pos, offsets, y, w, bones, joints_report, names,
                    min_move=0.003, min_cond=0.003) -> bool:
    """Replace the offsets of ball joints with two or more markers on their segment by the sphere-fit
    centre in the parent's frame where it moves them by more than ``min_move`` m (in place). The parent
    frames come from the top-down pass alone (``local``, ``root_pos``): segment by segment from their own
    markers, so a parent's frame does not bend to make up for its child's wrong centre."""
    rw, pw = _fk(parents, local, root_pos, offsets)
    moved = False
    for k in bones:
        m = plan.own[k]
        p = int(parents[k])
        if m.size < 2 or plan.axes[k] is not None or p < 0 or plan.own[p].size < 2:
            continue  # needs a ball joint, two markers on the segment, a parent frame from its own markers
        rel = np.einsum("fji,fmj->fmi", rw[:, p], y[:, m] - pw[:, p, None])
        c, _, cond = sphere_centre(rel, w[:, m])
        if c is None or cond < min_cond:
            continue
        step = float(np.linalg.norm(c - offsets[k]))
        if step > min_move:
            offsets[k] = c
            moved = True
            joints_report.setdefault(names[k], {})["sphere_restart_mm"] = round(1e3 * step, 3)
    return moved


def _rms(res: np.ndarray) -> float:
    return float(np.sqrt(np.nanmean(res ** 2))) if np.isfinite(res).any() else float("nan")


def fit_subject(markers: Markers, skeleton: Skeleton, markerset: MarkerSet, *, static: Markers | None = None,
                max_frames: int = 400, iterations: int = 15, fit_markers: bool = True,
                regularisation: float = 1e-2, sweeps: int = 8) -> tuple[Skeleton, MarkerSet, dict]:
    """Calibrate bone offsets and marker offsets (see the module doc). Returns the calibrated skeleton
    (same names, hierarchy, channels and units), marker set, and a JSON-serialisable report: per joint the
    method and residual, per bone its length before and after (mm), marker RMS per iteration."""
    if iterations < 1:
        raise ValueError(f"iterations must be at least 1, not {iterations}")
    to_m = length_scale(skeleton.units, "m")
    sk_m = Skeleton(skeleton.names, skeleton.parents, skeleton.offsets * to_m, skeleton.channels,
                    skeleton.end_parents, skeleton.end_offsets * to_m, "m", skeleton.up)
    plan = _make_plan(sk_m, markerset)
    parents = sk_m.parents
    n = sk_m.n_joints
    # The take and the static trial (if any) pooled: one static pose adds about one frame to the
    # selection, a range-of-motion trial given as the static adds all the poses it visits.
    pool = _subset(markers, np.arange(markers.n_frames), markerset.names)
    n_take = pool.n_frames
    if static is not None and static.n_frames:
        extra = _subset(static, np.arange(static.n_frames), markerset.names)
        pool = Markers(pool.names, np.concatenate([pool.positions, extra.positions]), pool.rate)
    idx = select_frames(pool, max_frames, features=_pose_features(pool, markerset, plan))
    if idx.size < 2:
        raise ValueError("subject calibration needs at least two frames with half of the markers visible")
    data = Markers(pool.names, pool.positions[idx], pool.rate)
    n_static = int(np.sum(idx >= n_take))
    y, vis = observed_markers(data, markerset)
    w = vis * plan.mweight
    pos_joints = set(sk_m.position_joints.tolist())
    bones = [k for k in range(n) if parents[k] >= 0 and plan.sub_markers[k].size and k not in pos_joints]
    offsets = sk_m.offsets.copy()
    moff = markerset.offsets.copy()
    joints_report: dict[str, dict] = {}

    # 1. SCoRE / SARA where a joint's segment and its parent both have marker-cluster frames.
    frames = {}
    for j in np.flatnonzero(plan.direct):
        m = plan.own[j]
        r, t, _ = kabsch(markerset.offsets[m], y[:, m], w[:, m])
        frames[int(j)] = (r, t, (w[:, m] > 0).sum(axis=1) >= 3)
    for k in bones:
        p = int(parents[k])
        if k in frames and p in frames:
            (rp, tp, okp), (rc, tc, okc) = frames[p], frames[k]
            ok = (okp & okc).astype(float)
            if ok.sum() < 10:
                continue
            if plan.axes[k] is not None and plan.axes[k].shape[0] == 1:
                _, _, cp, _, rms = sara_axis(rp, tp, rc, tc, ok, prior=offsets[k])
                joints_report[sk_m.names[k]] = {"method": "SARA axis (hinge), centre on it nearest the "
                                                          "skeleton's",
                                                "functional_residual_mm": round(1e3 * rms, 3)}
            else:
                cp, _, rms, _, cond = score_centre(rp, tp, rc, tc, ok)
                if cond < 1e-3:
                    continue
                joints_report[sk_m.names[k]] = {"method": "SCoRE",
                                                "functional_residual_mm": round(1e3 * rms, 3)}
            offsets[k] = cp

    prior_o = offsets.copy()
    prior_d = moff.copy()
    mu = regularisation
    sk_cur = Skeleton(sk_m.names, parents, offsets, sk_m.channels, sk_m.end_parents, sk_m.end_offsets, "m",
                      sk_m.up)
    ms_cur = MarkerSet(markerset.names, markerset.joints, moff, markerset.weights, markerset.name)
    local, root_pos, _ = segment_poses(data, sk_cur, ms_cur, sweeps=sweeps, extra_sweeps=0)
    rms_before = _rms(_marker_residuals(plan, parents, local, root_pos, offsets, moff, y, vis))
    first = max(1, min(iterations // 3, 6))
    local, root_pos, offsets, moff, costs = bundle_adjust(plan, parents, local, root_pos, offsets, moff, y, w,
                                                          bones, False, mu, prior_o, prior_d,
                                                          iterations=first)
    # Once the long bones are right, the centre of a ball joint under a segment with two or more markers
    # (an ankle under the heel and toe markers) by a sphere fit in the parent's frame: a global estimate,
    # where the Gauss-Newton path from a far start (the foot rolled to make up for a wrong shank) is slow.
    sk_cur = Skeleton(sk_m.names, parents, offsets, sk_m.channels, sk_m.end_parents, sk_m.end_offsets, "m",
                      sk_m.up)
    top_local, top_root, _ = segment_poses(data, sk_cur, ms_cur, sweeps=0, extra_sweeps=0)
    moved = _sphere_restart(plan, parents, top_local, top_root, offsets, y, w, bones, joints_report,
                            sk_m.names)
    if moved:
        sk_cur = Skeleton(sk_m.names, parents, offsets, sk_m.channels, sk_m.end_parents, sk_m.end_offsets,
                          "m", sk_m.up)
        ms_cur = MarkerSet(markerset.names, markerset.joints, moff, markerset.weights, markerset.name)
        local, root_pos, _ = segment_poses(data, sk_cur, ms_cur, sweeps=sweeps, extra_sweeps=0)
    if iterations > first:
        local, root_pos, offsets, moff, more = bundle_adjust(plan, parents, local, root_pos, offsets, moff,
                                                             y, w, bones, False, mu, prior_o, prior_d,
                                                             iterations=iterations - first)
        costs = costs + more[1:]
    if fit_markers:
        # Each marker's offset: its mean position in its segment's frame over the frames (poses fixed).
        rw, pw = _fk(parents, local, root_pos, offsets)
        seg = plan.mjoint
        rel = np.einsum("fmji,fmj->fmi", rw[:, seg], y - pw[:, seg])
        wsum = w.sum(axis=0)
        mean = np.einsum("fm,fmi->mi", w, rel) / np.maximum(wsum, 1e-300)[:, None]
        moff = np.where((wsum > 0)[:, None], mean, moff)
    res = _marker_residuals(plan, parents, local, root_pos, offsets, moff, y, vis)
    rms_history = [rms_before, _rms(res)]

    # Bones nothing observes: scaled by the median length ratio of the observed bones (the subject's
    # size against the given skeleton's); end sites by their joint's own bone ratio where it was observed.
    old_len = np.linalg.norm(sk_m.offsets, axis=1)
    new_len = np.linalg.norm(offsets, axis=1)
    ratio = np.where(old_len > 1e-9, new_len / np.maximum(old_len, 1e-12), 1.0)
    observed = set(bones)
    size = float(np.median(ratio[bones])) if bones else 1.0
    for k in range(n):
        p = int(parents[k])
        if p >= 0 and k not in observed and k not in pos_joints:
            offsets[k] = sk_m.offsets[k] * size
            ratio[k] = size
            joints_report[sk_m.names[k]] = {"method": "not observed (no markers below it): scaled by the "
                                                      "median ratio of the observed bones",
                                            "scale": round(size, 6)}
    ratio[[j for j in range(n) if parents[j] < 0]] = size
    end_offsets = sk_m.end_offsets * ratio[sk_m.end_parents][:, None]

    for k in bones:
        name = sk_m.names[k]
        rep = joints_report.setdefault(name, {})
        rep.setdefault("method", "least squares over frames (chain)")
        if "SCoRE" in rep["method"] or "SARA" in rep["method"]:
            rep["method"] += ", refined by least squares over frames"
        own = plan.own[k]
        rep["residual_mm"] = (round(1e3 * float(np.sqrt(np.nanmean(res[:, own] ** 2))), 3)
                              if own.size and np.isfinite(res[:, own]).any() else None)
    bones_report = {}
    for k in range(n):
        if parents[k] >= 0:
            after_mm = round(1e3 * float(np.linalg.norm(offsets[k])), 3)
            bones_report[sk_m.names[k]] = {"length_before_mm": round(1e3 * float(old_len[k]), 3),
                                           "length_after_mm": after_mm}
    moved = np.linalg.norm(moff - markerset.offsets, axis=1)
    report = {
        "frames": int(y.shape[0]),
        "static_frames": n_static,
        "iterations": len(costs) - 1,
        "fit_markers": bool(fit_markers),
        "marker_rms_mm_before": round(1e3 * rms_history[0], 4),
        "marker_rms_mm_after": round(1e3 * rms_history[1], 4),
        "joints": joints_report,
        "bones": bones_report,
        "markers_moved_mm": {nm: round(1e3 * float(v), 3)
                             for nm, v in zip(markerset.names, moved, strict=True)},
    }
    from_m = length_scale("m", skeleton.units)
    out_sk = Skeleton(skeleton.names, skeleton.parents, offsets * from_m, skeleton.channels,
                      skeleton.end_parents, end_offsets * from_m, skeleton.units, skeleton.up)
    out_ms = MarkerSet(markerset.names, markerset.joints, moff, markerset.weights, markerset.name)
    return out_sk, out_ms, report

"""A simulated optical capture: markers seen by a camera rig as 2D blob centroids, with realistic defects.

Per frame, camera and marker (world metres, Z-up; pixels raw, OpenCV convention):

1. the marker is projected through the full OpenCV model (`mocap.camera_model.project_points`);
2. it is missing where it is absent (NaN), behind the camera, outside the image (its centroid not within
   the pixel centres [0, W-1] x [0, H-1]) or outside the lens's valid field (where the distortion
   polynomial folds back), or hidden by the body: the segment from the camera centre to the marker passes
   through a body capsule (`body_capsules`, `occluded`);
3. markers whose image discs touch (centre distance < the sum of their blob radii) merge into one blob at
   their area-weighted centroid (transitively);
4. each blob is dropped with probability ``dropout``;
5. Gaussian noise of ``noise_px`` per axis is added (a blob pushed out of the image is lost);
6. ghost detections (stray reflections), a Poisson number with mean ``ghost_rate`` per camera and frame,
   uniform over the image.

Blob radius: the marker's diameter (14 mm) projected at its depth, fx * 0.007 m / depth, at least 1.5 px
(or a fixed ``blob_radius_px``). Everything is vectorised over frames, markers and cameras (frames in
chunks); random draws are made for the whole capture up front, so the result does not depend on chunking.
"""

from __future__ import annotations

import re

import numpy as np

from mocap.camera_model import distortion_valid_radius, project_points, to_camera
from mocap.cameras import CameraRig
from mocap.detections import Detections
from mocap.skeleton import Skeleton

__all__ = ["MARKER_DIAMETER", "blob_radii", "capsule_radius", "body_capsules", "occluded",
           "marker_visibility", "simulate_capture"]

MARKER_DIAMETER = 0.014  # metres
MIN_BLOB_RADIUS_PX = 1.5
_NEAR = 0.05  # metres: closer to a camera than this is not seen
_SKIN_TOL = 0.01  # metres: capsules are shrunk to stay this far from each marker
_CHUNK_ELEMENTS = 1 << 19  # frames per chunk: about this many (frame, marker, camera, capsule) elements

# (pattern on the bone's name, radius in metres); first match wins; the name is that of the joint the bone
# starts from (BVH convention: bone "LeftUpLeg" runs from LeftUpLeg to LeftLeg)
_RADII = (
    (r"thumb|index|middle|ring|pinky|little|finger", 0.010),
    (r"toe", 0.025),
    (r"foot|ankle", 0.040),
    (r"forearm|lowerarm|elbow|radius|ulna", 0.035),
    (r"upleg|thigh|upperleg|femur", 0.070),
    (r"leg|shin|calf|knee|tibia", 0.050),
    (r"hand|wrist|palm", 0.030),
    (r"shoulder|clavicle|collar|scapula", 0.050),
    (r"arm|humerus", 0.045),
    (r"neck", 0.050),
    (r"jaw", 0.040),
    (r"head|skull", 0.100),
    (r"hip|pelvis|root", 0.140),
    (r"chest|thorax|torso|upperback", 0.150),
    (r"spine|abdomen|back|waist|belly", 0.130),
)


def capsule_radius(name: str, length: float) -> float:
    """Radius (metres) of the capsule of a bone named ``name`` (the joint it starts from), ``length`` metres:
    thigh 7 cm, shin 5 cm, foot 4 cm, upper arm 4.5 cm, forearm 3.5 cm, hand 3 cm, pelvis 14 cm, chest
    15 cm, spine 13 cm, neck 5 cm, head 10 cm; otherwise a quarter of the length within [2, 8] cm."""
    key = name.lower().rsplit(":", 1)[-1]
    for pattern, radius in _RADII:
        if re.search(pattern, key):
            return radius
    return float(np.clip(0.25 * length, 0.02, 0.08))


def body_capsules(skeleton: Skeleton, world_positions, end_positions=None, min_length: float = 1e-3):
    """Capsules of the body: one per parent -> child bone (and joint -> end site with ``end_positions``
    (F, E, 3)), skipping bones shorter than ``min_length`` metres. world_positions (F, J, 3) metres.

    Returns (a (F, S, 3), b (F, S, 3), radius (S,)) in metres."""
    wp = np.asarray(world_positions, np.float64)
    par = skeleton.parents
    child = np.flatnonzero(par >= 0)
    a, b = wp[:, par[child]], wp[:, child]
    owners = list(par[child])
    if end_positions is not None and len(skeleton.end_parents):
        ep = np.asarray(end_positions, np.float64)
        a = np.concatenate([a, wp[:, skeleton.end_parents]], axis=1)
        b = np.concatenate([b, ep], axis=1)
        owners += list(skeleton.end_parents)
    length = np.median(np.linalg.norm(b - a, axis=-1), axis=0) if wp.shape[0] else np.zeros(len(owners))
    keep = np.flatnonzero(length >= min_length)
    radius = np.array([capsule_radius(skeleton.names[owners[s]], length[s]) for s in keep], np.float64)
    return a[:, keep], b[:, keep], radius


def blob_radii(depth, fx, diameter: float = MARKER_DIAMETER, min_px: float = MIN_BLOB_RADIUS_PX):
    """Image radius (px) of a marker of ``diameter`` metres at ``depth`` metres for focal length ``fx`` px
    (broadcast), at least ``min_px``."""
    depth = np.asarray(depth, np.float64)
    return np.maximum(np.asarray(fx) * (0.5 * diameter) / np.where(depth > 0, depth, np.inf), min_px)


def _occluded_chunk(O, P, A, B, rad, tol):
    """(f, M, C) True where the segment O_c -> P_fm passes through a capsule (A, B, rad) of the same frame,
    each capsule shrunk to stay ``tol`` away from the marker. O (C, 3), P (f, M, 3), A, B (f, S, 3)."""
    d2 = B - A  # (f, S, 3)
    e = np.einsum("fsk,fsk->fs", d2, d2)
    # marker to capsule axis: shrink the capsule so the marker lies outside it by tol
    w = P[:, :, None, :] - A[:, None, :, :]  # (f, M, S, 3)
    wd = np.einsum("fmsk,fsk->fms", w, d2)
    tm = np.clip(wd / e[:, None, :], 0.0, 1.0)
    dm2 = np.einsum("fmsk,fmsk->fms", w, w) - 2 * tm * wd + tm * tm * e[:, None]
    r_eff = np.minimum(rad, np.sqrt(np.maximum(dm2, 0.0)) - tol)  # (f, M, S)
    # segment (camera -> marker) to segment (capsule axis) distance, Ericson's closest points
    d1 = P[:, :, None, :] - O[None, None]  # (f, M, C, 3)
    r = O[None, :, None, :] - A[:, None, :, :]  # (f, C, S, 3)
    a = np.einsum("fmck,fmck->fmc", d1, d1)[..., None]  # (f, M, C, 1)
    f_ = np.einsum("fcsk,fsk->fcs", r, d2)[:, None]  # (f, 1, C, S)
    rr = np.einsum("fcsk,fcsk->fcs", r, r)[:, None]
    b = np.einsum("fmck,fsk->fmcs", d1, d2)  # (f, M, C, S)
    c = np.einsum("fmck,fcsk->fmcs", d1, r)
    e4 = e[:, None, None, :]
    denom = a * e4 - b * b
    par = denom <= 1e-12 * a * e4
    s = np.where(par, 0.0, np.clip((b * f_ - c * e4) / np.where(par, 1.0, denom), 0.0, 1.0))
    t = (b * s + f_) / e4
    lo, hi = t < 0.0, t > 1.0
    s = np.where(lo, np.clip(-c / a, 0.0, 1.0), np.where(hi, np.clip((b - c) / a, 0.0, 1.0), s))
    t = np.clip(t, 0.0, 1.0)
    dist2 = rr + s * s * a + t * t * e4 + 2 * s * c - 2 * t * f_ - 2 * s * t * b
    re = r_eff[:, :, None, :]
    return np.any((re > 0) & (dist2 < re * re), axis=-1)


def occluded(centers, marker_world, capsules, tol: float = _SKIN_TOL, chunk_frames: int | None = None):
    """(F, M, C) bool: marker m of frame f is hidden from camera c by a body capsule.

    centers (C, 3) camera centres, marker_world (F, M, 3) (NaN: never hidden), capsules (a (F, S, 3),
    b (F, S, 3), radius (S,)), metres. The segment from the camera centre to the marker is tested against
    every capsule; each capsule is shrunk for each marker to stay ``tol`` metres away from it (markers sit
    on the skin, and capsules are only approximate)."""
    O = np.asarray(centers, np.float64)
    X = np.asarray(marker_world, np.float64)
    A, B, rad = (np.asarray(v, np.float64) for v in capsules)
    F, M = X.shape[:2]
    C, S = O.shape[0], rad.shape[0]
    out = np.zeros((F, M, C), bool)
    if S == 0 or F == 0 or M == 0:
        return out
    X = np.where(np.isfinite(X), X, 1e6)  # far away: nothing lies between
    step = chunk_frames or max(1, _CHUNK_ELEMENTS // (M * C * S))
    for f0 in range(0, F, step):  # chunks of frames, to bound memory
        sl = slice(f0, f0 + step)
        out[sl] = _occluded_chunk(O, X[sl], A[sl], B[sl], rad, tol)
    out &= np.isfinite(np.asarray(marker_world)).all(-1)[..., None]
    return out


def marker_visibility(rig: CameraRig, marker_world, capsules=None, tol: float = _SKIN_TOL):
    """Per (F, M, C) reasons a marker is not seen, as bool masks: ``absent`` (NaN), ``behind`` (depth below
    5 cm), ``outside`` (centroid outside the image or the lens's valid field), ``occluded`` (by a capsule,
    among the others), and ``visible`` (none of these). Also ``uv`` (F, M, C, 2) px and ``depth``
    (F, M, C) m."""
    X = np.asarray(marker_world, np.float64)
    present = np.isfinite(X).all(-1)
    Xs = np.where(present[..., None], X, 0.0)
    uv = project_points(rig, Xs)  # (F, M, C, 2)
    xc = to_camera(rig, Xs)  # (F, M, C, 3)
    depth = xc[..., 2]
    front = present[..., None] & (depth > _NEAR)
    zn = np.where(front, depth, 1.0)
    rn2 = (xc[..., 0] ** 2 + xc[..., 1] ** 2) / (zn * zn)
    in_field = rn2 < distortion_valid_radius(rig.dist) ** 2
    w, h = rig.sizes[:, 0] - 1, rig.sizes[:, 1] - 1
    in_image = (uv[..., 0] >= 0) & (uv[..., 0] <= w) & (uv[..., 1] >= 0) & (uv[..., 1] <= h)
    seen = front & in_field & in_image
    occ = np.zeros_like(seen)
    if capsules is not None:
        occ = occluded(rig.centers, np.where(seen.any(-1, keepdims=True), X, np.nan), capsules, tol) & seen
    absent = np.broadcast_to(~present[..., None], seen.shape)
    return {"absent": absent, "behind": present[..., None] & ~front,
            "outside": front & ~(in_field & in_image), "occluded": occ, "visible": seen & ~occ,
            "uv": uv, "depth": depth}


def _clusters(uv, radius, valid):
    """Connected components of touching discs, per batch row: uv (B, M, 2), radius (B, M), valid (B, M).

    Returns (B, M) int: each point's component id = its smallest member index (M for invalid points)."""
    Bn, M = valid.shape
    lab = np.where(valid, np.arange(M), M)
    if M < 2 or Bn == 0:
        return lab
    d = uv[:, :, None, :] - uv[:, None, :, :]
    d2 = np.einsum("bijk,bijk->bij", d, d)
    rs = radius[:, :, None] + radius[:, None, :]
    adj = (d2 < rs * rs) & valid[:, :, None] & valid[:, None, :]
    rows = np.flatnonzero(adj.sum((1, 2)) > valid.sum(1))  # batch rows with at least one touching pair
    if rows.size == 0:
        return lab
    sub_adj, sub = adj[rows], lab[rows]
    while True:  # min-label propagation; iterations ~ the longest chain, usually 1-2
        new = np.where(sub_adj, sub[:, None, :], M).min(-1)
        new = np.where(valid[rows], np.minimum(new, sub), M)
        if np.array_equal(new, sub):
            break
        sub = new
    lab[rows] = sub
    return lab


def simulate_capture(rig: CameraRig, marker_world, capsules=None, noise_px: float = 0.2,
                     dropout: float = 0.01, ghost_rate: float = 0.05, blob_radius_px: float | None = None,
                     labelled: bool = False, seed: int = 0, *, marker_names=None,
                     marker_diameter: float = MARKER_DIAMETER, min_blob_radius_px: float = MIN_BLOB_RADIUS_PX,
                     chunk_frames: int = 64):
    """Simulate the 2D detections of ``rig`` filming markers ``marker_world`` (F, M, 3) metres, NaN where
    absent; ``capsules`` from `body_capsules` (None: no occlusion). See the module docstring for the model.

    Returns (`Detections`, info). Rows are sorted by frame, camera, then y and x (raster order, so the row
    order says nothing about marker identity). ``labelled``: each detection's label is its marker (a merged
    blob gets the label of its biggest member, ties to the lowest index; ghosts -1); label names are
    ``marker_names`` or ``M00``, ``M01``, .... info: counts ``present``, ``behind``, ``outside``,
    ``occluded``, ``visible`` (marker-camera pairs per frame), ``merged`` (visible markers sharing a blob
    with another), ``blobs``, ``dropped`` (blobs), ``noise_outside`` (blobs pushed out of the image by
    noise), ``ghosts``, ``detections``; arrays ``visible_mask`` (F, M, C) bool, and per detection ``marker``
    (N,) (its label's marker, -1 ghost) and ``n_merged`` (N,) (markers in the blob, 0 ghost). Deterministic
    in ``seed``.
    """
    X = np.asarray(marker_world, np.float64)
    if X.ndim != 3 or X.shape[2] != 3:
        raise ValueError(f"marker positions must have shape (frames, markers, 3), not {X.shape}")
    F, M, _ = X.shape
    C = rig.n_cameras
    if not (0 <= dropout <= 1 and ghost_rate >= 0 and noise_px >= 0):
        raise ValueError("need 0 <= dropout <= 1, ghost_rate >= 0, noise_px >= 0")
    names = tuple(marker_names) if marker_names is not None else tuple(f"M{i:02d}" for i in range(M))
    if len(names) != M:
        raise ValueError(f"{len(names)} marker names for {M} markers")
    rng = np.random.default_rng(seed)
    noise = rng.standard_normal((F, C, M, 2)) * noise_px  # indexed by (frame, camera, blob's first marker)
    drop_u = rng.random((F, C, M))
    n_ghost = rng.poisson(ghost_rate, (F, C))
    ghost_uv = rng.random((int(n_ghost.sum()), 2))

    vis = marker_visibility(rig, X, capsules)
    visible = vis["visible"]  # (F, M, C)
    size_max = (rig.sizes - 1).astype(np.float64)  # (C, 2)
    fx = rig.K[:, 0, 0]
    if blob_radius_px is None:
        radius_all = blob_radii(vis["depth"], fx, marker_diameter, min_blob_radius_px)  # (F, M, C)
    else:
        radius_all = np.full((F, M, C), float(blob_radius_px))

    out_f, out_c, out_xy, out_m, out_n = [], [], [], [], []
    counts = dict(merged=0, blobs=0, dropped=0, noise_outside=0)
    for f0 in range(0, F, chunk_frames):  # chunks of frames bound the (F, C, M, M) pair arrays
        sl = slice(f0, min(F, f0 + chunk_frames))
        nf = sl.stop - sl.start
        nb = nf * C
        uv = vis["uv"][sl].transpose(0, 2, 1, 3).reshape(nb, M, 2)
        val = visible[sl].transpose(0, 2, 1).reshape(nb, M)
        rad = radius_all[sl].transpose(0, 2, 1).reshape(nb, M)
        lab = _clusters(uv, rad, val)
        w = np.where(val, rad * rad, 0.0)
        # cluster sums by scattering onto the cluster id (the smallest member index)
        flat = (np.arange(nb)[:, None] * (M + 1) + lab).reshape(-1)
        sw = np.bincount(flat, w.reshape(-1), nb * (M + 1)).reshape(nb, M + 1)
        swuv = np.stack([np.bincount(flat, (w * uv[..., k]).reshape(-1), nb * (M + 1)) for k in range(2)],
                        -1).reshape(nb, M + 1, 2)
        size = np.bincount(flat, val.reshape(-1).astype(np.float64), nb * (M + 1)).reshape(nb, M + 1)
        size = size.astype(np.int64)
        # biggest member of each cluster (ties: lowest index): sort members by (cluster, -w, index)
        order = np.lexsort((np.broadcast_to(np.arange(M), lab.shape), -w, lab), axis=-1)
        lab_sorted = np.take_along_axis(lab, order, -1)
        first = np.ones_like(lab_sorted, bool)
        first[:, 1:] = lab_sorted[:, 1:] != lab_sorted[:, :-1]
        biggest = np.full((nb, M + 1), -1, np.int64)
        bb, kk = np.nonzero(first)
        biggest[bb, lab_sorted[bb, kk]] = order[bb, kk]
        # one blob per cluster, at its id
        is_rep = val & (lab == np.arange(M))
        bi, mi = np.nonzero(is_rep)
        nmerged = size[bi, mi]
        xy = np.where((nmerged > 1)[:, None], swuv[bi, mi] / sw[bi, mi, None], uv[bi, mi])  # singles: exact
        fr = sl.start + bi // C
        cam = bi % C
        counts["merged"] += int(nmerged[nmerged > 1].sum())
        counts["blobs"] += bi.size
        keep = drop_u[fr, cam, mi] >= dropout
        counts["dropped"] += int((~keep).sum())
        xy = xy + noise[fr, cam, mi]
        inside = np.all((xy >= 0) & (xy <= size_max[cam]), axis=-1)
        counts["noise_outside"] += int((keep & ~inside).sum())
        keep &= inside
        out_f.append(fr[keep])
        out_c.append(cam[keep])
        out_xy.append(xy[keep])
        out_m.append(biggest[bi, mi][keep])
        out_n.append(nmerged[keep])
    gf, gc = np.nonzero(n_ghost)
    gf, gc = np.repeat(gf, n_ghost[gf, gc]), np.repeat(gc, n_ghost[gf, gc])
    out_f.append(gf)
    out_c.append(gc)
    out_xy.append(ghost_uv * size_max[gc])
    out_m.append(np.full(gf.size, -1, np.int64))
    out_n.append(np.zeros(gf.size, np.int64))
    frame, cam, xy = np.concatenate(out_f), np.concatenate(out_c), np.concatenate(out_xy)
    marker, n_merged = np.concatenate(out_m), np.concatenate(out_n)
    order = np.lexsort((xy[:, 0], xy[:, 1], cam, frame))
    frame, cam, xy, marker, n_merged = frame[order], cam[order], xy[order], marker[order], n_merged[order]
    label = marker if labelled else None
    det = Detections(frame, cam, xy, rig.names, label, names if labelled else ())
    info = {
        "present": int(np.isfinite(X).all(-1).sum()) * C,
        "behind": int(vis["behind"].sum()),
        "outside": int(vis["outside"].sum()),
        "occluded": int(vis["occluded"].sum()),
        "visible": int(visible.sum()),
        **counts,
        "ghosts": int(gf.size),
        "detections": len(det),
        "visible_mask": visible,
        "marker": marker,
        "n_merged": n_merged,
    }
    return det, info


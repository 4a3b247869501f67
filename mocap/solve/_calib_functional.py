"""Functional joint centres and axes from two tracked segment frames (SCoRE, Ehrig et al. 2006; SARA,
Ehrig et al. 2007), closed form.

A segment frame per frame is a rotation R (F, 3, 3) and an origin t (F, 3) (world = R local + t), e.g. the
Kabsch fit of a segment's markers. A joint centre is a point fixed in both the parent's and the child's
frame: ``R_p c_p + t_p = R_c c_c + t_c`` for every frame, linear in (c_p, c_c): stacked over frames,
``[R_p, -R_c] [c_p; c_c] = t_c - t_p`` (3F x 6), solved by least squares. For a hinge the system has a
one-dimensional null space: the axis, fixed in both frames (SARA); the centre is then only known up to a
point on the axis.
"""

from __future__ import annotations

import numpy as np

__all__ = ["score_centre", "sara_axis"]


def _system(rp, tp, rc, tc, weights):
    w = np.ones(rp.shape[0]) if weights is None else np.asarray(weights, dtype=np.float64)
    keep = w > 0
    sw = np.sqrt(w[keep])[:, None, None]
    a = np.concatenate([rp[keep], -rc[keep]], axis=2) * sw  # (F, 3, 6)
    b = (tc[keep] - tp[keep]) * sw[..., 0]
    return a.reshape(-1, 6), b.reshape(-1), int(keep.sum())


def score_centre(rp: np.ndarray, tp: np.ndarray, rc: np.ndarray, tc: np.ndarray, weights=None):
    """SCoRE: the point fixed in both frames. rp, rc (F, 3, 3), tp, tc (F, 3), weights (F,) (0 skips a
    frame). Returns (c_p (3,) in the parent frame, c_c (3,) in the child frame, rms (m): the distance
    between the two images of the centre over the frames, world position (F, 3) (the midpoint)),
    and the ratio of the smallest to the largest singular value of the system (near 0: a hinge or too
    little motion, the centre is not determined along one direction)."""
    a, b, n = _system(rp, tp, rc, tc, weights)
    if n < 2:
        raise ValueError("SCoRE needs at least two frames")
    sol, *_ = np.linalg.lstsq(a, b, rcond=None)
    s = np.linalg.svd(a, compute_uv=False)
    cp, cc = sol[:3], sol[3:]
    world_p = np.einsum("fij,j->fi", rp, cp) + tp
    world_c = np.einsum("fij,j->fi", rc, cc) + tc
    d = np.linalg.norm(world_p - world_c, axis=-1)
    w = np.ones(rp.shape[0]) if weights is None else np.asarray(weights, dtype=np.float64)
    rms = float(np.sqrt(np.sum(w * d * d) / np.sum(w)))
    return cp, cc, rms, 0.5 * (world_p + world_c), float(s[-1] / s[0])


def sara_axis(rp: np.ndarray, tp: np.ndarray, rc: np.ndarray, tc: np.ndarray, weights=None, prior=None):
    """SARA: the hinge axis fixed in both frames. Returns (axis_p (3,) unit, in the parent frame,
    axis_c (3,) unit in the child frame, point_p (3,): the point of the axis (parent frame) nearest
    ``prior`` (parent frame; default the least-squares minimum-norm solution), point_c (3,) its image in
    the child frame, rms (m) of the fit)."""
    a, b, n = _system(rp, tp, rc, tc, weights)
    if n < 2:
        raise ValueError("SARA needs at least two frames")
    _, s, vt = np.linalg.svd(a, full_matrices=False)
    null = vt[-1]  # (a_p, a_c): R_p a_p = R_c a_c for every frame
    ap, ac = null[:3], null[3:]
    scale = np.linalg.norm(ap)
    ap, ac = ap / scale, ac / scale
    # Minimum-norm least-squares centre (orthogonal to the null direction), then moved along the axis.
    keep = s > s[0] * 1e-12
    sol = vt[:-1][keep[:-1]].T @ ((vt[:-1][keep[:-1]] @ (a.T @ b)) / (s[:-1][keep[:-1]] ** 2))
    if prior is not None:
        t = float(np.dot(np.asarray(prior, dtype=np.float64) - sol[:3], ap))
        sol = sol + t * np.concatenate([ap, ac])
    res = a @ sol - b
    rms = float(np.sqrt(np.mean(np.sum(res.reshape(-1, 3) ** 2, axis=-1))))
    return ap, ac, sol[:3], sol[3:], rms

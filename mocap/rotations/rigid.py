"""Rigid and similarity fits of point sets (Kabsch, Umeyama), batched: the best rotation, translation and
optionally scale carrying one set of points onto another in the least-squares sense.

A fit minimises ``sum_k w_k |s R a_k + t - y_k|^2`` over proper rotations R (det +1: the reflection an
unconstrained fit can give for noisy or flat point sets is refused, as Kabsch and Umeyama do), the
translation t and, with ``scale=True``, the scale s > 0 (Umeyama 1991; else s = 1). It depends on the points
only through their weighted centroids and the cross-covariance ``S = sum_k w_k (a_k - a_mean) (y_k -
y_mean)^T`` (..., 3, 3), whose best rotation is ``V diag(1, 1, det(V U^T)) U^T`` for ``S = U diag(sv) V^T``.

Shapes: points (..., K, 3), the batch axes first (frames, gaps, ...), broadcast against each other (one
(K, 3) template fits every frame of (F, K, 3)); weights (..., K). Units are the inputs' (metres here).
numpy or jax arrays (also inside ``jax.jit`` / ``jax.vmap``; see ``mocap.rotations._backend``).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from mocap.rotations._backend import asarray, namespace

__all__ = ["RigidFit", "rigid_fit", "svd_rotation"]


class RigidFit(NamedTuple):
    """The fit ``y ~ scale R a + t`` (a jax pytree when the inputs are jax arrays).

    R (..., 3, 3) proper rotation; t (..., 3); scale (...,) (ones without ``scale=True``); rms (...,) the
    weighted root-mean-square residual ``sqrt(sum w |scale R a + t - y|^2 / sum w)``; src_mean, dst_mean
    (..., 3) the weighted centroids of a and y (``y - dst_mean ~ scale R (a - src_mean)``); weight (...,)
    the sum of the weights."""

    R: np.ndarray
    t: np.ndarray
    scale: np.ndarray
    rms: np.ndarray
    src_mean: np.ndarray
    dst_mean: np.ndarray
    weight: np.ndarray


def svd_rotation(S):
    """(..., 3, 3) proper rotation R maximising ``tr(R S)`` (so minimising ``sum w |R a - y|^2``) for the
    cross-covariances ``S = sum w a y^T`` (..., 3, 3), by SVD; the sign of the smallest singular direction
    is flipped where the unconstrained optimum is a reflection. S = 0 gives the identity."""
    xp = namespace(S)
    return _svd_rotation(asarray(S, xp), xp)


def _svd_rotation(S, xp, trace: bool = False):
    """The rotation of `svd_rotation`, with tr(R S) when ``trace``."""
    u, sv, vt = xp.linalg.svd(S)
    d = xp.sign(xp.linalg.det(xp.matmul(u, vt)))  # -1 where U V^T is a reflection: flip U's last column
    ud = xp.concatenate([u[..., :2], u[..., 2:] * d[..., None, None]], axis=-1)
    R = xp.matmul(ud, vt).swapaxes(-1, -2)
    return (R, sv[..., 0] + sv[..., 1] + d * sv[..., 2]) if trace else R


def rigid_fit(src, dst, weights=None, *, scale: bool = False, rotation=None) -> RigidFit:
    """Least-squares fit ``dst ~ s R src + t`` of src (..., K, 3) onto dst (..., K, 3) (broadcast).

    weights (..., K) >= 0 (None: all 1); a point of weight 0 is ignored (its coordinates must be finite).
    A batch element whose weights sum to 0 gets centroids 0, the rotation of S = 0 (the identity by SVD)
    and rms 0. Fewer than three points off a line leave the rotation about that line undetermined: R is
    then one member of the optimal set. ``scale=True`` (Umeyama) also fits s = tr(R S) / sum w |src -
    src_mean|^2 (1 where that is 0). ``rotation``: None for `svd_rotation`, or another function from the
    cross-covariances S (..., 3, 3) to their best proper rotations (the solve stage passes its numpy Horn /
    QCP `mocap.solve._segment_math.best_rotation`, ~10x faster than a batched SVD for many small fits).
    Returns a `RigidFit`."""
    xp = namespace(src, dst, weights)
    a, y = asarray(src, xp), asarray(dst, xp)
    if a.ndim < 2 or y.ndim < 2 or a.shape[-1] != 3 or y.shape[-1] != 3:
        raise ValueError(f"points must be (..., K, 3), not {tuple(a.shape)} and {tuple(y.shape)}")
    shape = a.shape
    if a.shape != y.shape:
        shape = np.broadcast_shapes(a.shape, y.shape)
        a, y = xp.broadcast_to(a, shape), xp.broadcast_to(y, shape)
    if weights is None:
        w = None
        wsum = xp.full(shape[:-2], float(shape[-2]), dtype=a.dtype)
        ws = wsum
        ca, cy = a.mean(axis=-2), y.mean(axis=-2)
    else:
        w = asarray(weights, xp)
        if w.shape != shape[:-1]:
            w = xp.broadcast_to(w, shape[:-1])
        wsum = w.sum(axis=-1)
        ws = xp.where(wsum > 0, wsum, 1.0)
        ca = xp.einsum("...k,...ki->...i", w, a) / ws[..., None]
        cy = xp.einsum("...k,...ki->...i", w, y) / ws[..., None]
    a0 = a - ca[..., None, :]
    y0 = y - cy[..., None, :]
    aw = a0 if w is None else a0 * w[..., None]
    S = xp.matmul(aw.swapaxes(-1, -2), y0)  # sum w a y^T (..., 3, 3)
    if rotation is None and scale:
        R, fit_sum = _svd_rotation(S, xp, trace=True)
    else:
        R = _svd_rotation(S, xp) if rotation is None else rotation(S)
        fit_sum = xp.sum(R * S.swapaxes(-1, -2), axis=(-1, -2)) if scale else None  # tr(R S)
    fitted = xp.matmul(a0, R.swapaxes(-1, -2))  # R (a - a_mean)
    # R a_mean (einsum with weights: the solve's results stay those of its former own fit, to the bit)
    Rc = xp.matmul(R, ca[..., None])[..., 0] if w is None else xp.einsum("...ij,...j->...i", R, ca)
    if scale:
        var = (aw * a0).sum(axis=(-1, -2))
        s = xp.where(var > 0, fit_sum / xp.where(var > 0, var, 1.0), 1.0)
        fitted, Rc = s[..., None, None] * fitted, s[..., None] * Rc
    else:
        s = xp.ones(shape[:-2], dtype=a.dtype)
    res = y0 - fitted
    r2 = (res * res).sum(axis=-1)
    if w is not None:
        r2 = r2 * w
    rms = xp.sqrt(r2.sum(axis=-1) / ws)
    return RigidFit(R, cy - Rc, s, rms, ca, cy, wsum)

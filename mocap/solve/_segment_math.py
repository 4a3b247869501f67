"""Batched closed-form rotation fits used by the initial solution and the subject calibration.

All functions work on many problems at once (a leading batch axis, usually frames) with element-wise
numpy only: a batched ``np.linalg.svd`` / ``eigh`` of 10,000 3x3 matrices costs ~20 ms, this costs ~2 ms.

A fit is described by its cross-covariance ``S = sum_i w_i a_i y_i^T`` (..., 3, 3) of vectors ``a_i`` to
be rotated onto targets ``y_i``; the best rotation maximises ``sum_i w_i y_i . R a_i``, i.e. minimises
``sum_i w_i |R a_i - y_i|^2``. A prior towards a rotation R0 adds ``lam * R0^T``-type terms to S (for R0 = I:
``lam * I``).
"""

from __future__ import annotations

import numpy as np

from mocap.rotations.rigid import rigid_fit

__all__ = ["best_rotation", "best_axis_angle", "axis_rotation", "quat_to_mat", "mat_to_quat", "kabsch"]


def quat_to_mat(q: np.ndarray) -> np.ndarray:
    """(..., 4) wxyz (need not be unit: normalised here) -> (..., 3, 3) rotation matrices."""
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    w, x, y, z = np.moveaxis(q, -1, 0)
    out = np.empty(q.shape[:-1] + (3, 3))
    out[..., 0, 0] = 1 - 2 * (y * y + z * z)
    out[..., 0, 1] = 2 * (x * y - w * z)
    out[..., 0, 2] = 2 * (x * z + w * y)
    out[..., 1, 0] = 2 * (x * y + w * z)
    out[..., 1, 1] = 1 - 2 * (x * x + z * z)
    out[..., 1, 2] = 2 * (y * z - w * x)
    out[..., 2, 0] = 2 * (x * z - w * y)
    out[..., 2, 1] = 2 * (y * z + w * x)
    out[..., 2, 2] = 1 - 2 * (x * x + y * y)
    return out


def mat_to_quat(m: np.ndarray) -> np.ndarray:
    """(..., 3, 3) rotation matrices -> (..., 4) unit quaternions wxyz, w >= 0."""
    from mocap.rotations import quat_canonical, quat_from_matrix

    return quat_canonical(quat_from_matrix(m))


def _det3(a, b, c, d, e, f, g, h, i):
    return a * (e * i - f * h) - b * (d * i - f * g) + c * (d * h - e * g)


def best_rotation(S: np.ndarray, iterations: int = 50) -> np.ndarray:
    """(..., 3, 3) rotation R minimising ``sum w |R a - y|^2`` given ``S = sum w a y^T`` (Horn's quaternion
    method; the largest eigenvalue of Horn's 4x4 matrix by Newton's method on its characteristic polynomial
    from an upper bound (monotone convergence, as in Theobald's QCP), the eigenvector from the adjugate).
    Degenerate S (fewer than two independent directions) gives an arbitrary member of the optimal set:
    add a prior term to S to pick one."""
    S = np.asarray(S, dtype=np.float64)
    lead = S.shape[:-2]
    c = np.ascontiguousarray(S.reshape(-1, 9).T)  # (9, N): component-major, contiguous
    sxx, sxy, sxz, syx, syy, syz, szx, szy, szz = c
    n = np.empty((4, 4, c.shape[1]))
    n[0, 0] = sxx + syy + szz
    n[0, 1] = n[1, 0] = syz - szy
    n[0, 2] = n[2, 0] = szx - sxz
    n[0, 3] = n[3, 0] = sxy - syx
    n[1, 1] = sxx - syy - szz
    n[1, 2] = n[2, 1] = sxy + syx
    n[1, 3] = n[3, 1] = szx + sxz
    n[2, 2] = -sxx + syy - szz
    n[2, 3] = n[3, 2] = syz + szy
    n[3, 3] = -sxx - syy + szz
    # det(lam I - N) = lam^4 + e2 lam^2 - e3 lam + e4 (N is traceless).
    fro2 = np.einsum("kn,kn->n", c, c)
    e2 = -2.0 * fro2
    e3 = 8.0 * _det3(sxx, sxy, sxz, syx, syy, syz, szx, szy, szz)
    e4 = _det4(n)
    lam = np.sqrt(3.0 * fro2)  # >= sigma1 + sigma2 + sigma3 >= the largest eigenvalue
    tol = 1e-14 * lam + 1e-300
    active = np.arange(lam.size)
    for _ in range(iterations):
        la = lam[active]
        lam2 = la * la
        p = (lam2 + e2[active]) * lam2 - e3[active] * la + e4[active]
        dp = 4.0 * lam2 * la + 2.0 * e2[active] * la - e3[active]
        step = np.where(dp > 0, p / np.where(dp > 0, dp, 1.0), 0.0)
        lam[active] = la - step
        active = active[np.abs(step) > tol[active]]
        if not active.size:
            break
    for k in range(4):
        n[k, k] -= lam
    adj = _adjugate_rows(n)  # (4, 4, N): each row is proportional to the eigenvector
    norms = np.einsum("ijn,ijn->in", adj, adj)
    best = np.argmax(norms, axis=0)
    q = adj[best, :, np.arange(best.size)]  # (N, 4)
    qn = np.linalg.norm(q, axis=-1, keepdims=True)
    q = np.where(qn > 0, q / np.where(qn > 0, qn, 1.0), np.array([1.0, 0.0, 0.0, 0.0]))
    return quat_to_mat(q).reshape(lead + (3, 3))


def _det4(m):
    a = m  # (4, 4, ...)
    s0 = a[0][0] * a[1][1] - a[1][0] * a[0][1]
    s1 = a[0][0] * a[1][2] - a[1][0] * a[0][2]
    s2 = a[0][0] * a[1][3] - a[1][0] * a[0][3]
    s3 = a[0][1] * a[1][2] - a[1][1] * a[0][2]
    s4 = a[0][1] * a[1][3] - a[1][1] * a[0][3]
    s5 = a[0][2] * a[1][3] - a[1][2] * a[0][3]
    c5 = a[2][2] * a[3][3] - a[3][2] * a[2][3]
    c4 = a[2][1] * a[3][3] - a[3][1] * a[2][3]
    c3 = a[2][1] * a[3][2] - a[3][1] * a[2][2]
    c2 = a[2][0] * a[3][3] - a[3][0] * a[2][3]
    c1 = a[2][0] * a[3][2] - a[3][0] * a[2][2]
    c0 = a[2][0] * a[3][1] - a[3][0] * a[2][1]
    return s0 * c5 - s1 * c4 + s2 * c3 + s3 * c2 - s4 * c1 + s5 * c0


def _adjugate_rows(m):
    """Rows of the adjugate of the symmetric (4, 4, ...) ``m`` (for a rank-3 matrix each nonzero row is
    its null vector)."""
    out = np.empty_like(m)
    idx = range(4)
    for i in idx:
        rows = [r for r in idx if r != i]
        for j in idx:
            cols = [c for c in idx if c != j]
            e = [m[r, c] for r in rows for c in cols]
            out[j, i] = (-1.0) ** (i + j) * _det3(*e)
    return out


def axis_rotation(axis: np.ndarray, angle: np.ndarray) -> np.ndarray:
    """(..., 3, 3) rotation by ``angle`` (...) radians about the unit ``axis`` (..., 3) (Rodrigues)."""
    axis = np.asarray(axis, dtype=np.float64)
    c, s = np.cos(angle)[..., None, None], np.sin(angle)[..., None, None]
    x, y, z = np.moveaxis(axis, -1, 0)
    k = np.zeros(axis.shape[:-1] + (3, 3))
    k[..., 0, 1], k[..., 0, 2], k[..., 1, 2] = -z, y, -x
    k[..., 1, 0], k[..., 2, 0], k[..., 2, 1] = z, -y, x
    uu = axis[..., :, None] * axis[..., None, :]
    return c * np.eye(3) + s * k + (1 - c) * uu


def best_axis_angle(S: np.ndarray, axis: np.ndarray) -> np.ndarray:
    """(...,) angle (rad) of the rotation about the unit ``axis`` (..., 3) minimising ``sum w |R a - y|^2``
    given ``S = sum w a y^T``: the objective is A cos + B sin + const, so the angle is atan2(B, A)."""
    tr = S[..., 0, 0] + S[..., 1, 1] + S[..., 2, 2]
    usu = np.einsum("...i,...ij,...j->...", axis, S, axis)
    cross = np.stack([S[..., 1, 2] - S[..., 2, 1], S[..., 2, 0] - S[..., 0, 2], S[..., 0, 1] - S[..., 1, 0]],
                     axis=-1)  # sum w a x y
    a = tr - usu
    b = np.sum(axis * cross, axis=-1)
    return np.arctan2(b, a)


def kabsch(local: np.ndarray, world: np.ndarray, weights: np.ndarray):
    """Weighted rigid fit world ~ R local + t, batched: local (..., K, 3) or (K, 3), world (..., K, 3),
    weights (..., K) (0 for a missing point; world may be anything finite there).
    Returns R (..., 3, 3), t (..., 3), and the weight sum (...,).

    `mocap.rotations.rigid.rigid_fit` with `best_rotation` (Horn) as its rotation: ~10x faster than its
    default batched SVD for many small fits; the rotation of degenerate fits (fewer than three markers
    off a line) is the one `best_rotation` picks, which the initial solution's results depend on. numpy
    only, like `best_rotation` (its Newton loop stops when every fit has converged, which jax.jit cannot
    trace): the initial solution runs before the JAX IK, never under jit; for jax arrays call `rigid_fit`
    with its default SVD."""
    fit = rigid_fit(local, world, weights, rotation=best_rotation)
    return fit.R, fit.t, fit.weight

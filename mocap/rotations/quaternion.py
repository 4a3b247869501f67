"""Unit quaternions: products, inverses, rotation of vectors, conversion to and from matrices.

Conventions:

- a quaternion is the last axis of an array of shape (..., 4), **scalar first**: (w, x, y, z);
- products are Hamilton products; ``quat_mul(a, b)`` applies ``b`` first, then ``a``;
- rotations are active: ``v' = q v q*``; ``quat_to_matrix(q) @ v == quat_apply(q, v)``;
- matrices have shape (..., 3, 3) and act on column vectors;
- angles are in radians.

Every function broadcasts over leading dimensions and accepts numpy or jax arrays (also inside
``jax.jit`` / ``jax.vmap`` / ``jax.grad``); see ``mocap.rotations._backend``.
"""

from __future__ import annotations

import numpy as np

from mocap.rotations._backend import asarray, namespace, safe_norm

__all__ = [
    "quat_identity",
    "quat_mul",
    "quat_conj",
    "quat_inv",
    "quat_normalize",
    "quat_apply",
    "quat_to_matrix",
    "quat_from_matrix",
    "quat_from_xyzw",
    "quat_to_xyzw",
    "quat_canonical",
    "quat_angle",
    "quat_from_axis_angle",
]


def quat_identity(shape=()):
    """Identity quaternions (1, 0, 0, 0) of shape ``(*shape, 4)`` (numpy float64)."""
    if isinstance(shape, (int, np.integer)):
        shape = (int(shape),)
    shape = tuple(shape)
    one = np.ones(shape + (1,), dtype=np.float64)
    return np.concatenate([one, np.zeros(shape + (3,), dtype=np.float64)], axis=-1)


def _cross(a, b, xp):
    """Cross product of (..., 3) arrays with broadcasting."""
    ax, ay, az = a[..., 0], a[..., 1], a[..., 2]
    bx, by, bz = b[..., 0], b[..., 1], b[..., 2]
    return xp.stack([ay * bz - az * by, az * bx - ax * bz, ax * by - ay * bx], axis=-1)


def _mul(a, b, xp):
    aw, ax, ay, az = a[..., 0], a[..., 1], a[..., 2], a[..., 3]
    bw, bx, by, bz = b[..., 0], b[..., 1], b[..., 2], b[..., 3]
    return xp.stack(
        [
            aw * bw - ax * bx - ay * by - az * bz,
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
        ],
        axis=-1,
    )


def _conj(q, xp):
    return xp.concatenate([q[..., :1], -q[..., 1:]], axis=-1)


def quat_mul(a, b):
    """Hamilton product ``a * b`` of (..., 4) quaternions (broadcast): rotation ``b`` then ``a``."""
    xp = namespace(a, b)
    return _mul(asarray(a, xp), asarray(b, xp), xp)


def quat_conj(q):
    """Conjugate (w, -x, -y, -z) of (..., 4) quaternions; the inverse rotation for unit quaternions."""
    xp = namespace(q)
    return _conj(asarray(q, xp), xp)


def quat_inv(q):
    """Inverse ``conj(q) / |q|^2`` of (..., 4) quaternions (any non-zero norm)."""
    xp = namespace(q)
    q = asarray(q, xp)
    return _conj(q, xp) / xp.sum(q * q, axis=-1, keepdims=True)


def _normalize(q, xp):
    n = safe_norm(q, xp, keepdims=True)
    ok = n > 0
    ident = xp.asarray([1.0, 0.0, 0.0, 0.0], dtype=q.dtype)
    return xp.where(ok, q / xp.where(ok, n, 1.0), ident)


def quat_normalize(q):
    """(..., 4) quaternions scaled to unit norm; a zero quaternion becomes the identity."""
    xp = namespace(q)
    return _normalize(asarray(q, xp), xp)


def _apply(q, v, xp):
    w = q[..., :1]
    u = q[..., 1:]
    t = 2.0 * _cross(u, v, xp)
    return v + w * t + _cross(u, t, xp)


def quat_apply(q, v):
    """Rotate (..., 3) vectors ``v`` by unit quaternions ``q`` (..., 4), broadcast: ``q v q*``."""
    xp = namespace(q, v)
    return _apply(asarray(q, xp), asarray(v, xp), xp)


def _to_matrix(q, xp):
    w, x, y, z = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    n2 = w * w + x * x + y * y + z * z
    s = 2.0 / xp.where(n2 > 0, n2, 1.0)  # non-unit quaternions act as their normalisation
    xx, yy, zz = s * x * x, s * y * y, s * z * z
    xy, xz, yz = s * x * y, s * x * z, s * y * z
    wx, wy, wz = s * w * x, s * w * y, s * w * z
    rows = [
        xp.stack([1.0 - yy - zz, xy - wz, xz + wy], axis=-1),
        xp.stack([xy + wz, 1.0 - xx - zz, yz - wx], axis=-1),
        xp.stack([xz - wy, yz + wx, 1.0 - xx - yy], axis=-1),
    ]
    return xp.stack(rows, axis=-2)


def quat_to_matrix(q):
    """(..., 3, 3) rotation matrices of (..., 4) quaternions (non-unit ones are normalised first)."""
    xp = namespace(q)
    return _to_matrix(asarray(q, xp), xp)


def _from_matrix(m, xp):
    m00, m01, m02 = m[..., 0, 0], m[..., 0, 1], m[..., 0, 2]
    m10, m11, m12 = m[..., 1, 0], m[..., 1, 1], m[..., 1, 2]
    m20, m21, m22 = m[..., 2, 0], m[..., 2, 1], m[..., 2, 2]
    tr = m00 + m11 + m22
    # Shepperd: four proportional candidates, each 4 * q_k * q; use the one with the largest q_k.
    cw = xp.stack([1.0 + tr, m21 - m12, m02 - m20, m10 - m01], axis=-1)
    cx = xp.stack([m21 - m12, 1.0 + m00 - m11 - m22, m01 + m10, m02 + m20], axis=-1)
    cy = xp.stack([m02 - m20, m01 + m10, 1.0 - m00 + m11 - m22, m12 + m21], axis=-1)
    cz = xp.stack([m10 - m01, m02 + m20, m12 + m21, 1.0 - m00 - m11 + m22], axis=-1)
    best_xyz = xp.maximum(xp.maximum(m00, m11), m22)
    use_w = tr >= best_xyz
    use_x = ~use_w & (m00 >= m11) & (m00 >= m22)
    use_y = ~use_w & ~use_x & (m11 >= m22)
    q = xp.where(use_w[..., None], cw, xp.where(use_x[..., None], cx, xp.where(use_y[..., None], cy, cz)))
    # The chosen candidate has norm 4 |q_k| >= 1 for a rotation matrix, so the division is safe.
    q = q / xp.sqrt(xp.sum(q * q, axis=-1, keepdims=True))
    return xp.where(q[..., :1] < 0, -q, q)


def quat_from_matrix(m):
    """Unit quaternions (..., 4) with w >= 0 of rotation matrices (..., 3, 3).

    Shepperd's method (robust for every rotation, 180 degrees included): of the trace and the three
    diagonal entries, the largest selects which quaternion component is computed first.
    """
    xp = namespace(m)
    return _from_matrix(asarray(m, xp), xp)


def quat_from_xyzw(q):
    """(w, x, y, z) quaternions from scalar-last (x, y, z, w) ones (scipy's order), shape (..., 4)."""
    xp = namespace(q)
    q = asarray(q, xp)
    return xp.concatenate([q[..., 3:], q[..., :3]], axis=-1)


def quat_to_xyzw(q):
    """Scalar-last (x, y, z, w) quaternions (scipy's order) from (w, x, y, z) ones, shape (..., 4)."""
    xp = namespace(q)
    q = asarray(q, xp)
    return xp.concatenate([q[..., 1:], q[..., :1]], axis=-1)


def _canonical(q, xp):
    w, x, y, z = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    flip = (w < 0) | ((w == 0) & ((x < 0) | ((x == 0) & ((y < 0) | ((y == 0) & (z < 0))))))
    return xp.where(flip[..., None], -q, q)


def quat_canonical(q):
    """The representative with w >= 0 of each (..., 4) quaternion (q and -q are the same rotation).

    Ties at w == 0 are broken by the first non-zero of x, y, z being positive.
    """
    xp = namespace(q)
    return _canonical(asarray(q, xp), xp)


def _angle(q, xp):
    return 2.0 * xp.arctan2(safe_norm(q[..., 1:], xp), xp.abs(q[..., 0]))


def quat_angle(a, b=None):
    """Rotation angle in [0, pi] of ``a``, or of ``a^-1 b`` (the angle between ``a`` and ``b``).

    Shapes (..., 4) -> (...); computed as ``2 atan2(|v|, |w|)``, accurate for tiny angles.
    """
    if b is None:
        xp = namespace(a)
        return _angle(asarray(a, xp), xp)
    xp = namespace(a, b)
    return _angle(_mul(_conj(asarray(a, xp), xp), asarray(b, xp), xp), xp)


def quat_from_axis_angle(axis, angle, degrees=False):
    """Unit quaternions (..., 4) rotating by ``angle`` (...) about ``axis`` (..., 3), broadcast.

    The axis need not be unit; a zero axis gives the identity.
    """
    xp = namespace(axis, angle)
    axis = asarray(axis, xp)
    angle = asarray(angle, xp)
    if degrees:
        angle = angle * (np.pi / 180.0)
    n = safe_norm(axis, xp, keepdims=True)
    ok = n > 0
    unit = xp.where(ok, axis / xp.where(ok, n, 1.0), 0.0)
    half = 0.5 * angle[..., None]
    w = xp.where(ok, xp.cos(half), 1.0)
    return xp.concatenate([w, xp.sin(half) * unit], axis=-1)

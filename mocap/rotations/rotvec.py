"""Rotation vectors (axis * angle, radians, shape (..., 3)): the exponential and logarithm maps.

``quat_from_rotvec`` (alias ``quat_exp``) maps a rotation vector r to the unit quaternion
(cos(|r|/2), sin(|r|/2) r/|r|); ``quat_to_rotvec`` (alias ``quat_log``) is its inverse on the
shortest representative (angle in [0, pi]). Both use Taylor series near the identity so values and
``jax.grad`` stay finite and accurate there. Quaternions are (w, x, y, z), shape (..., 4).
"""

from __future__ import annotations

from mocap.rotations._backend import asarray, namespace, safe_norm
from mocap.rotations.quaternion import _canonical

__all__ = ["quat_from_rotvec", "quat_to_rotvec", "quat_exp", "quat_log", "quat_to_axis_angle"]

# Below this angle (radians) the series are used; their truncation error is < 1e-20 relative there.
_SMALL = 1e-3


def _from_rotvec(r, xp):
    t2 = xp.sum(r * r, axis=-1, keepdims=True)
    small = t2 < _SMALL * _SMALL
    t2_big = xp.where(small, 1.0, t2)
    theta = xp.sqrt(t2_big)
    half = 0.5 * theta
    # w = cos(theta/2), k = sin(theta/2)/theta
    w = xp.where(small, 1.0 - t2 / 8.0 + t2 * t2 / 384.0, xp.cos(half))
    k = xp.where(small, 0.5 - t2 / 48.0 + t2 * t2 / 3840.0, xp.sin(half) / theta)
    return xp.concatenate([w, k * r], axis=-1)


def quat_from_rotvec(r):
    """Unit quaternions (..., 4) of rotation vectors (..., 3) (the exponential map)."""
    xp = namespace(r)
    return _from_rotvec(asarray(r, xp), xp)


def _to_rotvec(q, xp):
    q = _canonical(q, xp)  # shortest representative: w >= 0 (ties at w == 0 broken as scipy does)
    w = q[..., :1]
    v = q[..., 1:]
    s2 = xp.sum(v * v, axis=-1, keepdims=True)
    small = s2 < (_SMALL * _SMALL) * (w * w)  # |v| / w < 1e-3, so the angle is < 2e-3
    ok_small = small & (w > 0)
    w_small = xp.where(ok_small, w, 1.0)
    x = s2 / (w_small * w_small)  # tan^2(angle / 2)
    # 2 atan(s / w) / s = (2 / w) (1 - x/3 + x^2/5 - ...)
    f_small = (2.0 / w_small) * (1.0 - x / 3.0 + x * x / 5.0)
    s_big = xp.sqrt(xp.where(small, 1.0, s2))
    f_big = 2.0 * xp.arctan2(s_big, w) / s_big
    return xp.where(small, f_small, f_big) * v


def quat_to_rotvec(q):
    """Rotation vectors (..., 3) of (..., 4) quaternions (the logarithm map), angle in [0, pi].

    q and -q give the same (shortest) rotation vector; non-unit quaternions act as their normalisation.
    """
    xp = namespace(q)
    return _to_rotvec(asarray(q, xp), xp)


quat_exp = quat_from_rotvec
quat_log = quat_to_rotvec


def quat_to_axis_angle(q):
    """``(axis, angle)``: unit axes (..., 3) and angles (...) in [0, pi] of (..., 4) quaternions.

    The identity (and any angle-zero rotation) gets the axis (1, 0, 0).
    """
    xp = namespace(q)
    q = _canonical(asarray(q, xp), xp)
    w = q[..., :1]
    v = q[..., 1:]
    s = safe_norm(v, xp, keepdims=True)
    ok = s > 0
    ex = xp.asarray([1.0, 0.0, 0.0], dtype=q.dtype)
    axis = xp.where(ok, v / xp.where(ok, s, 1.0), ex)
    angle = 2.0 * xp.arctan2(s[..., 0], xp.abs(w[..., 0]))
    return axis, angle

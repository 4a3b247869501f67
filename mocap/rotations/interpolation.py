"""Spherical linear interpolation of unit quaternions (w, x, y, z), shape (..., 4).

``quat_slerp(q0, q1, t) = q0 * exp(t * log(q0^-1 q1))`` along the shortest arc: constant angular
speed, exact endpoints (up to sign), and stable for tiny angles because the log/exp maps use series
there (see ``mocap.rotations.rotvec``).
"""

from __future__ import annotations

from mocap.rotations._backend import asarray, namespace
from mocap.rotations.quaternion import _conj, _mul, _normalize
from mocap.rotations.rotvec import _from_rotvec, _to_rotvec

__all__ = ["quat_slerp"]


def quat_slerp(q0, q1, t):
    """Slerp from ``q0`` (t = 0) to ``q1`` (t = 1) along the shortest arc.

    q0, q1: (..., 4), broadcast together; t: (...) broadcast against their leading shape (a scalar or
    e.g. shape (n,) with scalar quaternions). Returns (..., 4) unit quaternions; t outside [0, 1]
    extrapolates. Inputs are normalised first.
    """
    xp = namespace(q0, q1, t)
    q0 = _normalize(asarray(q0, xp), xp)
    q1 = _normalize(asarray(q1, xp), xp)
    t = asarray(t, xp)
    delta = _mul(_conj(q0, xp), q1, xp)  # q0^-1 q1; its log is the shortest arc (q1 flipped if dot < 0)
    r = _to_rotvec(delta, xp)
    return _mul(q0, _from_rotvec(t[..., None] * r, xp), xp)

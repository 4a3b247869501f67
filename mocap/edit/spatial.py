"""Moving a whole take in space: rotate, translate, scale (mirror is in ``mocap.edit.mirroring``).

Axes, points and offsets are in the motion's frame (the library's: metres, Z-up; ``mocap info`` shows the
extent there). A pivot is ``"origin"`` (default), ``"root"`` (the reference joint at the first frame, on the
ground: see ``mocap.edit.rigid``) or a point (3,). The take moves as a rigid whole (``apply_rigid``): joint
angles do not change.
"""

from __future__ import annotations

import numpy as np

from mocap.edit.rigid import apply_rigid, ground_pose, up_axis
from mocap.edit.signals import check_positive
from mocap.errors import UsageError
from mocap.motion import Motion, scale_lengths
from mocap.rotations import quat_apply, quat_from_axis_angle, quat_identity

__all__ = ["pivot_point", "rotate", "translate", "scale"]


def pivot_point(motion: Motion, pivot=None) -> np.ndarray:
    """(3,) point of a pivot given as None / "origin", "root" or three numbers."""
    if pivot is None or (isinstance(pivot, str) and pivot == "origin"):
        return np.zeros(3)
    if isinstance(pivot, str) and pivot == "root":
        return ground_pose(motion, 0)[0]
    return _vector(pivot, "--pivot", "origin, root or three numbers x,y,z (metres)")


def _vector(v, option: str, allowed: str = "three numbers x,y,z") -> np.ndarray:
    try:
        a = np.asarray(v, dtype=np.float64)
    except (TypeError, ValueError):
        a = np.full(1, np.nan)
    if a.shape != (3,) or not np.all(np.isfinite(a)):
        raise UsageError(f"{option} must be {allowed}, not {v!r}")
    return a


def rotate(motion: Motion, angle: float, axis=None, pivot=None) -> Motion:
    """Turned by ``angle`` degrees (right-handed) about ``axis`` (3,) (default: the up axis) through
    ``pivot``."""
    try:
        angle = float(angle)
    except (TypeError, ValueError):
        angle = float("nan")
    if not np.isfinite(angle):
        raise UsageError(f"--angle must be a number of degrees, got {angle!r}")
    if axis is None:
        axis = np.zeros(3)
        axis[up_axis(motion)] = 1.0
    axis = _vector(axis, "--axis")
    if not np.any(axis):
        raise UsageError("--axis must not be zero: give x, y, z, up or three numbers ax,ay,az")
    c = pivot_point(motion, pivot)
    q = quat_from_axis_angle(axis, angle, degrees=True)
    return apply_rigid(motion, q, c - quat_apply(q, c))


def translate(motion: Motion, offset) -> Motion:
    """Moved by ``offset`` (3,) in the motion's units and axes."""
    return apply_rigid(motion, quat_identity(), _vector(offset, "--offset"))


def scale(motion: Motion, factor: float, pivot=None) -> Motion:
    """Every length (bone offsets, end sites, position channels) times ``factor`` (> 0), about ``pivot``
    (default: the origin): the pivot stays where it is."""
    factor = check_positive(factor, "--factor", "a positive number (2 doubles every length)")
    c = pivot_point(motion, pivot)
    out = scale_lengths(motion, factor)
    return apply_rigid(out, quat_identity(), (1.0 - factor) * c) if np.any(c) else out

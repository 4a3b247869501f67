"""Sampling a motion between its frames: rotations by slerp or by a cubic, positions by a cubic.

- ``slerp``: between the two neighbouring frames, along the shortest arc, constant angular speed.
- ``cubic``: the interpolating cubic B-spline (C2) of the hemisphere-continuous quaternion components,
  renormalised; positions always use the same spline. Both pass exactly through the frames; past the ends a
  point reflection continues linear trends (no bending towards the last value).
"""

from __future__ import annotations

import numpy as np

from mocap.edit import _kernels as K
from mocap.errors import UsageError
from mocap.motion import Motion

__all__ = ["METHODS", "sample", "sample_rotations", "sample_positions"]

METHODS = ("cubic", "slerp")


def check_method(method: str) -> str:
    if method not in METHODS:
        raise UsageError(f"--method must be one of {', '.join(METHODS)}, not {method!r}")
    return method


def sample_rotations(rot: np.ndarray, src: np.ndarray, method: str = "cubic") -> np.ndarray:
    """(K, J, 4) unit quaternions at fractional frames ``src`` (K,) of rotations (F, J, 4)."""
    check_method(method)
    f, j = rot.shape[:2]
    src = np.clip(np.asarray(src, dtype=np.float64), 0.0, max(f - 1, 0))
    if f == 1:
        return np.repeat(rot, src.size, axis=0)
    out = np.empty((src.size, j, 4))
    i = np.minimum(np.floor(src).astype(np.intp), f - 2)
    u = src - i
    for js in K.joint_chunks(j, max(f, src.size)):
        x = K.continuous(K.to_component_major(rot, js))
        if method == "slerp":
            y = K.slerp(x[..., i], x[..., i + 1], u)
        else:
            coef, pad = K.bspline_coefficients(x)
            y = K.normalize(K.bspline_sample(coef, pad, src))
        out[:, js] = y.transpose(2, 1, 0)
    return out


def sample_positions(pos: np.ndarray, src: np.ndarray) -> np.ndarray:
    """(K, P, 3) positions at fractional frames ``src`` (K,) of positions (F, P, 3), by the cubic spline."""
    f, p = pos.shape[:2]
    src = np.clip(np.asarray(src, dtype=np.float64), 0.0, max(f - 1, 0))
    if f == 1 or p == 0:
        return np.repeat(pos[:1], src.size, axis=0) if f else np.zeros((src.size, p, 3))
    x = np.ascontiguousarray(pos.reshape(f, p * 3).T)
    coef, pad = K.bspline_coefficients(x)
    return np.ascontiguousarray(K.bspline_sample(coef, pad, src).T).reshape(src.size, p, 3)


def sample(motion: Motion, src, frame_time: float | None = None, method: str = "cubic") -> Motion:
    """The motion sampled at fractional source frames ``src`` (K,), as a K-frame motion with ``frame_time``
    (default: the motion's)."""
    src = np.asarray(src, dtype=np.float64)
    return Motion(motion.skeleton, sample_rotations(motion.rotations, src, method),
                  sample_positions(motion.positions, src),
                  motion.frame_time if frame_time is None else frame_time)

"""Continuity over time of quaternion and Euler-angle sequences (no Python loop over frames).

Frames run along ``axis`` (any axis but the last one; negative values count from the end of the full
shape, so ``axis=-2`` is the last leading axis). Quaternions are (w, x, y, z), shape (..., 4); Euler
triples have shape (..., 3) in the order of the sequence letters (see ``mocap.rotations.euler``), in
radians unless ``degrees=True``.

- ``quat_continuous``: flip signs so consecutive quaternions have non-negative dot products.
- ``euler_continuous``: of the equivalent triples of each frame, the one closest to the previous
  frame, so a 720-degree spin comes out as a smooth ramp up to 720 degrees.
"""

from __future__ import annotations

import numpy as np

from mocap.rotations._backend import asarray, cummax, namespace, wrap_angle
from mocap.rotations.euler import GIMBAL_EPS, _elementary, _from_euler, parse_seq, quat_to_euler
from mocap.rotations.quaternion import _conj, _mul

__all__ = ["quat_continuous", "euler_continuous", "quat_to_euler_continuous"]


def _frames_axis(ndim, axis):
    ax = axis + ndim if axis < 0 else axis
    if not 0 <= ax < ndim - 1:
        raise ValueError(
            f"frames axis {axis} is invalid for an array of {ndim} dimensions: it must be one of the "
            "leading axes, not the last (component) axis"
        )
    return ax


def quat_continuous(q, axis=0):
    """Quaternions (..., 4) with signs flipped so that consecutive frames along ``axis`` have
    non-negative dot products (same rotations; the first frame is kept)."""
    xp = namespace(q)
    q = asarray(q, xp)
    ax = _frames_axis(q.ndim, axis)
    x = xp.moveaxis(q, ax, 0)
    n = x.shape[0]
    if n < 2:
        return q
    dots = xp.sum(x[1:] * x[:-1], axis=-1)
    flips = xp.cumsum((dots < 0).astype(np.int32), axis=0) % 2
    flips = xp.concatenate([xp.zeros_like(flips[:1]), flips], axis=0)
    sign = (1 - 2 * flips).astype(x.dtype)
    return xp.moveaxis(x * sign[..., None], 0, ax)


def _fill_gimbal(a, b, c, axes, intrinsic, proper, to_rad, xp):
    """Step 1 of ``euler_continuous``: at gimbal frames take the third angle of the last regular frame
    (the first regular one for leading gimbal frames) and solve the first angle from the rotation."""
    b_rad = b * to_rad
    if proper:
        gimbal = xp.abs(xp.sin(b_rad)) <= GIMBAL_EPS
    else:
        gimbal = xp.abs(xp.cos(b_rad)) <= GIMBAL_EPS
    n = a.shape[0]
    idx = xp.broadcast_to(xp.arange(n).reshape((n,) + (1,) * (a.ndim - 1)), a.shape)
    last = cummax(xp.where(gimbal, -1, idx), xp, axis=0)
    first_regular = xp.argmax(~gimbal, axis=0)[None]  # 0 when every frame is gimbal
    src = xp.where(last >= 0, last, first_regular)
    c_new = xp.where(gimbal, xp.take_along_axis(c, src, axis=0), c)
    q = _from_euler(xp.stack([a, b, c], axis=-1) * to_rad, axes, intrinsic, xp)
    qb_inv = _conj(_elementary(axes[1], b_rad, xp), xp)
    qc_inv = _conj(_elementary(axes[2], c_new * to_rad, xp), xp)
    if intrinsic:  # q = qA(a) qB(b) qC(c)
        rem = _mul(_mul(q, qc_inv, xp), qb_inv, xp)
    else:  # q = qc(c) qb(b) qa(a)
        rem = _mul(qb_inv, _mul(qc_inv, q, xp), xp)
    a_solved = 2.0 * xp.arctan2(rem[..., axes[0] + 1], rem[..., 0])
    a_solved = wrap_angle(a_solved, xp) / to_rad
    return xp.where(gimbal, a_solved, a), c_new


def euler_continuous(angles, seq, axis=0, degrees=False):
    """Euler triples (..., 3) over frames along ``axis``, made continuous in time.

    Each output triple is the same rotation as the input one, chosen to be closest to the previous
    frame's: (1) at gimbal-lock frames (middle angle within 1e-7 rad of +-90 degrees for Tait-Bryan, of
    0 / 180 degrees for proper Euler sequences) the third angle is taken from the last regular frame and
    the first one re-solved; (2) each frame is put on the branch (a, b, c) or (a + pi, pi - b, c + pi)
    (Tait-Bryan), (a + pi, -b, c + pi) (proper Euler) nearer to the previous frame; (3) every angle is
    unwrapped by whole turns. The first frame keeps its branch and values. Where the input is already
    continuous branch-wise, the output differs from it by exact whole turns only.
    """
    axes, intrinsic = parse_seq(seq)
    proper = axes[0] == axes[2]
    xp = namespace(angles)
    angles = asarray(angles, xp)
    if angles.ndim < 2 or angles.shape[-1] != 3:
        raise ValueError(f"Euler angles must have shape (..., frames, ..., 3), not {angles.shape}")
    ax = _frames_axis(angles.ndim, axis)
    x = xp.moveaxis(angles, ax, 0)
    if x.shape[0] == 0:
        return angles
    half = 180.0 if degrees else np.pi  # work in the input's units so that whole turns stay exact
    to_rad = np.pi / half

    a, c = _fill_gimbal(x[..., 0], x[..., 1], x[..., 2], axes, intrinsic, proper, to_rad, xp)
    b = x[..., 1]

    # (2) branch per frame: the wrapped distance between consecutive frames depends only on whether
    # they are on the same branch, so decide flips pairwise and accumulate them (cumulative XOR).
    def wrap(v):
        return wrap_angle(v, xp, half)

    da = wrap(a[1:] - a[:-1])
    db = wrap(b[1:] - b[:-1])
    dc = wrap(c[1:] - c[:-1])
    same = da * da + db * db + dc * dc
    da2 = wrap(da + half)
    dc2 = wrap(dc + half)
    db2 = wrap(b[1:] + b[:-1]) if proper else wrap(b[1:] + b[:-1] - half)
    other = da2 * da2 + db2 * db2 + dc2 * dc2
    flip = (other < same).astype(np.int32)
    branch = xp.cumsum(flip, axis=0) % 2
    branch = xp.concatenate([xp.zeros((1,) + branch.shape[1:], dtype=branch.dtype), branch], axis=0) == 1
    b_alt = -b if proper else half - b
    y = xp.stack(
        [xp.where(branch, a + half, a), xp.where(branch, b_alt, b), xp.where(branch, c + half, c)], axis=-1
    )

    # (3) unwrap by whole turns: out = y + full * round((unwrapped - y) / full)
    full = 2.0 * half
    steps = wrap(y[1:] - y[:-1])
    target = xp.concatenate([y[:1], y[:1] + xp.cumsum(steps, axis=0)], axis=0)
    out = y + full * xp.round((target - y) / full)
    return xp.moveaxis(out, 0, ax)


def quat_to_euler_continuous(q, seq, axis=0, degrees=False):
    """Continuous Euler triples (..., 3) of quaternions (..., 4) over frames along ``axis``:
    ``euler_continuous(quat_to_euler(q, seq, degrees), seq, axis, degrees)``."""
    return euler_continuous(quat_to_euler(q, seq, degrees), seq, axis=axis, degrees=degrees)

"""Euler angles <-> quaternions for all 24 conventions (12 axis sequences, intrinsic or extrinsic).

Sequences follow scipy's ``Rotation.from_euler`` / ``as_euler``: three letters, consecutive letters
distinct, e.g. 'XYZ', 'ZXY' (Tait-Bryan: three distinct axes) or 'ZXZ', 'YXY' (proper Euler: first
and last axis equal).

- UPPER case = intrinsic (about the moving axes): 'ZXY' with angles (a, b, c) is
  R = Rz(a) @ Rx(b) @ Ry(c), i.e. q = qz(a) * qx(b) * qy(c).
- lower case = extrinsic (about the fixed axes): 'xyz' with angles (a, b, c) is
  R = Rz(c) @ Ry(b) @ Rx(a).
- BVH channel lists ("Zrotation Xrotation Yrotation") are intrinsic in the listed channel order:
  use the upper-case sequence of the channel letters ('ZXY') with the angles in channel order.

Angles have shape (..., 3), in the order of the sequence letters, in radians unless ``degrees=True``.
Quaternions are (w, x, y, z), shape (..., 4); matrices (..., 3, 3) act on column vectors.

``quat_to_euler`` returns the canonical triple per sample: outer angles in [-pi, pi), middle angle in
[-pi/2, pi/2] (Tait-Bryan) or [0, pi] (proper Euler). At gimbal lock (middle angle within 1e-7 rad of
+-pi/2, respectively of 0 or pi) only a combination of the outer angles is defined: the third angle
``angles[..., 2]`` is set to 0 and the first one solved so the rotation is reproduced.
The conversion is the direct quaternion method of Bernardes & Viollet (2022), as in scipy.
"""

from __future__ import annotations

import numpy as np

from mocap.rotations._backend import asarray, namespace
from mocap.rotations.quaternion import _from_matrix, _to_matrix

__all__ = ["quat_from_euler", "quat_to_euler", "euler_to_matrix", "matrix_to_euler"]

GIMBAL_EPS = 1e-7  # radians

_AXIS = {"x": 0, "y": 1, "z": 2}


def parse_seq(seq):
    """Validate an Euler sequence; return ``(axes, intrinsic)`` with ``axes`` 0-based in letter order.

    Raises ValueError for anything that is not 3 letters from 'xyz' (all lower: extrinsic) or 'XYZ'
    (all upper: intrinsic) with consecutive letters distinct.
    """
    if not isinstance(seq, str):
        raise ValueError(f"Euler sequence must be a string like 'XYZ' or 'zxz', not {seq!r}")
    if len(seq) != 3:
        raise ValueError(f"Euler sequence must have exactly 3 axes, got {seq!r}")
    if seq.isupper() and set(seq) <= set("XYZ"):
        intrinsic = True
    elif seq.islower() and set(seq) <= set("xyz"):
        intrinsic = False
    else:
        raise ValueError(
            f"Euler sequence {seq!r} must use only 'X', 'Y', 'Z' (intrinsic) or only 'x', 'y', 'z' "
            "(extrinsic); upper and lower case cannot be mixed"
        )
    if seq[0] == seq[1] or seq[1] == seq[2]:
        raise ValueError(f"Euler sequence {seq!r} has equal consecutive axes")
    return tuple(_AXIS[c] for c in seq.lower()), intrinsic


def is_proper(seq) -> bool:
    """True for proper Euler sequences (first axis == last axis), False for Tait-Bryan ones."""
    axes, _ = parse_seq(seq)
    return axes[0] == axes[2]


def _parity(i, j, k):
    """+1 if (i, j, k) is a cyclic permutation of (0, 1, 2), else -1."""
    return 1 if (j - i) % 3 == 1 else -1


def _elementary(axis, angle, xp):
    """Quaternions (..., 4) rotating by ``angle`` (...) about coordinate axis ``axis`` (0, 1, 2)."""
    half = 0.5 * angle
    c, s = xp.cos(half), xp.sin(half)
    z = xp.zeros_like(s)
    comps = [c, z, z, z]
    comps[axis + 1] = s
    return xp.stack(comps, axis=-1)


# Hamilton products of the basis (1, i, j, k): (a, b) -> (index of a*b, sign).
_HAMILTON = {
    (0, 0): (0, 1), (0, 1): (1, 1), (0, 2): (2, 1), (0, 3): (3, 1),
    (1, 0): (1, 1), (1, 1): (0, -1), (1, 2): (3, 1), (1, 3): (2, -1),
    (2, 0): (2, 1), (2, 1): (3, -1), (2, 2): (0, -1), (2, 3): (1, 1),
    (3, 0): (3, 1), (3, 1): (2, 1), (3, 2): (1, -1), (3, 3): (0, -1),
}


def _sparse_mul(a, b):
    """Hamilton product of quaternions given as 4 component lists where None means zero: elementary
    rotations have two non-zero components, so their products need a fraction of the full 16 terms."""
    out = [None] * 4
    for i, x in enumerate(a):
        if x is None:
            continue
        for j, y in enumerate(b):
            if y is None:
                continue
            k, sign = _HAMILTON[(i, j)]
            t = x * y
            if out[k] is None:
                out[k] = t if sign > 0 else -t
            else:
                out[k] = out[k] + t if sign > 0 else out[k] - t
    return out


def _from_euler(angles, axes, intrinsic, xp):
    half = 0.5 * angles
    c, s = xp.cos(half), xp.sin(half)
    elems = []
    for n, axis in enumerate(axes):
        comps = [c[..., n], None, None, None]
        comps[axis + 1] = s[..., n]
        elems.append(comps)
    if intrinsic:
        q = _sparse_mul(_sparse_mul(elems[0], elems[1]), elems[2])
    else:
        q = _sparse_mul(_sparse_mul(elems[2], elems[1]), elems[0])
    zero = xp.zeros_like(c[..., 0])
    return xp.stack([zero if x is None else x for x in q], axis=-1)


def quat_from_euler(angles, seq, degrees=False):
    """Unit quaternions (..., 4) of Euler angles (..., 3) in sequence ``seq`` (see module docstring)."""
    axes, intrinsic = parse_seq(seq)
    xp = namespace(angles)
    angles = asarray(angles, xp)
    if degrees:
        angles = angles * (np.pi / 180.0)
    return _from_euler(angles, axes, intrinsic, xp)


def _wrap_pi(x, xp):
    return (x + np.pi) % (2 * np.pi) - np.pi


def _to_euler(q, axes, intrinsic, xp):
    # Work with the extrinsic form q = q_k(gamma) q_j(beta) q_i(alpha) (i applied first). An intrinsic
    # sequence (A, B, C) with angles (t1, t2, t3) is q_A(t1) q_B(t2) q_C(t3): extrinsic (C, B, A) with
    # (alpha, beta, gamma) = (t3, t2, t1).
    i, j, k = axes if not intrinsic else axes[::-1]
    w = q[..., 0]
    v = [q[..., 1], q[..., 2], q[..., 3]]
    proper = i == k
    if proper:
        # q_i(g) q_j(b) q_i(a) = (cos(b/2) cos(S), cos(b/2) sin(S) e_i, sin(b/2) cos(D) e_j,
        # eps sin(b/2) sin(D) e_l) with S = (a + g)/2, D = (g - a)/2, l the remaining axis.
        ell = 3 - i - j
        eps = _parity(i, j, ell)
        a, b, c, d = w, v[i], v[j], eps * v[ell]
        sign_first = 1.0
    else:
        # Tait-Bryan: q q_j(pi/2) = q_k(g) q_j(b + pi/2) q_k(eps a), a proper sequence (k, j, k).
        # The factor (1 + e_j) / sqrt(2) is used without the 1/sqrt(2): only ratios matter below.
        eps = _parity(i, j, k)
        a = w - v[j]
        b = v[k] + eps * v[i]
        c = w + v[j]
        d = v[k] - eps * v[i]
        sign_first = float(eps)
    beta = 2.0 * xp.arctan2(xp.hypot(c, d), xp.hypot(a, b))  # in [0, pi]
    half_sum = xp.arctan2(b, a)
    half_diff = xp.arctan2(d, c)
    lock0 = xp.abs(beta) <= GIMBAL_EPS
    lock_pi = xp.abs(beta - np.pi) <= GIMBAL_EPS
    regular = ~(lock0 | lock_pi)
    first = half_sum - half_diff  # alpha (times sign_first for Tait-Bryan)
    third = half_sum + half_diff  # gamma
    if intrinsic:
        # the sequence's third angle is alpha: set it to 0 and solve gamma
        first = xp.where(regular, first, 0.0)
        third = xp.where(regular, third, xp.where(lock0, 2.0 * half_sum, 2.0 * half_diff))
    else:
        # the sequence's third angle is gamma: set it to 0 and solve alpha
        third = xp.where(regular, third, 0.0)
        first = xp.where(regular, first, xp.where(lock0, 2.0 * half_sum, -2.0 * half_diff))
    alpha = _wrap_pi(sign_first * first, xp)
    gamma = _wrap_pi(third, xp)
    if not proper:
        beta = beta - 0.5 * np.pi
    if intrinsic:
        return xp.stack([gamma, beta, alpha], axis=-1)
    return xp.stack([alpha, beta, gamma], axis=-1)


def quat_to_euler(q, seq, degrees=False):
    """Canonical Euler angles (..., 3) in sequence ``seq`` of (..., 4) quaternions.

    Outer angles in [-pi, pi), middle in [-pi/2, pi/2] (Tait-Bryan) or [0, pi] (proper Euler); at gimbal
    lock the third angle is 0 (see module docstring). Always finite for finite, non-zero input.
    """
    axes, intrinsic = parse_seq(seq)
    xp = namespace(q)
    angles = _to_euler(asarray(q, xp), axes, intrinsic, xp)
    if degrees:
        angles = angles * (180.0 / np.pi)
    return angles


def euler_to_matrix(angles, seq, degrees=False):
    """Rotation matrices (..., 3, 3) of Euler angles (..., 3) in sequence ``seq``."""
    q = quat_from_euler(angles, seq, degrees)
    return _to_matrix(q, namespace(q))


def matrix_to_euler(m, seq, degrees=False):
    """Canonical Euler angles (..., 3) in sequence ``seq`` of rotation matrices (..., 3, 3)."""
    axes, intrinsic = parse_seq(seq)
    xp = namespace(m)
    angles = _to_euler(_from_matrix(asarray(m, xp), xp), axes, intrinsic, xp)
    if degrees:
        angles = angles * (180.0 / np.pi)
    return angles

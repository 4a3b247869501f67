"""Rigid motions of a whole take: where it stands on the ground, which way it faces, and moving it.

- The **reference joint** carries the take's placement: the skeleton's first root, or, where that root is
  static (the same local transform on every frame) and has a single child, that child, and so on down
  (takes with a fixed ``joint_Root`` above a moving ``Hips``).
- Its **ground pose** at a frame: its world position on the ground plane (the two axes that are not up; XY
  in the library's Z-up frame) and its **heading**, the angle of the twist about the up axis in the
  swing-twist decomposition of its world rotation (``2 atan2(q_up, q_w)``; left-multiplying by a turn about
  up adds exactly that turn).
- **apply_rigid** moves the whole take by a world transform ``x -> R x + t``: the reference joint's local
  transform is changed (conjugated by its static ancestors) and so is every other root's; nothing below
  changes, so joint angles are kept.
"""

from __future__ import annotations

import numpy as np

from mocap.errors import MocapError
from mocap.kinematics import forward_kinematics
from mocap.motion import Motion
from mocap.rotations import quat_apply, quat_conj, quat_from_axis_angle, quat_identity, quat_mul

__all__ = ["up_axis", "reference_joint", "ground_pose", "ground_alignment", "apply_rigid", "rigid_columns",
           "is_identity", "position_slot"]

_STATIC_TOL = 1e-9


def up_axis(motion: Motion) -> int:
    """Index of the vertical axis (2 for the library's Z-up, 1 for a Y-up motion)."""
    return 2 if motion.skeleton.up == "z" else 1


def position_slot(motion: Motion, joint: int) -> int | None:
    """Index of ``joint`` in ``motion.positions`` (its position channels), or None if it has none."""
    pj = motion.skeleton.position_joints
    k = int(np.searchsorted(pj, joint))
    return k if k < pj.size and pj[k] == joint else None


def _is_static(motion: Motion, j: int) -> bool:
    if motion.n_frames < 2:
        return True
    q = motion.rotations[:, j]
    if np.abs(q - q[:1]).max() > _STATIC_TOL:
        return False
    k = position_slot(motion, j)
    return k is None or np.abs(motion.positions[:, k] - motion.positions[:1, k]).max() <= _STATIC_TOL


def reference_joint(*motions: Motion) -> int:
    """The joint whose placement stands for the take's (see the module docstring); the same for all
    ``motions`` (which share a skeleton): a root counts as static only if it is static in all of them."""
    sk = motions[0].skeleton
    j = int(sk.roots[0])
    while True:
        kids = sk.children(j)
        if kids.size != 1 or not all(_is_static(m, j) for m in motions):
            return j
        j = int(kids[0])


def _world(motion: Motion, frame: int):
    """World rotations (J, 4) and positions (J, 3) at one frame."""
    wr, wp = forward_kinematics(motion.skeleton, motion.rotations[frame:frame + 1],
                                motion.positions[frame:frame + 1])
    return wr[0], wp[0]


def ground_pose(motion: Motion, frame: int, ref: int | None = None) -> tuple[np.ndarray, float]:
    """(position (3,) with the vertical component zeroed, heading in radians) of the reference joint."""
    ref = reference_joint(motion) if ref is None else ref
    wr, wp = _world(motion, frame)
    up = up_axis(motion)
    q = wr[ref]
    p = wp[ref].copy()
    p[up] = 0.0
    return p, float(2.0 * np.arctan2(q[1 + up], q[0]))


def ground_alignment(a: Motion, frame_a: int, b: Motion, frame_b: int, ref: int | None = None):
    """(q (4,), t (3,)): the turn about up and the ground-plane shift that put ``b``'s reference joint at
    ``frame_b`` where ``a``'s is at ``frame_a`` (same ground position and heading; heights unchanged)."""
    ref = reference_joint(a, b) if ref is None else ref
    pa, ha = ground_pose(a, frame_a, ref)
    pb, hb = ground_pose(b, frame_b, ref)
    axis = np.zeros(3)
    axis[up_axis(a)] = 1.0
    q = quat_from_axis_angle(axis, ha - hb)
    return q, pa - quat_apply(q, pb)


def rigid_columns(motion: Motion, q, t, ref: int | None = None):
    """The columns that the world transform ``x -> R(q) x + t`` changes: (joints, rotations (F, T, 4),
    position slots, positions (F, S, 3)); see `apply_rigid`."""
    q = np.asarray(q, dtype=np.float64)
    t = np.asarray(t, dtype=np.float64)
    sk = motion.skeleton
    ref = reference_joint(motion) if ref is None else ref
    targets = [ref] + [int(r) for r in sk.roots[1:]]
    wr, wp = _world(motion, 0) if any(sk.parents[j] >= 0 for j in targets) else (None, None)
    rots, slots, poss = [], [], []
    for j in targets:
        par = sk.parents[j]
        g_q = quat_identity() if par < 0 else wr[par]
        g_p = np.zeros(3) if par < 0 else wp[par]
        g_inv = quat_conj(g_q)
        rots.append(quat_mul(quat_mul(g_inv, quat_mul(q, g_q)), motion.rotations[:, j]))
        k = position_slot(motion, j)
        if k is not None:
            world = g_p + quat_apply(g_q, motion.positions[:, k])
            slots.append(k)
            poss.append(quat_apply(g_inv, quat_apply(q, world) + t - g_p))
        else:
            here = g_p + quat_apply(g_q, sk.offsets[j])
            if np.abs(quat_apply(q, here) + t - here).max() > 1e-9:
                raise MocapError(f"joint {sk.names[j]!r} carries the take's placement but has no position "
                                 "channels, so the take cannot be moved or turned")
    f = motion.n_frames
    return (targets, np.stack(rots, axis=1), slots,
            np.stack(poss, axis=1) if poss else np.zeros((f, 0, 3)))


def is_identity(q, t) -> bool:
    return bool(np.array_equal(np.asarray(q, dtype=np.float64), quat_identity()) and not np.any(t))


def apply_rigid(motion: Motion, q, t, ref: int | None = None) -> Motion:
    """The take moved by the world transform ``x -> R(q) x + t`` (q (4,) unit quaternion, t (3,) in the
    motion's units). Raises MocapError if a joint that must move has no position channels."""
    if is_identity(q, t):
        return motion
    joints, rot_cols, slots, pos_cols = rigid_columns(motion, q, t, ref)
    rot = motion.rotations.copy()
    pos = motion.positions.copy()
    rot[:, joints] = rot_cols
    pos[:, slots] = pos_cols
    return motion.replace(rotations=rot, positions=pos)

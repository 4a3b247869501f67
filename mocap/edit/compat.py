"""Clips that are combined (concat, paste, loop, pose keys) must share a skeleton: the same joint names in
the same order with the same parents. Offsets and channel layouts may differ: a clip is re-expressed in the
first motion's skeleton (its position channels taken from the clip's local positions)."""

from __future__ import annotations

import numpy as np

from mocap.errors import MocapError
from mocap.motion import Motion

__all__ = ["check_same_skeleton", "check_same_rate", "in_skeleton_of"]


def check_same_skeleton(a: Motion, b: Motion, what: str = "the clip") -> None:
    """MocapError naming the first difference unless ``b`` has ``a``'s joint names and hierarchy."""
    sa, sb = a.skeleton, b.skeleton
    if sa.same_hierarchy(sb):
        return
    if sa.n_joints != sb.n_joints:
        raise MocapError(f"{what} does not share the motion's skeleton: {sb.n_joints} joints instead of "
                         f"{sa.n_joints}; clips must have the same joint names and hierarchy")
    j = next(i for i in range(sa.n_joints) if sa.names[i] != sb.names[i] or sa.parents[i] != sb.parents[i])
    if sa.names[j] != sb.names[j]:
        diff = f"joint {j} is {sb.names[j]!r}, expected {sa.names[j]!r}"
    else:
        pa = sa.names[sa.parents[j]] if sa.parents[j] >= 0 else "none (a root)"
        pb = sb.names[sb.parents[j]] if sb.parents[j] >= 0 else "none (a root)"
        diff = f"joint {sa.names[j]!r} has parent {pb}, expected {pa}"
    raise MocapError(f"{what} does not share the motion's skeleton: {diff}; clips must have the same joint "
                     "names and hierarchy")


def check_same_rate(a: Motion, b: Motion, what: str = "the clip") -> None:
    """MocapError unless both motions have the same frame time (relative 1e-6)."""
    if abs(a.frame_time - b.frame_time) > 1e-6 * a.frame_time:
        raise MocapError(f"{what} runs at {b.fps:.6g} fps, the motion at {a.fps:.6g} fps; resample one of "
                         f"them first (mocap edit resample --fps {a.fps:.6g})")


def in_skeleton_of(a: Motion, b: Motion, what: str = "the clip") -> Motion:
    """``b`` checked against ``a`` (hierarchy and rate) and re-expressed with ``a``'s skeleton."""
    check_same_skeleton(a, b, what)
    check_same_rate(a, b, what)
    if b.skeleton is a.skeleton:
        return b
    sa, sb = a.skeleton, b.skeleton
    if np.array_equal(sa.position_joints, sb.position_joints):
        pos = b.positions
    else:
        pos = b.local_positions()[:, sa.position_joints]
    return Motion(sa, b.rotations, pos, a.frame_time)

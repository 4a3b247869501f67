"""Motion warping (Witkin and Popovic, 1995): the motion bent smoothly so that it passes exactly through
given key values, unchanged away from them.

At each key the displacement from the motion to the target is taken (for a rotation, the rotation vector
``d = log(q(k)^-1 target)`` in the joint's own frame; for a position, the difference). Per joint and kind,
keys closer than ``2 * window`` frames form one group; its displacement curve is the clamped cubic spline
through zero at ``window`` frames before the group's first key, the key displacements, and zero at
``window`` frames after its last key (zero slope at both ends), and the motion becomes ``q(t) exp(d(t))``
(``p(t) + d(t)``) there. Key frames are set to their targets exactly; frames outside the groups' intervals
are not touched.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from mocap.edit.compat import in_skeleton_of
from mocap.edit.rigid import apply_rigid, ground_alignment, position_slot, reference_joint
from mocap.edit.times import check_frame
from mocap.errors import UsageError
from mocap.motion import Motion
from mocap.rotations import quat_conj, quat_exp, quat_log, quat_mul, quat_normalize

__all__ = ["Key", "pose_keys", "warp"]


@dataclass(frozen=True)
class Key:
    """A target for one joint at one frame: a local rotation (4,) unit quaternion and / or a local position
    (3,) (the joint's position channels), in the motion's frame and units."""

    frame: int
    joint: int | str
    rotation: np.ndarray | None = None
    position: np.ndarray | None = None


def pose_keys(motion: Motion, frame: int, pose: Motion, pose_frame: int = 0, keep_ground: bool = True):
    """Keys setting every joint at ``frame`` to ``pose``'s frame ``pose_frame`` (same skeleton). With
    ``keep_ground`` the pose is first moved on the ground to the motion's position and heading there."""
    check_frame(frame, motion.n_frames, motion.frame_time, "--pose (frame)")
    check_frame(pose_frame, pose.n_frames, pose.frame_time, "--pose (frame of the pose file)")
    one = in_skeleton_of(motion, pose.replace(rotations=pose.rotations[pose_frame:pose_frame + 1],
                                              positions=pose.positions[pose_frame:pose_frame + 1],
                                              frame_time=motion.frame_time), "the pose")
    if keep_ground:
        ref = reference_joint(motion)
        q, t = ground_alignment(motion, frame, one, 0, ref)
        one = apply_rigid(one, q, t, ref)
    sk = motion.skeleton
    keys = [Key(frame, j, rotation=one.rotations[0, j]) for j in range(sk.n_joints)]
    keys += [Key(frame, int(j), position=one.positions[0, k]) for k, j in enumerate(sk.position_joints)]
    return keys


def _groups(frames: np.ndarray, window: float):
    """Runs of sorted key frames whose gaps are at most 2 * window."""
    cuts = np.flatnonzero(np.diff(frames) > 2 * window) + 1
    return np.split(np.arange(frames.size), cuts)


def _curve(frames: np.ndarray, values: np.ndarray, window: float, n_frames: int):
    """(frames t, displacements (len(t), C)) strictly inside each group's interval."""
    from scipy.interpolate import CubicSpline

    ts, ds = [], []
    for g in _groups(frames, window):
        a, b = frames[g[0]] - window, frames[g[-1]] + window
        x = np.concatenate([[a], frames[g], [b]])
        y = np.concatenate([np.zeros((1, values.shape[1])), values[g], np.zeros((1, values.shape[1]))])
        spline = CubicSpline(x, y, axis=0, bc_type="clamped")
        t = np.arange(max(0, int(np.floor(a)) + 1), min(n_frames - 1, int(np.ceil(b)) - 1) + 1)
        ts.append(t)
        ds.append(spline(t))
    return np.concatenate(ts), np.concatenate(ds)


def warp(motion: Motion, keys, window: float) -> Motion:
    """The motion warped through ``keys`` (`Key`s), easing in and out over ``window`` frames (> 0)."""
    if not (np.isfinite(window) and window > 0):
        raise UsageError(f"--window must be a positive time (frames or seconds), got {window!r}")
    sk = motion.skeleton
    n = motion.n_frames
    rot = motion.rotations.copy()
    pos = motion.positions.copy()
    by: dict[tuple[int, str], dict[int, np.ndarray]] = {}
    for key in keys:
        j = key.joint if isinstance(key.joint, (int, np.integer)) else _joint(sk, key.joint)
        f = check_frame(key.frame, n, motion.frame_time, "--key (frame)")
        for kind, value in (("rotation", key.rotation), ("position", key.position)):
            if value is None:
                continue
            v = np.asarray(value, dtype=np.float64)
            if v.shape != ((4,) if kind == "rotation" else (3,)) or not np.all(np.isfinite(v)):
                raise UsageError(f"{kind} key for {sk.names[j]!r} at frame {f}: expected "
                                 f"{'a unit quaternion (4 numbers)' if kind == 'rotation' else '3 numbers'}")
            if kind == "position" and position_slot(motion, int(j)) is None:
                raise UsageError(f"--position: joint {sk.names[j]!r} has no position channels; keys can set "
                                 "positions only of joints that have them")
            group = by.setdefault((int(j), kind), {})
            if f in group:
                raise UsageError(f"two {kind} keys for {sk.names[j]!r} at frame {f}")
            group[f] = quat_normalize(v) if kind == "rotation" else v
    if not by:
        raise UsageError("warp needs at least one key (--rotation, --position or --pose)")
    for (j, kind), group in by.items():
        frames = np.array(sorted(group))
        targets = np.array([group[f] for f in frames])
        if kind == "rotation":
            d = quat_log(quat_mul(quat_conj(rot[frames, j]), targets))
            t, disp = _curve(frames.astype(np.float64), d, float(window), n)
            rot[t, j] = quat_normalize(quat_mul(motion.rotations[t, j], quat_exp(disp)))
            rot[frames, j] = targets
        else:
            k = position_slot(motion, j)
            d = targets - motion.positions[frames, k]
            t, disp = _curve(frames.astype(np.float64), d, float(window), n)
            pos[t, k] = motion.positions[t, k] + disp
            pos[frames, k] = targets
    return motion.replace(rotations=rot, positions=pos)


def _joint(sk, name: str) -> int:
    if name not in sk.names:
        raise UsageError(f"no joint named {name!r}; the joints are {', '.join(sk.names)}")
    return sk.index(name)

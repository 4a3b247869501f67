"""Cutting and joining clips: cut, copy, paste, concat, loop. Frame ranges are inclusive.

Clips join at a **seam frame**: ``concat(a, b)`` moves ``b`` on the ground (position and heading of the
reference joint, see ``mocap.edit.rigid``) so that the frame of ``b`` playing when ``a`` ends lands where
``a`` ends, and the two seam frames become one. With ``blend = n`` the last ``n + 1`` frames of ``a`` and the
first ``n + 1`` of ``b`` play together and are cross-faded (``mocap.edit.blend``); the result has
``Fa + Fb - 1 - n`` frames and lasts ``Da + Db - n * frame_time``. Splitting a take at frame k (``cut(m, 0,
k)``, ``cut(m, k)``: both keep frame k) and joining the halves with no blend gives it back exactly.
"""

from __future__ import annotations

import warnings

import numpy as np

from mocap.edit.blend import crossfade, ease_weights, joint_speeds, seam_weights
from mocap.edit.compat import in_skeleton_of
from mocap.edit.rigid import apply_rigid, ground_alignment, is_identity, reference_joint, rigid_columns
from mocap.edit.times import check_frame, check_range
from mocap.errors import MocapWarning, UsageError
from mocap.motion import Motion

__all__ = ["cut", "concat", "paste", "copy", "loop"]


def cut(motion: Motion, start: int = 0, end: int | None = None) -> Motion:
    """Frames ``start`` to ``end`` inclusive (default: to the last frame) as a new motion."""
    a, b = check_range(start, end, motion.n_frames, motion.frame_time)
    return motion.replace(rotations=motion.rotations[a:b + 1].copy(),
                          positions=motion.positions[a:b + 1].copy())


def _check_blend(blend, n_a: int, n_b: int) -> int:
    limit = min(n_a, n_b) - 1
    if isinstance(blend, bool) or not isinstance(blend, (int, np.integer)) or not 0 <= blend <= limit:
        raise UsageError(f"--blend must be a whole number of frames in 0..{limit} here (each side of a seam "
                         f"needs blend + 1 frames; the shorter clip has {min(n_a, n_b)}), got {blend!r}")
    return int(blend)


def _frames(motion: Motion, a: int, b: int | None = None) -> Motion:
    """Frames a..b (inclusive) as views (internal: for functions that do not write into them)."""
    b = motion.n_frames - 1 if b is None else b
    return motion.replace(rotations=motion.rotations[a:b + 1], positions=motion.positions[a:b + 1])


def _join(a: Motion, b: Motion, blend: int, align: bool, what: str) -> Motion:
    b = in_skeleton_of(a, b, what)
    n = _check_blend(blend, a.n_frames, b.n_frames)
    k = a.n_frames - 1 - n
    moved = None
    if align:
        ref = reference_joint(a, b)
        q, t = ground_alignment(a, a.n_frames - 1, b, n, ref)
        if not is_identity(q, t):
            moved = rigid_columns(b, q, t, ref)  # only the placement columns change
    wb_rot, wb_pos = b.rotations[:n + 1], b.positions[:n + 1]
    if moved is not None:
        joints, rot_cols, slots, pos_cols = moved
        wb_rot, wb_pos = wb_rot.copy(), wb_pos.copy()
        wb_rot[:, joints] = rot_cols[:n + 1]
        wb_pos[:, slots] = pos_cols[:n + 1]
    wa = (a.rotations[k:], a.positions[k:])
    rot_w, pos_w = crossfade(*wa, wb_rot, wb_pos,
                             _weights(a, wa, (wb_rot, wb_pos), [(a, slice(-1, None)), (b, slice(0, 1))], n,
                                      f"the seam into {what} (output frames {k}..{k + n})"))
    rot = np.concatenate([a.rotations[:k], rot_w, b.rotations[n + 1:]])
    pos = np.concatenate([a.positions[:k], pos_w, b.positions[n + 1:]])
    if moved is not None:
        rot[a.n_frames:, joints] = rot_cols[n + 1:]
        pos[a.n_frames:, slots] = pos_cols[n + 1:]
    return a.replace(rotations=rot, positions=pos)


def _max_speed(motion: Motion, sl: slice) -> float:
    r = motion.rotations[sl]
    if r.shape[0] < 2:
        return 0.0
    return float(joint_speeds(motion.skeleton, r, motion.positions[sl], motion.frame_time).max())


def _weights(a: Motion, wa, wb, sides, n: int, what: str) -> np.ndarray:
    """Cross-fade weights for windows ``wa``, ``wb`` (rotations, positions) of n + 1 frames, limited to the
    larger of the clips' joint speeds: first those near the seam (``sides``: (motion, slice of the side of
    the seam; -1 for the end)), then, if the fade cannot stay under that, the whole clips'. Where it cannot
    stay under even that, the smallest peak found, and a ``MocapWarning`` naming the seam (``what``)."""
    if n < 2:
        return ease_weights(n)
    margin = max(4 * (n + 1), int(round(2.0 / a.frame_time)))
    near = [(m, slice(-margin, None) if sl.start == -1 else slice(0, margin)) for m, sl in sides]
    limit = max(_max_speed(m, sl) for m, sl in near)
    whole = not any(m.n_frames > margin for m, _ in sides)  # the near parts are the whole clips
    if limit <= 0.0 and not whole:  # held poses near the seam: the clips' own speed
        limit, whole = max(_max_speed(m, slice(None)) for m, _ in sides), True
    if limit <= 0.0:  # held poses: any fade moves faster than they do; plain smoothstep
        return ease_weights(n)
    w, peak = seam_weights(a.skeleton, *wa, *wb, a.frame_time, limit)
    if peak > limit and not whole:
        limit = max(_max_speed(m, slice(None)) for m, _ in sides)
        w, peak = seam_weights(a.skeleton, *wa, *wb, a.frame_time, limit)
    if peak > limit * (1.0 + 1e-9):
        warnings.warn(MocapWarning(
            f"{what}: a cross-fade of {n} frames cannot keep every joint under the clips' fastest speed "
            f"({limit:.3g} m/s): its poses are too far apart for that; it peaks at {peak / limit:.3f} "
            f"times that speed (a longer --blend lowers it)"), stacklevel=2)
    return w


def concat(first: Motion, *clips: Motion, blend: int = 0, align: bool = True) -> Motion:
    """``first`` followed by each clip in turn, joined at seam frames (see the module docstring).

    blend: frames of cross-fade at each seam; align: move each clip on the ground to continue where the
    motion so far ends (False: keep the clips where they are). Clips must share ``first``'s skeleton and
    frame rate (MocapError otherwise); they are re-expressed in ``first``'s skeleton.
    """
    out = first
    for i, clip in enumerate(clips):
        out = _join(out, clip, blend, align, "the clip" if len(clips) == 1 else f"clip {i + 1}")
    return out


def paste(motion: Motion, clip: Motion, at: int | None = None, replace: tuple[int, int] | None = None,
          blend: int = 0, align: bool = True) -> Motion:
    """``clip`` inserted at frame ``at``, or put in place of the span ``replace = (start, end)``: the motion
    up to the insertion point (or ``start``), the clip, then the motion from there (or from ``end``),
    joined as by `concat` (the rest of the motion moves on the ground to follow the clip)."""
    if (at is None) == (replace is None):
        raise UsageError("give exactly one of --at (insert) or --replace START:END (replace a span)")
    n, ft = motion.n_frames, motion.frame_time
    clip = in_skeleton_of(motion, clip, "the clip")
    if at is not None:
        a = b = check_frame(at, n, ft, "--at")
    else:
        a, b = check_range(replace[0], replace[1], n, ft, ("--replace (start)", "--replace (end)"))
    return concat(_frames(motion, 0, a), clip, _frames(motion, b), blend=blend, align=align)


def copy(motion: Motion, start: int = 0, end: int | None = None, at: int | None = None,
         replace: tuple[int, int] | None = None, blend: int = 0, align: bool = True) -> Motion:
    """Frames ``start`` to ``end`` of the motion pasted into itself at ``at`` or over ``replace``."""
    a, b = check_range(start, end, motion.n_frames, motion.frame_time)
    return paste(motion, _frames(motion, a, b), at=at, replace=replace, blend=blend, align=align)


def loop(motion: Motion, blend: int | None = None) -> Motion:
    """A cyclic version of the clip: its last ``blend + 1`` frames, moved on the ground onto its first ones,
    are cross-faded into them. The result has ``F - blend`` frames and its last frame is its first frame's
    pose (the seam frame; the take moves on by one cycle's ground offset): played back to back (concat with
    no blend), cycles continue without a pop. For a cycle of P frames, give P + blend + 1 frames.
    Default blend: 0.5 s, at most (F - 1) // 2 frames."""
    f = motion.n_frames
    limit = (f - 1) // 2
    if limit < 1:
        raise UsageError(f"loop needs a clip of at least 3 frames (its end faded into its start), not {f}")
    if blend is None:
        blend = max(1, min(limit, int(round(0.5 / motion.frame_time))))
    if isinstance(blend, bool) or not isinstance(blend, (int, np.integer)) or not 1 <= blend <= limit:
        raise UsageError(f"--blend must be a whole number of frames in 1..{limit} for a {f}-frame clip "
                         f"(at most (frames - 1) / 2), got {blend!r}")
    n = int(blend)
    p = f - 1 - n
    ref = reference_joint(motion)
    q, t = ground_alignment(motion, n, motion, f - 1, ref)
    tail = apply_rigid(_frames(motion, p), q, t, ref)
    wa = (tail.rotations, tail.positions)
    wb = (motion.rotations[:n + 1], motion.positions[:n + 1])
    rot_w, pos_w = crossfade(*wa, *wb, _weights(motion, wa, wb, [(motion, slice(-1, None)),
                                                                 (motion, slice(0, 1))], n,
                                                f"the loop's seam (output frames 0..{n})"))
    rot = np.concatenate([rot_w, motion.rotations[n + 1:p + 1]])
    pos = np.concatenate([pos_w, motion.positions[n + 1:p + 1]])
    return motion.replace(rotations=rot, positions=pos)

"""Cross-fades between two clips over a window of frames played at the same time (no frame is replayed).

Rotations are slerped along the shortest arc and position channels interpolated linearly, with weights of
the second clip that rise from 0 to 1 over the window and ease in and out (zero slope at both ends).
The weights start as smoothstep (``3u^2 - 2u^3``) and are then reshaped so that no joint moves faster than
a speed limit (the larger of the two clips' maximum joint speed): where the two clips' poses are far apart
the fade slows down, where they agree it catches up (``seam_weights``).
"""

from __future__ import annotations

import numpy as np

from mocap.kinematics import forward_kinematics
from mocap.rotations import quat_slerp

__all__ = ["ease_weights", "crossfade", "joint_speeds", "seam_weights"]


def ease_weights(n: int) -> np.ndarray:
    """(n + 1,) smoothstep weights of the second clip over a seam window of ``n`` frame steps: 0 ... 1
    (``[1.]`` for n = 0, where the seam frame is the second clip's)."""
    if n <= 0:
        return np.ones(1)
    u = np.arange(n + 1) / n
    return u * u * (3.0 - 2.0 * u)


def crossfade(rot_a, pos_a, rot_b, pos_b, w):
    """Blend (K, J, 4) rotations and (K, P, 3) positions of two clips with weights (K,) of the second."""
    w = np.asarray(w, dtype=np.float64)
    rot = quat_slerp(rot_a, rot_b, np.broadcast_to(w[:, None], rot_a.shape[:2]))
    pos = pos_a + w[:, None, None] * (pos_b - pos_a)
    exact_a, exact_b = w == 0.0, w == 1.0  # keep the clips' own values bit for bit at the window's ends
    rot[exact_a], pos[exact_a] = rot_a[exact_a], pos_a[exact_a]
    rot[exact_b], pos[exact_b] = rot_b[exact_b], pos_b[exact_b]
    return rot, pos


def joint_speeds(skeleton, rot, pos, frame_time: float) -> np.ndarray:
    """(K - 1, J) speed of every joint's world position between consecutive frames (units per second)."""
    wp = forward_kinematics(skeleton, rot, pos)[1]
    return np.linalg.norm(np.diff(wp, axis=0), axis=-1) / frame_time


def _fit(allowed: np.ndarray, shape: np.ndarray) -> np.ndarray:
    """Steps (sum 1) as close to ``c * shape`` as ``allowed`` lets them be (best effort if it cannot)."""
    total = allowed.sum()
    if total <= 1.0:
        return allowed / total if total > 0 else shape
    lo, hi = 0.0, float(np.max(allowed / np.maximum(shape, 1e-300)))
    for _ in range(60):
        c = 0.5 * (lo + hi)
        lo, hi = (c, hi) if np.minimum(allowed, c * shape).sum() < 1.0 else (lo, c)
    steps = np.minimum(allowed, hi * shape)
    return steps / steps.sum()


_LIVE_STEP = 1e-6  # weight steps below this do not measure the fade's displacement (see seam_weights)


def seam_weights(skeleton, rot_a, pos_a, rot_b, pos_b, frame_time: float, limit: float,
                 iterations: int = 12):
    """(weights (N + 1,) of clip b, peak joint speed) over a window of N + 1 frames (rotations
    (N + 1, J, 4), positions (N + 1, P, 3) of both clips): no joint's world speed exceeds ``limit`` where
    that is possible (else the smallest peak found); smoothstep where the limit does not bind.

    Each round blends with the current weights and splits every joint's frame-to-frame displacement into
    the clips' own motion ``M`` (their displacements mixed with the weights) and the fade's ``T`` per unit
    of weight step; the largest step keeping ``|M + step T| <= limit * frame_time`` for all joints bounds
    each step, and the steps are refitted (as close to smoothstep's as the bounds let them be, sum 1).
    """
    n = rot_a.shape[0] - 1
    w = ease_weights(n)
    if n < 2:
        return w, 0.0
    shape = np.diff(w)
    pa = forward_kinematics(skeleton, rot_a, pos_a)[1]
    pb = forward_kinematics(skeleton, rot_b, pos_b)[1]
    da, db = np.diff(pa, axis=0), np.diff(pb, axis=0)
    reach = 0.995 * limit * frame_time  # aim a little below the limit: the bounds are linearised
    best, best_peak = w, np.inf
    fade = None
    for _ in range(iterations):
        rot, pos = crossfade(rot_a, pos_a, rot_b, pos_b, w)
        disp = np.diff(forward_kinematics(skeleton, rot, pos)[1], axis=0)  # (N, J, 3)
        peak = float(np.linalg.norm(disp, axis=-1).max()) / frame_time
        if peak < best_peak:
            best, best_peak = w, peak
        if peak <= limit:
            break
        steps = np.diff(w)
        mid = 0.5 * (w[1:] + w[:-1])[:, None, None]
        own = (1.0 - mid) * da + mid * db
        # the fade's displacement per unit weight step, measured on this round's steps. Where a step is
        # (nearly) 0 the measurement is rounding noise divided by ~0: keep the last round's there, else a
        # frame held back in one round reads as unconstrained in the next and the rounds oscillate
        # (overshooting the limit by ~1e-4 where a clip's own motion is at it).
        live = (steps > _LIVE_STEP)[:, None, None]
        measured = (disp - own) / np.where(live, steps[:, None, None], 1.0)
        fade = measured if fade is None else np.where(live, measured, fade)
        a = np.einsum("njk,njk->nj", fade, fade)
        b = np.einsum("njk,njk->nj", own, fade)
        c = np.einsum("njk,njk->nj", own, own) - reach * reach
        with np.errstate(divide="ignore", invalid="ignore"):
            root = (-b + np.sqrt(np.maximum(b * b - a * c, 0.0))) / a
        bound = np.where(a > 0, np.maximum(root, 0.0), np.inf)
        w = np.concatenate([[0.0], np.cumsum(_fit(np.minimum(bound.min(axis=1), 1.0), shape))])
        w[-1] = 1.0
    return best, best_peak

"""Cross-fades between two clips over a window of frames played at the same time (no frame is replayed).

Rotations are slerped along the shortest arc and position channels interpolated linearly, with weights of
the second clip that rise from 0 to 1 over the window and ease in and out (zero slope at both ends).
The weights start as smoothstep (``3u^2 - 2u^3``) and are then reshaped so that no joint moves faster than
a speed limit (the larger of the two clips' maximum joint speed): where the two clips' poses are far apart
the fade slows down, where they agree it catches up (``seam_weights``: fast linearised rounds, then, only
where they end above the limit, a search on the exact step speeds). Where no fade of the window's length
can stay under the limit (poses far apart, a short fade), the fade with the smallest peak found is used.
"""

from __future__ import annotations

import numpy as np

from mocap.kinematics import forward_kinematics
from mocap.rotations import quat_conj, quat_from_rotvec, quat_mul, quat_normalize, quat_slerp, quat_to_rotvec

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


_GRID = 24  # candidate weights per frame on each level of _search, besides smoothstep's and a few more
_LEVELS = 4  # levels: 1/23 apart on the first, each next one ~6 x finer in a band around the last path


def seam_weights(skeleton, rot_a, pos_a, rot_b, pos_b, frame_time: float, limit: float,
                 iterations: int = 12):
    """(weights (N + 1,) of clip b, peak joint speed) over a window of N + 1 frames (rotations
    (N + 1, J, 4), positions (N + 1, P, 3) of both clips): no joint's world speed exceeds ``limit`` where
    that is possible (else the smallest peak found); smoothstep where the limit does not bind.

    First, rounds of a fast fixed point: each round blends with the current weights and splits every
    joint's frame-to-frame displacement into the clips' own motion ``M`` (their displacements mixed with
    the weights) and the fade's ``T`` per unit of weight step; the largest step keeping
    ``|M + step T| <= limit * frame_time`` for all joints bounds each step, and the steps are refitted (as
    close to smoothstep's as the bounds let them be, sum 1). The bounds are linearised: where the blended
    pose itself moves faster than both clips at a constant weight (slerp and forward kinematics are not
    linear in the weight), or the limit cannot be met at all, the rounds can settle above it. Then (only
    then) ``_search`` finds the weights on exact, nonlinear step speeds, and the better result is kept.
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
        w = np.minimum(w, 1.0)  # the sum's rounding could put a weight 2e-16 above 1 (non-monotone)
        w[-1] = 1.0
    if best_peak <= limit:
        return best, best_peak
    found, found_peak = _search(skeleton, rot_a, pos_a, rot_b, pos_b, frame_time, limit, best)
    return (found, found_peak) if found_peak < best_peak else (best, best_peak)


def _window_speeds(skeleton, rot_a, pos_a, rot_b, pos_b, frame_time: float, values: np.ndarray,
                   joints: np.ndarray):
    """(N, G, G) peak speed of the ``joints`` (indices) over every step from weight ``values[t, i]`` at
    frame t to ``values[t + 1, k]`` at frame t + 1 (values (N + 1, G): each frame its own G weights),
    exactly as the blended window would move: the same arithmetic as `crossfade` (slerp's weight-free
    part, the relative rotations' logarithms, computed once), then forward kinematics of all (N + 1) G
    poses at once."""
    q0, q1 = quat_normalize(rot_a), quat_normalize(rot_b)
    log = quat_to_rotvec(quat_mul(quat_conj(q0), q1))[:, None]  # (N + 1, 1, J, 3)
    w = values[:, :, None]
    rot = quat_mul(q0[:, None], quat_from_rotvec(w[..., None] * log))  # = quat_slerp(q0, q1, w)
    pos = pos_a[:, None] + w[..., None] * (pos_b - pos_a)[:, None]
    rot = np.where((w == 0.0)[..., None], rot_a[:, None], rot)  # the clips' own values, as crossfade keeps
    rot = np.where((w == 1.0)[..., None], rot_b[:, None], rot)
    pos = np.where((w == 0.0)[..., None], pos_a[:, None], pos)
    pos = np.where((w == 1.0)[..., None], pos_b[:, None], pos)
    wp = forward_kinematics(skeleton, rot, pos)[1][..., joints, :]
    wp = np.moveaxis(wp, -1, 0).copy()  # (3, N + 1, G, J): components first
    n1, g = values.shape
    out = np.empty((n1 - 1, g, g))
    chunk = max(1, (1 << 21) // (g * g * len(joints)))  # frames per block: ~16 MB per (G, G, J) array
    for s in range(0, n1 - 1, chunk):  # blocks of frames, each one vectorised
        e = min(n1 - 1, s + chunk)
        sq = np.square(wp[0, s + 1:e + 1, None] - wp[0, s:e, :, None])  # (frames, G from, G to, J)
        for x in (1, 2):
            sq += np.square(wp[x, s + 1:e + 1, None] - wp[x, s:e, :, None])
        out[s:e] = sq.max(axis=-1)
    return np.sqrt(out) / frame_time


def _path(speeds, values, ease, cap):
    """Indices (N + 1,) of a non-decreasing path through the per-frame weights ``values`` (N + 1, G)
    (frame 0's are all 0, frame N's all 1) along the steps' ``speeds`` (N, G, G): with ``cap`` None the
    path whose fastest step is slowest; else the one closest to ``ease`` (sum of squares) among those
    with no step faster than ``cap``. Dynamic programming: one vectorised (G, G) update per frame."""
    n, g = speeds.shape[:2]
    allowed = values[1:, None, :] >= values[:-1, :, None]
    if cap is not None:
        allowed &= speeds <= cap
    cost = np.zeros(g)
    back = np.empty((n, g), dtype=np.intp)
    cols = np.arange(g)
    for t in range(n):
        total = np.maximum(cost[:, None], speeds[t]) if cap is None else np.repeat(cost[:, None], g, axis=1)
        total = np.where(allowed[t], total, np.inf)
        back[t] = total.argmin(axis=0)
        cost = total[back[t], cols]
        if cap is not None:
            cost = cost + (values[t + 1] - ease[t + 1]) ** 2
    idx = np.empty(n + 1, dtype=np.intp)
    idx[n] = int(np.argmin(cost))
    for t in range(n - 1, -1, -1):
        idx[t] = back[t, idx[t + 1]]
    return idx, float(cost[idx[n]])


def _search(skeleton, rot_a, pos_a, rot_b, pos_b, frame_time: float, limit: float, start: np.ndarray):
    """(weights, peak) from a search on exact step speeds: per frame a set of candidate weights (a grid,
    smoothstep's weight, ``start``'s), a path through them by dynamic programming, first the one whose
    fastest step is slowest (the smallest peak the candidates allow), then the one closest to smoothstep
    with no step faster than the limit (or that smallest peak, if it is above); the next level's
    candidates are a finer grid around that path (which stays among them, so each level's peak is at
    most the last's: never above the best fade on the first level's grid 0, 1/23, ..., 1, where that is
    above the limit). Where the limit is feasible only by a margin finer than the grids this can miss
    it; there the result is the smallest peak found.

    The step speeds are those of the joints that come within half of the limit in ``start``'s or
    smoothstep's fade (the others are rarely the fastest); a joint outside them that is faster than the
    path allows is added and the search run again."""
    n = rot_a.shape[0] - 1
    ease = ease_weights(n)
    keep = np.stack([ease, start], axis=1)
    fades = [crossfade(rot_a, pos_a, rot_b, pos_b, w) for w in (start, ease)]
    fastest = np.max([joint_speeds(skeleton, r, p, frame_time).max(axis=0) for r, p in fades], axis=0)
    active = fastest >= 0.5 * min(limit, fastest.max())
    best, best_peak = start, np.inf
    for _ in range(4):  # rounds of adding joints: rarely more than one
        joints = np.flatnonzero(active)
        grid = np.broadcast_to(np.linspace(0.0, 1.0, _GRID), (n + 1, _GRID))
        spacing = 1.0 / (_GRID - 1)
        path = None
        for _ in range(_LEVELS):
            cands = [grid, keep] if path is None else [grid, keep, path[:, None]]
            values = np.clip(np.concatenate(cands, axis=1), 0.0, 1.0)
            values[0], values[-1] = 0.0, 1.0
            speeds = _window_speeds(skeleton, rot_a, pos_a, rot_b, pos_b, frame_time, values, joints)
            idx, lowest = _path(speeds, values, ease, None)
            cap = max(limit, lowest)
            idx, _ = _path(speeds, values, ease, cap)
            path = values[np.arange(n + 1), idx]
            grid = path[:, None] + np.linspace(-2.0 * spacing, 2.0 * spacing, _GRID)
            spacing *= 4.0 / (_GRID - 1)
        rot, pos = crossfade(rot_a, pos_a, rot_b, pos_b, path)
        speed = joint_speeds(skeleton, rot, pos, frame_time).max(axis=0)
        if speed.max() < best_peak:
            best, best_peak = path, float(speed.max())
        missed = (speed > cap) & ~active
        if not missed.any():
            break
        active |= missed
    return best, best_peak

"""Warping a motion in time: speed, resample, timewarp, reverse.

``speed`` by default keeps every frame and changes the frame rate (exact). Otherwise the output is the input
sampled at new (fractional) source frames (``mocap.edit.interpolate``: rotations by slerp or a cubic,
positions by a cubic). Where that reads the input faster than its own rate (``resample`` to a lower rate,
``speed`` above 1 at a given rate, ``timewarp`` with ``lowpass`` where its map runs faster) the input is
first low-passed below the output's Nyquist frequency (a
zero-phase Butterworth of order 8 at 0.9 times the output's Nyquist frequency, on the rotations as
``mocap.edit.filters.butterworth`` does it) so fast detail does not alias into slow wobble, unless the plain
samples already hold everything the input has (it is their interpolant, as after resampling up from that
rate: then the frames come back exactly); ``lowpass=False`` skips it (``timewarp``: ``lowpass=True``
asks for it)."""

from __future__ import annotations

import math

import numpy as np

from mocap.edit.filters import butterworth, butterworth_rows
from mocap.edit.interpolate import check_method, sample, sample_lowpassed
from mocap.edit.markers import contiguous_runs
from mocap.edit.signals import MIN_CUTOFF_RATIO, butterworth_pad, check_cutoff, check_positive
from mocap.errors import UsageError
from mocap.motion import Motion

__all__ = ["speed", "resample", "timewarp", "reverse", "ANTIALIAS"]

ANTIALIAS = 0.9  # low-pass cutoff as a fraction of the output's Nyquist frequency
ANTIALIAS_ORDER = 8  # sharp: flat to 0.7 of the output's Nyquist (-0.1 dB), -16 dB at it, -40 dB at 1.2 times


def _antialias_cutoff(motion: Motion, step: float, lowpass: bool) -> float | None:
    """The anti-alias cutoff (Hz) for reading the motion ``step`` source frames per output frame, or None
    where no low-pass is needed (step <= 1, ``lowpass`` False, or under 3 frames)."""
    if not lowpass or step <= 1.0 + 1e-12 or motion.n_frames < 3:
        return None
    return _cutoff_for(motion.fps, step)


def _cutoff_for(fps: float, rate: float) -> float:
    """The anti-alias cutoff (Hz) for reading a take at ``fps`` ``rate`` times as fast (no lower than
    the filters take: at such rates the low-pass is the take's mean anyway)."""
    return check_cutoff(max(ANTIALIAS * fps / (2.0 * rate), fps * MIN_CUTOFF_RATIO * (1 + 1e-9)), fps)


_CHECK_ANGLE = 0.25  # degrees: how closely the output's interpolant must reproduce the input's rotations
_CHECK_DIST = 1e-4  # and positions (the skeleton's units: 0.1 mm in metres)
_CHECK_END = 12  # output frames at the end checked coarsely where the output ends before the input does
_TAIL_ANGLE, _TAIL_DIST = 1.0, 2e-3  # the coarse check (0.42 degrees and 0.59 mm at most on real takes)
_CHUNK = 4096  # output frames sampled and checked at a time (a take that needs the low-pass stops early)
_MARGIN = 48  # frames around a chunk: the splines' end effects there decay as 0.268^k (1e-27 at 48)


def _frames(motion: Motion, a: int, b: int) -> Motion:
    return motion.replace(rotations=motion.rotations[a:b], positions=motion.positions[a:b])


def _plain_if_faithful(motion: Motion, step: float, n: int, frame_time: float, method: str) -> Motion | None:
    """The motion sampled every ``step`` source frames (``n`` frames) without a low-pass, where those samples
    hold everything the input has: interpolating them (``method``) back at the input's frames gives the
    input within ``_CHECK_ANGLE`` degrees and ``_CHECK_DIST``, as after resampling up from that rate. Then
    the anti-alias low-pass could only lose detail (the content above the output's Nyquist frequency is
    the images of content below it, which the samples already hold). None otherwise.

    Chunk by chunk of output frames (with margins, so the result is the whole take's sampling up to
    rounding and quaternion sign), stopping at the first chunk that fails: a take that needs the low-pass
    pays for one chunk. Where the last output frame falls before the input's last frame (a take whose
    frame time was rounded, 0.0333333 s), the samples' spline ends with other end conditions than the
    input's: over the last ``_CHECK_END`` output frames' span the two differ by up to 0.4 degrees and
    0.6 mm on fast real takes (decaying as 0.268^k from the end), so there the check is coarse
    (``_TAIL_ANGLE``, ``_TAIL_DIST``: it still catches what would alias by degrees), and outputs shorter
    than 3 ``_CHECK_END`` frames are not taken plain."""
    f = motion.n_frames
    end = (n - 1) * step  # the input frame (fractional) of the last output sample
    tail = 0 if abs(end - (f - 1)) <= 1e-6 else _CHECK_END
    if n < 2 or (tail and n - 1 < 3 * tail):
        return None
    last = int(math.floor(end + 1e-9))  # the last input frame checked
    strict = int(math.floor((n - 1 - tail) * step + 1e-9))  # ... and the last one checked strictly
    dot_tol = (math.cos(math.radians(_CHECK_ANGLE) / 2.0), math.cos(math.radians(_TAIL_ANGLE) / 2.0))
    rots, poss = [], []
    for a in range(0, n, _CHUNK):
        b = min(n, a + _CHUNK)
        pa, pb = max(0, a - _MARGIN), min(n, b + _MARGIN)  # output frames sampled (the chunk and margins)
        lo = max(0, int(math.floor(pa * step)) - _MARGIN)
        hi = min(f, int(math.ceil((pb - 1) * step)) + 1 + _MARGIN)
        plain = sample(_frames(motion, lo, hi), np.arange(pa, pb) * step - lo, frame_time, method)
        rot = plain.rotations[a - pa:b - pa]
        if rots:  # each chunk's quaternions continue the last one's hemisphere
            rot = rot * np.where(np.einsum("jk,jk->j", rots[-1][-1], rot[0]) < 0, -1.0, 1.0)[:, None]
        rots.append(rot)
        poss.append(plain.positions[a - pa:b - pa])
        i0 = int(math.ceil(a * step - 1e-9))  # input frames that play within this chunk's span
        i1 = last if b == n else min(last, int(math.ceil(b * step - 1e-9)) - 1)
        if i1 < i0:
            continue
        back = sample(plain, np.arange(i0, i1 + 1) / step - pa, motion.frame_time, method)
        coarse = np.arange(i0, i1 + 1) > strict  # (frames,)
        dots = np.abs(np.einsum("fjk,fjk->fj", back.rotations, motion.rotations[i0:i1 + 1])).min(axis=1)
        if np.any(dots < np.where(coarse, dot_tol[1], dot_tol[0])):
            return None
        dist = np.abs(back.positions - motion.positions[i0:i1 + 1]).reshape(i1 + 1 - i0, -1).max(
            axis=1, initial=0.0)
        if np.any(dist > np.where(coarse, _TAIL_DIST, _CHECK_DIST)):
            return None
    return motion.replace(rotations=np.concatenate(rots), positions=np.concatenate(poss),
                          frame_time=frame_time)


def _sample_uniform(motion: Motion, step: float, n: int, frame_time: float, method: str,
                    lowpass: bool) -> Motion:
    """``n`` output frames, one every ``step`` source frames: low-passed where ``step`` reads the input
    faster than its rate (unless the plain samples already hold all of it, ``_plain_if_faithful``)."""
    src = np.arange(n) * step
    cutoff = _antialias_cutoff(motion, step, lowpass) if n > 1 else None  # one frame: nothing to alias
    if cutoff is None:
        return sample(motion, src, frame_time, method)
    plain = _plain_if_faithful(motion, step, n, frame_time, method)
    return plain if plain is not None else _lowpassed(motion, src, frame_time, cutoff, method)


def _lowpassed(motion: Motion, src: np.ndarray, frame_time: float, cutoff: float | None,
               method: str) -> Motion:
    """The motion low-passed at ``cutoff`` (the anti-alias filter; None: not filtered) and sampled at
    source frames ``src``. For the cubic the low-pass and the spline are fused (``sample_lowpassed``): the
    same result, two transposes fewer."""
    if cutoff is None:
        return sample(motion, src, frame_time, method)
    if method == "cubic" and motion.n_frames > 2:
        fn, mean_window = butterworth_rows(motion.fps, cutoff, ANTIALIAS_ORDER)
        return sample_lowpassed(motion, src, frame_time, fn, mean_window)
    return sample(butterworth(motion, cutoff, order=ANTIALIAS_ORDER), src, frame_time, method)


MAX_OUTPUT_FRAMES = 10_000_000  # the longest result (as the reconstruction's max_frames) ...
MAX_OUTPUT_VALUES = 1 << 28  # and the most numbers in it (2 GiB of float64), or the input's size if more


def _count(span: float, motion: Motion | None = None, what: str = "the result") -> int:
    """Output frames covering ``span`` output frame steps (a step beyond the last frame is not taken); with
    ``motion``, a UsageError where that many frames of its joints would be more than the limits."""
    if not math.isfinite(span) or span > 1e15:
        span = 1e15
    n = int(math.floor(span + 1e-6)) + 1
    if motion is not None:
        per_frame = motion.rotations.shape[1] * 4 + motion.positions.shape[1] * 3
        values = n * per_frame
        if n > max(MAX_OUTPUT_FRAMES, motion.n_frames) or values > max(MAX_OUTPUT_VALUES,
                                                                         motion.n_frames * per_frame):
            raise UsageError(f"{what} would have {n:,} frames ({values * 8 / 2**30:,.1f} GiB): at most "
                             f"{MAX_OUTPUT_FRAMES:,} frames and {MAX_OUTPUT_VALUES * 8 / 2**30:.0f} GiB")
    return n


def speed(motion: Motion, factor: float, method: str = "cubic", lowpass: bool = True, *,
          fps: float | str | None = None) -> Motion:
    """Played ``factor`` times as fast (2: half the duration; 0.5: twice).

    By default every frame is kept and the frame rate multiplied by ``factor`` (exact and lossless:
    ``speed 2`` then ``speed 0.5`` gives the take back bit for bit). With ``fps`` (a rate, or ``"same"`` for
    the input's) the sped-up motion is sampled at that rate instead, as ``resample`` does it: low-passed
    where that reads the input faster than its own rate."""
    factor = check_positive(factor, "--factor", "a positive number (2 plays twice as fast, 0.5 half as fast)")
    check_method(method)
    if fps is None:
        if not math.isfinite(motion.fps * factor):
            raise UsageError(f"--factor {factor:g} gives a frame rate of {motion.fps * factor:g} fps: it "
                             "must be finite")
        return motion.replace(rotations=motion.rotations.copy(), positions=motion.positions.copy(),
                              frame_time=motion.frame_time / factor)
    if isinstance(fps, str) and fps.strip().lower() == "same":  # exactly the input's frame time
        step, frame_time = factor, motion.frame_time
    else:
        out_fps = check_positive(fps, "--fps", "a positive frame rate in frames per second, or same")
        step, frame_time = factor * motion.fps / out_fps, 1.0 / out_fps  # source frames per output frame
    n = _count((motion.n_frames - 1) / step, motion, f"speed {factor:g} at {1 / frame_time:g} fps")
    return _sample_uniform(motion, step, n, frame_time, method, lowpass)


def resample(motion: Motion, fps: float, method: str = "cubic", lowpass: bool = True) -> Motion:
    """The same motion at ``fps`` frames per second (same duration, up to a fraction of a frame)."""
    fps = check_positive(fps, "--fps", "a positive frame rate in frames per second")
    check_method(method)
    step = (1.0 / fps) / motion.frame_time  # source frames per output frame
    n = _count((motion.n_frames - 1) / step, motion, f"resample --fps {fps:g}")
    return _sample_uniform(motion, step, n, 1.0 / fps, method, lowpass)


def timewarp(motion: Motion, keys, method: str = "cubic", lowpass: bool = False) -> Motion:
    """Retimed so that source frame ``s`` plays at output frame ``d`` for each key ``(s, d)`` (fractional
    frames allowed): the map from output to source time is the monotone piecewise-cubic (PCHIP) through the
    keys, starting at (0, 0) and, after the last key, going on at normal speed to the last frame (so each
    key's source pose plays exactly at its time). ``lowpass``: where the map reads the input faster than
    its rate, low-pass it as ``speed`` at that rate would (``_sample_warped``; key poses in fast stretches
    are then the low-passed poses; about 2.3 times the time)."""
    from scipy.interpolate import PchipInterpolator

    check_method(method)
    last = motion.n_frames - 1
    pairs = sorted((float(s), float(d)) for s, d in keys)
    if not pairs:
        raise UsageError("--key is needed at least once: SOURCE=TARGET, e.g. 2s=3s (frames or seconds)")
    for s, d in pairs:
        if not (0 <= s <= last) or not (d >= 0) or not math.isfinite(d):
            raise UsageError(f"--key {_f(s)}={_f(d)}: the source time must be a frame in 0..{last} and the "
                             "target time a frame >= 0")
    if pairs[0][0] == 0 and pairs[0][1] != 0:
        raise UsageError(f"--key 0={_f(pairs[0][1])}: the first frame plays at 0 (use the target times of "
                         "later keys to delay it)")
    if pairs[0][0] > 0:
        pairs.insert(0, (0.0, 0.0))
    if pairs[-1][0] < last:
        pairs.append((float(last), pairs[-1][1] + last - pairs[-1][0]))
    src = np.array([p[0] for p in pairs])
    dst = np.array([p[1] for p in pairs])
    bad = np.flatnonzero((np.diff(src) <= 0) | (np.diff(dst) <= 0))
    if bad.size:
        i = int(bad[0])
        raise UsageError(f"--key: source and target times must both increase; "
                         f"{_f(src[i + 1])}={_f(dst[i + 1])} follows {_f(src[i])}={_f(dst[i])}")
    n = _count(dst[-1], motion, f"timewarp to {_f(dst[-1])} frames")
    warp = PchipInterpolator(dst, src)
    out_frames = np.arange(n, dtype=np.float64)
    at = np.clip(warp(out_frames), 0, last)
    if not lowpass or motion.n_frames < 3:
        return sample(motion, at, motion.frame_time, method)
    return _sample_warped(motion, at, warp.derivative()(out_frames), method)


_LEVEL_STEP = math.sqrt(2.0)  # rates of the anti-alias levels of timewarp: 1, 1.41, 2, 2.83, ...
_LEVEL_FADE = 1.1  # each level fades in over rates L to 1.1 L (from the level below)


def _at(motion: Motion, src: np.ndarray, rate: float, method: str) -> tuple[np.ndarray, np.ndarray]:
    """(rotations, positions) at the increasing source frames ``src`` of the motion, low-passed for reading
    it ``rate`` times as fast (none for a rate of 1). Only the source frames around ``src`` are read, with
    margins where the filter's and the spline's end effects have died out (the Butterworth's padding,
    below 1e-14, and 48 frames)."""
    if rate <= 1.0:
        cutoff, margin = None, 48
    else:
        cutoff = _cutoff_for(motion.fps, rate)
        margin = butterworth_pad(motion.fps, cutoff, ANTIALIAS_ORDER) + 48  # its transient dies out there
    lo = max(0, int(math.floor(src[0])) - margin)
    hi = min(motion.n_frames, int(math.ceil(src[-1])) + 1 + margin)
    m = _lowpassed(_frames(motion, lo, hi), src - lo, motion.frame_time, cutoff, method)
    return m.rotations, m.positions


def _nlerp(r0: np.ndarray, r1: np.ndarray, w: np.ndarray) -> np.ndarray:
    """Normalised linear blend of nearby unit quaternions (K, J, 4), weights (K,) of ``r1``: two levels of
    ``_sample_warped`` differ by fine detail, far below a radian, where this is slerp to O(angle^3)."""
    sign = np.where(np.einsum("kjc,kjc->kj", r0, r1) < 0, -1.0, 1.0)
    r = r1 * (sign * w[:, None])[..., None]
    r += r0 * (1.0 - w)[:, None, None]
    r /= np.linalg.norm(r, axis=-1, keepdims=True)
    same = (r0 == r1).all(axis=-1)  # a joint both levels agree on (a constant one) keeps its value exactly
    r[same] = r0[same]
    return r


def _sample_warped(motion: Motion, src: np.ndarray, rate: np.ndarray, method: str) -> Motion:
    """The motion at source frames ``src`` (K,) read at ``rate`` (K,) source frames per output frame,
    low-passed where the rate is above 1: levels of the anti-alias filter for rates 1 (none), 1.41, 2,
    2.83, ... up to the largest rate; a frame whose rate is in (L_prev, L] takes level L, faded in from
    the level below over rates L_prev to 1.1 L_prev (weights linear in log rate: the detail fades out as
    the motion speeds up, no pop). So a frame is filtered at least as much as its rate needs (at most a
    factor 1.41 more), except in the fades. Each level is computed only over the frames that use it."""
    k_out = src.size
    top = float(rate.max(initial=0.0))
    if top <= 1.0 + 1e-9:
        return sample(motion, src, motion.frame_time, method)
    levels = [1.0]
    while levels[-1] * _LEVEL_STEP < top * (1.0 - 1e-9):
        levels.append(levels[-1] * _LEVEL_STEP)
    levels = np.array([*levels, top])
    v = np.clip(rate, 1.0, top)
    own = np.searchsorted(levels, v, side="left")  # the frame's level: levels[own - 1] < v <= levels[own]
    below = levels[np.maximum(own - 1, 0)]
    fade = np.where(own > 0, np.clip(np.log(v / below) / math.log(_LEVEL_FADE), 0.0, 1.0), 1.0)
    rot = np.empty((k_out,) + motion.rotations.shape[1:])
    pos = np.empty((k_out,) + motion.positions.shape[1:])
    for j in range(levels.size):
        # this level's own frames, and the frames of the next level fading in from it
        for a, b in contiguous_runs((own == j) | ((own == j + 1) & (fade < 1.0))):
            r, p = _at(motion, src[a:b], float(levels[j]), method)
            # own frames take this level, and so (for now) do the next level's frames fading in from it;
            # own frames still fading in blend it with the level below, stored there on the last pass
            blend = np.flatnonzero((own[a:b] == j) & (fade[a:b] < 1.0))
            if blend.size:
                i, w = blend + a, fade[a:b][blend]
                rot_i = _nlerp(rot[i], r[blend], w)
                pos_i = pos[i] + w[:, None, None] * (p[blend] - pos[i])
            rot[a:b], pos[a:b] = r, p
            if blend.size:
                rot[i], pos[i] = rot_i, pos_i
    return Motion(motion.skeleton, rot, pos, motion.frame_time)


def reverse(motion: Motion) -> Motion:
    """The motion played backwards (exact: frames in reverse order)."""
    return motion.replace(rotations=motion.rotations[::-1].copy(), positions=motion.positions[::-1].copy())


def _f(x: float) -> str:
    return f"{x:g}"

"""Warping a motion in time: speed, resample, timewarp, reverse.

The output is the input sampled at new (fractional) source frames (``mocap.edit.interpolate``: rotations by
slerp or a cubic, positions by a cubic). Where that reads the input faster than its own rate (``speed``
above 1, ``resample`` to a lower rate) the input is first low-passed below the output's Nyquist frequency
(a zero-phase Butterworth of order 8 at 0.9 times the output's Nyquist frequency, on the rotations as
``mocap.edit.filters.butterworth`` does it) so fast detail does not alias into slow wobble;
``lowpass=False`` skips it (then resampling up and back down returns the frames exactly).
"""

from __future__ import annotations

import math

import numpy as np

from mocap.edit.filters import butterworth, butterworth_rows
from mocap.edit.interpolate import check_method, sample, sample_lowpassed
from mocap.edit.signals import check_cutoff, check_positive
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
    return check_cutoff(ANTIALIAS * motion.fps / (2.0 * step), motion.fps)


def _sample(motion: Motion, src: np.ndarray, frame_time: float, method: str, step: float,
            lowpass: bool) -> Motion:
    """The motion, low-passed where ``step`` calls for it, sampled at source frames ``src``. For the cubic
    the low-pass and the spline are fused (``sample_lowpassed``): the same result, two transposes fewer."""
    cutoff = _antialias_cutoff(motion, step, lowpass)
    if cutoff is None:
        return sample(motion, src, frame_time, method)
    if method == "cubic":
        fn, mean_window = butterworth_rows(motion.fps, cutoff, ANTIALIAS_ORDER)
        return sample_lowpassed(motion, src, frame_time, fn, mean_window)
    return sample(butterworth(motion, cutoff, order=ANTIALIAS_ORDER), src, frame_time, method)


def _count(span: float) -> int:
    """Output frames covering ``span`` output frame steps (a step beyond the last frame is not taken)."""
    return int(math.floor(span + 1e-6)) + 1


def speed(motion: Motion, factor: float, method: str = "cubic", lowpass: bool = True) -> Motion:
    """Played ``factor`` times as fast at the same frame rate (2: half the duration; 0.5: twice)."""
    factor = check_positive(factor, "--factor", "a positive number (2 plays twice as fast, 0.5 half as fast)")
    check_method(method)
    n = _count((motion.n_frames - 1) / factor)
    src = np.arange(n) * factor
    return _sample(motion, src, motion.frame_time, method, factor, lowpass)


def resample(motion: Motion, fps: float, method: str = "cubic", lowpass: bool = True) -> Motion:
    """The same motion at ``fps`` frames per second (same duration, up to a fraction of a frame)."""
    fps = check_positive(fps, "--fps", "a positive frame rate in frames per second")
    check_method(method)
    step = (1.0 / fps) / motion.frame_time  # source frames per output frame
    n = _count((motion.n_frames - 1) / step)
    return _sample(motion, np.arange(n) * step, 1.0 / fps, method, step, lowpass)


def timewarp(motion: Motion, keys, method: str = "cubic") -> Motion:
    """Retimed so that source frame ``s`` plays at output frame ``d`` for each key ``(s, d)`` (fractional
    frames allowed): the map from output to source time is the monotone piecewise-cubic (PCHIP) through the
    keys, starting at (0, 0) and, after the last key, going on at normal speed to the last frame."""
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
    warp = PchipInterpolator(dst, src)
    n = _count(dst[-1])
    return sample(motion, np.clip(warp(np.arange(n, dtype=np.float64)), 0, last), motion.frame_time, method)


def reverse(motion: Motion) -> Motion:
    """The motion played backwards (exact: frames in reverse order)."""
    return motion.replace(rotations=motion.rotations[::-1].copy(), positions=motion.positions[::-1].copy())


def _f(x: float) -> str:
    return f"{x:g}"

"""One-dimensional filters applied to every row of a (C, F) array along its last (frames) axis.

All are zero-phase (no lag) and treat the ends by point reflection about the end samples (``2 x[0] -
x[k]``), so a linear trend (a walking root) passes unchanged and a constant stays constant.

- ``butterworth``: ``scipy.signal.butter`` low-pass run forward and backward (``sosfiltfilt``): the gain is
  the square of the Butterworth gain (-6 dB at the cutoff, twice the order's roll-off in dB). Rows of at
  least ``_FFT_MIN`` frames are filtered as the product by that gain in the frequency domain instead (the
  same odd extension, then the end values; ``zero_phase_fft``): the same result to about 1e-12 of the
  signal, in a time independent of the order.
- ``savgol``: Savitzky-Golay smoothing (a least-squares polynomial of ``polyorder`` over ``window`` frames;
  at the ends the polynomial fitted to the first / last window).
- ``gaussian``: convolution with a Gaussian of standard deviation ``sigma`` frames (truncated at 4 sigma).
- ``despike``: a Hampel filter: samples further than ``threshold`` robust standard deviations (1.4826 x the
  median absolute deviation within the window) from the running median over ``window`` frames are replaced
  by that median (on a locally monotone stretch the median is the sample itself: nothing changes);
  ``threshold = 0`` is the plain running median.
  Windows of 3 and 5 frames are sorted by a sorting network in one fused pass (compiled, in registers:
  ``mocap.edit._jit.despike_rows``; without numba ``_despike_sorted``, bit for bit the same); wider ones
  select the median and the median absolute deviation with selection networks.
"""

from __future__ import annotations

import math

import numpy as np

from mocap.edit._kernels import odd_pad
from mocap.errors import UsageError

__all__ = ["check_cutoff", "check_order", "check_window", "check_positive", "savgol_min_window",
           "butterworth", "butterworth_sos", "butterworth_pad", "butterworth_gain2", "zero_phase_fft",
           "savgol", "gaussian", "despike", "running_median"]


def check_positive(value, option: str, what: str = "a positive number") -> float:
    try:
        v = float(value)
    except (TypeError, ValueError):
        v = float("nan")
    if isinstance(value, bool) or not (math.isfinite(v) and v > 0):
        raise UsageError(f"{option} must be {what}, got {value!r}")
    return v


def check_cutoff(cutoff, fps: float, option: str = "--cutoff") -> float:
    nyquist = fps / 2.0
    try:
        c = float(cutoff)
    except (TypeError, ValueError):
        c = float("nan")
    if isinstance(cutoff, bool) or not (math.isfinite(c) and 0 < c < nyquist):
        raise UsageError(f"{option} must be a frequency in Hz between 0 and {nyquist:.6g} (the Nyquist "
                         f"frequency, half of {fps:.6g} fps), exclusive, got {cutoff!r}")
    if c < fps * MIN_CUTOFF_RATIO:  # a period of over a million frames: its windows would not fit in memory
        raise UsageError(f"{option} {c:g} Hz is too low: at least {fps * MIN_CUTOFF_RATIO:.3g} Hz (a period "
                         f"of at most {1 / MIN_CUTOFF_RATIO:,.0f} frames at {fps:.6g} fps)")
    return c


MIN_CUTOFF_RATIO = 1e-6  # the lowest cutoff, as a fraction of the frame rate
MAX_SIGMA = 1e6  # the widest Gaussian (frames): its kernel has 8 sigma + 1 taps


def check_sigma(sigma, option: str = "--sigma") -> float:
    s = check_positive(sigma, option, "a positive number of frames (or seconds, '0.02s')")
    if s > MAX_SIGMA:
        raise UsageError(f"{option} must be at most {MAX_SIGMA:,.0f} frames, got {sigma!r}")
    return s


def check_order(order, option: str = "--order") -> int:
    if isinstance(order, bool) or not isinstance(order, (int, np.integer)) or not 1 <= order <= 8:
        raise UsageError(f"{option} must be a whole number from 1 to 8, got {order!r}")
    return int(order)


def check_window(window, option: str = "--window", minimum: int = 3, n_frames: int | None = None) -> int:
    top = f"{n_frames if n_frames % 2 else n_frames - 1}" if n_frames else "the motion's frames"
    if (isinstance(window, bool) or not isinstance(window, (int, np.integer)) or window < minimum
            or window % 2 == 0 or (n_frames is not None and window > n_frames)):
        raise UsageError(f"{option} must be an odd number of frames from {minimum} to {top}, got {window!r}")
    return int(window)


def savgol_min_window(polyorder: int) -> int:
    """The shortest odd Savitzky-Golay window longer than ``polyorder`` (and at least 3)."""
    return max(3, polyorder + 1 if polyorder % 2 == 0 else polyorder + 2)


_FFT_MIN = 1024  # frames from which the zero-phase filters run as a product in the frequency domain


def butterworth_pad(fps: float, cutoff: float, order: int) -> int:
    """Samples of odd reflection at each end for the Butterworth: enough for the filter's slowest digital
    pole to decay below 1e-14 (and at least 3 order fps / cutoff samples and scipy's default), so the
    start-up transient of a trend dies out before the signal begins. Near the Nyquist frequency the poles
    approach -1 and this is longer than the analog time constants suggest."""
    from scipy.signal import butter

    _, poles, _ = butter(order, cutoff, fs=fps, output="zpk")
    slowest = float(np.abs(poles).max())
    decay = math.ceil(math.log(1e-14) / math.log(slowest)) if 0 < slowest < 1 else 0
    return max(3 * (2 * ((order + 1) // 2) + 1), int(math.ceil(3.0 * order * fps / cutoff)), decay)


def butterworth_gain2(n_fft: int, fps: float, cutoff: float, order: int) -> np.ndarray:
    """|H|^2 of scipy's digital Butterworth low-pass (``butter``: the analog prototype by the bilinear
    transform with pre-warping) at the ``n_fft // 2 + 1`` frequencies of a real FFT of length ``n_fft``:
    ``1 / (1 + (tan(w / 2) / tan(pi cutoff / fps)) ^ (2 order))``, the gain of ``sosfiltfilt``."""
    w = np.arange(n_fft // 2 + 1) * (np.pi / n_fft)  # half the angular frequency of each bin
    with np.errstate(over="ignore", divide="ignore"):
        ratio = np.tan(w) / math.tan(math.pi * cutoff / fps)
        if n_fft % 2 == 0:
            ratio[-1] = np.inf  # Nyquist: tan(pi / 2)
        return 1.0 / (1.0 + ratio ** (2 * order))


def zero_phase_fft(x: np.ndarray, pad: int, gain) -> np.ndarray:
    """Rows of ``x`` (..., F) filtered by a real, even frequency response ``gain(n_fft)`` ((n_fft // 2 + 1,))
    as one product in the frequency domain. Each row is extended by ``pad`` samples of point reflection at
    both ends (as ``sosfiltfilt``'s odd extension) and then by its end values up to a fast FFT length, so
    the circular convolution sees what ``sosfiltfilt`` assumes beyond its padding (constants); ``pad``
    must cover the filter's impulse response."""
    import scipy.fft

    n = x.shape[-1]
    rows = x.reshape(-1, n)
    n_fft = scipy.fft.next_fast_len(n + 2 * pad + 2, real=True)
    buf = np.empty((rows.shape[0], n_fft))
    base = rows[:, :1].copy()  # filtered relative to the first value: less rounding, a constant stays exact
    np.subtract(rows, base, out=buf[:, pad:pad + n])
    mid = buf[:, pad:pad + n]
    buf[:, :pad] = -mid[:, pad:0:-1]
    buf[:, pad + n:n + 2 * pad] = 2.0 * mid[:, -1:] - mid[:, -2:-pad - 2:-1]
    fill = n + 2 * pad
    half = fill + (n_fft - fill) // 2
    buf[:, fill:half] = buf[:, fill - 1:fill]  # after the right end: its last value
    buf[:, half:] = buf[:, :1]  # before the left end (circularly): its first value
    spec = scipy.fft.rfft(buf, axis=-1, overwrite_x=True)
    spec *= gain(n_fft)
    y = scipy.fft.irfft(spec, n_fft, axis=-1, overwrite_x=True)[:, pad:pad + n]
    y += base
    return y.reshape(x.shape)


def butterworth(x: np.ndarray, fps: float, cutoff: float, order: int = 4) -> np.ndarray:
    """Zero-phase Butterworth low-pass of the rows of ``x`` (..., F) sampled at ``fps``: ``sosfiltfilt``
    with odd padding of ``butterworth_pad`` samples. Rows of at least ``_FFT_MIN`` frames (and longer than
    the padding) are filtered as the product by ``|H|^2`` in the frequency domain instead, which gives the
    same result (to about 1e-12 of the signal's range) in a time independent of the order."""
    n = x.shape[-1]
    if n < 2:
        return x.copy()
    pad = butterworth_pad(fps, cutoff, order)
    if n >= _FFT_MIN and n - 1 >= pad:
        return zero_phase_fft(x, pad, lambda n_fft: butterworth_gain2(n_fft, fps, cutoff, order))
    return butterworth_sos(x, fps, cutoff, order)


def butterworth_sos(x: np.ndarray, fps: float, cutoff: float, order: int = 4) -> np.ndarray:
    """The zero-phase Butterworth by ``scipy.signal.sosfiltfilt`` (the reference; used for short rows)."""
    from scipy.signal import butter, sosfiltfilt

    n = x.shape[-1]
    if n < 2:
        return x.copy()
    sos = butter(order, cutoff, fs=fps, output="sos")
    pad = min(n - 1, butterworth_pad(fps, cutoff, order))
    return sosfiltfilt(sos, x, axis=-1, padtype="odd", padlen=pad)


def savgol(x: np.ndarray, window: int, polyorder: int = 3) -> np.ndarray:
    """Savitzky-Golay smoothing of the rows of ``x`` (..., F); ``window`` odd, <= F, > ``polyorder``."""
    from scipy.signal import savgol_filter

    return savgol_filter(x, window, polyorder, axis=-1, mode="interp")


def gaussian(x: np.ndarray, sigma: float) -> np.ndarray:
    """Gaussian smoothing of the rows of ``x`` (..., F), standard deviation ``sigma`` frames."""
    from scipy.ndimage import gaussian_filter1d

    n = x.shape[-1]
    radius = int(4.0 * sigma + 0.5)
    pad = min(n - 1, radius)
    y = gaussian_filter1d(odd_pad(x, pad), sigma, axis=-1, mode="nearest", truncate=4.0)
    return y[..., pad:pad + n] if pad > 0 else y


def _median3(a, b, c, buf):
    lo, hi = buf[0], buf[1]
    np.minimum(a, b, out=lo)
    np.maximum(a, b, out=hi)
    np.minimum(hi, c, out=hi)
    return np.maximum(lo, hi, out=lo)


def _median5(a, b, c, d, e, buf):
    """Median of five arrays with 10 min / max operations (Devillard's opt_med5, the unused halves of its
    compare-exchanges dropped)."""
    p0, p1, p3, p4, p2 = buf[0], buf[1], buf[2], buf[3], buf[4]
    np.minimum(a, b, out=p0)
    np.maximum(a, b, out=p1)
    np.minimum(d, e, out=p3)
    np.maximum(d, e, out=p4)
    np.maximum(p0, p3, out=p3)
    np.minimum(p1, p4, out=p1)
    np.maximum(p1, c, out=p2)
    np.minimum(p1, c, out=p1)
    np.minimum(p2, p3, out=p2)
    return np.maximum(p1, p2, out=p1)


def _median_sorted(vals, buf):
    """Median of an odd number of arrays by odd-even transposition sort (modifies ``vals``' arrays)."""
    w = len(vals)
    vals = [v.copy() for v in vals]
    lo = buf[0]
    for r in range(w):
        for i in range(r % 2, w - 1, 2):
            a, b = vals[i], vals[i + 1]
            np.minimum(a, b, out=lo)
            np.maximum(a, b, out=b)
            vals[i], lo = lo, a
    return vals[w // 2]


def _window_median(flat: np.ndarray, w: int, centre: np.ndarray | None = None) -> np.ndarray:
    """For each start i, the median of ``flat[i:i + w]`` (or of ``|flat[i + k] - centre[i]|``), over
    cache-sized pieces (w odd, small: selection networks for 3 and 5, a sorting network above)."""
    m = flat.size - w + 1
    out = np.empty(m)
    piece = 16384
    buf = np.empty((5, piece))
    dev = np.empty((w, piece)) if centre is not None else None
    for s in range(0, m, piece):
        e = min(m, s + piece)
        n = e - s
        if centre is None:
            vals = [flat[s + k:e + k] for k in range(w)]
        else:
            vals = []
            for k in range(w):
                d = dev[k, :n]
                np.subtract(flat[s + k:e + k], centre[s:e], out=d)
                np.abs(d, out=d)
                vals.append(d)
        b = buf[:, :n]
        if w == 3:
            out[s:e] = _median3(*vals, b)
        elif w == 5:
            out[s:e] = _median5(*vals, b)
        else:
            out[s:e] = _median_sorted(vals, b)
    return out


def _windows(x: np.ndarray, window: int):
    """(h, w, flat, rows, stride): the rows of ``x`` (..., F), each extended by ``h = window // 2`` (at most
    F - 1) frames of point reflection, laid end to end; window i of a row starts at ``row * stride + i``."""
    n = x.shape[-1]
    h = min(window // 2, n - 1)
    xp = odd_pad(x, h)
    return h, 2 * h + 1, np.ascontiguousarray(xp).reshape(-1), xp.shape[:-1], n + 2 * h


def _unflat(values: np.ndarray, rows, stride: int, n: int) -> np.ndarray:
    """(rows..., n) view of the first n of every ``stride`` values (the windows starting in each row's own
    frames; ``values`` is one per window start, ``rows * stride - 2 h`` of them): no copy."""
    from numpy.lib.stride_tricks import as_strided

    rows = tuple(int(r) for r in rows)
    strides, step = [], stride * values.itemsize
    for r in reversed(rows):  # rows laid end to end, ``stride`` values apart
        strides.insert(0, step)
        step *= r
    return as_strided(values, shape=rows + (n,), strides=tuple(strides) + (values.itemsize,))


def running_median(x: np.ndarray, window: int) -> np.ndarray:
    """Median over ``window`` (odd) frames centred on each frame of the rows of ``x`` (..., F)."""
    n = x.shape[-1]
    h, w, flat, rows, stride = _windows(x, window)
    if h <= 0:
        return x.copy()
    jit = _jit(w)
    if jit is not None:
        out = np.empty(x.shape[:-1] + (n,))
        jit.median_rows(flat.reshape(-1, stride), w, out.reshape(-1, n))
        return out
    if w > 15:
        from scipy.ndimage import median_filter

        xp = flat.reshape(tuple(rows) + (stride,))
        return median_filter(xp, size=w, axes=(xp.ndim - 1,), mode="nearest")[..., h:h + n]
    return _unflat(_window_median(flat, w), rows, stride, n)


# Knuth's 9-comparator sorting network for 5 values (3 for 3 values).
_SORT_NETWORK = {3: ((0, 1), (1, 2), (0, 1)),
                 5: ((0, 1), (3, 4), (2, 4), (2, 3), (0, 3), (0, 2), (1, 4), (1, 3), (1, 2))}


def _despike_sorted(flat: np.ndarray, w: int, threshold: float) -> np.ndarray:
    """The Hampel filter for windows of 3 or 5, fused in cache-sized pieces: for each window start i the
    window's values sorted by a sorting network; the median is the middle one, and the median absolute
    deviation follows from the sorted values without a second selection (the deviations of the sorted
    values below and above the median are each sorted: for 5, the third smallest of {0, s2 - s1, s2 - s0,
    s3 - s2, s4 - s2} is min(max(s2 - s1, s3 - s2), min(s2 - s0, s4 - s2))). Returns the output for the
    centre sample ``flat[i + w // 2]`` of every window."""
    h = w // 2
    m = flat.size - w + 1
    out = np.empty(m)
    piece = 16384
    bufs = np.empty((w + 1, piece))
    a_, b_ = np.empty(piece), np.empty(piece)
    scale = threshold * 1.4826
    for s in range(0, m, piece):
        e = min(m, s + piece)
        k = e - s
        v = [bufs[j, :k] for j in range(w)]
        for j in range(w):
            np.copyto(v[j], flat[s + j:e + j])
        tmp = bufs[w, :k]
        for i, j in _SORT_NETWORK[w]:
            np.minimum(v[i], v[j], out=tmp)
            np.maximum(v[i], v[j], out=v[j])
            v[i], tmp = tmp, v[i]
        med = v[h]
        a, b = a_[:k], b_[:k]
        if w == 5:
            np.subtract(med, v[1], out=a)
            np.subtract(v[3], med, out=b)
            np.maximum(a, b, out=a)
            np.subtract(med, v[0], out=b)
            np.subtract(v[4], med, out=tmp)
            np.minimum(b, tmp, out=b)
            np.minimum(a, b, out=a)  # the median absolute deviation
        else:
            np.subtract(med, v[0], out=a)
            np.subtract(v[2], med, out=b)
            np.minimum(a, b, out=a)
        a *= scale
        centre = flat[s + h:e + h]
        np.subtract(centre, med, out=b)
        np.abs(b, out=b)  # the deviation of the sample from the median
        spike = (b > a) & (b > 0)
        dst = out[s:e]
        np.copyto(dst, centre)
        np.copyto(dst, med, where=spike)
    return out


def _jit(w: int):
    """The compiled kernels for windows of 3 or 5 frames (sorting networks in registers), else None."""
    if w not in _SORT_NETWORK:
        return None
    from mocap.edit._kernels import jit

    return jit()


def despike(x: np.ndarray, window: int = 5, threshold: float = 3.0) -> np.ndarray:
    """Rows of ``x`` (..., F) with spikes replaced by the running median (a Hampel filter): a sample is a
    spike when it is further from the median of its window than ``threshold`` times 1.4826 x the median
    absolute deviation of the window's samples from that median. ``threshold = 0``: the running median."""
    n = x.shape[-1]
    h, w, flat, rows, stride = _windows(x, window)
    if h <= 0:
        return x.copy()
    jit = _jit(w) if threshold > 0 else None
    if jit is not None:
        out = np.empty(x.shape[:-1] + (n,))
        jit.despike_rows(flat.reshape(-1, stride), w, threshold * 1.4826, out.reshape(-1, n))
        return out
    if threshold > 0 and w in _SORT_NETWORK:
        return _unflat(_despike_sorted(flat, w, threshold), rows, stride, n)
    if w > 15:
        med = running_median(x, window)
        med_flat = np.zeros(flat.size)
        med_flat.reshape(tuple(rows) + (stride,))[..., :n] = med
        med_flat = med_flat[:flat.size - w + 1]
    else:
        med_flat = _window_median(flat, w)
        med = _unflat(med_flat, rows, stride, n)
    if threshold == 0:
        return med
    mad = _unflat(_window_median(flat, w, med_flat), rows, stride, n)
    dev = np.abs(x - med)
    return np.where((dev > threshold * 1.4826 * mad) & (dev > 0), med, x)

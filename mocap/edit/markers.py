"""Filtering marker trajectories: (F, M, 3) float arrays of marker positions with NaN where a marker is
not seen, and a frame rate. Each marker is filtered separately on each contiguous run of frames where it
is seen (all three coordinates finite), so a filter never reaches across a gap; gaps stay NaN.

The filters are those of ``mocap.edit.signals`` with the same options as for motions. A run shorter than a
filter needs is handled with what fits (a shorter Savitzky-Golay or median window, a shorter reflection for
the Butterworth filter); a single-frame run is kept as it is; those few lengths are filtered a length at a
time. Longer runs of every marker are filtered together in classes of similar length (4 per doubling), each
run laid out in a row of its class's length with its own end padding (``_bucketed``; compiled layout and
write-back, ``mocap.edit._jit.gather_runs`` / ``scatter_runs``), so the Python loop is over a few dozen
classes, not over runs, and the results are the run's own (to ~1e-14). Without numba every length is
filtered on its own (numpy's gathers for the layout cost more than they save).

`filter_marker_take` does the same on a `Markers` take (with the command line's option names and times in
frames or seconds); `mocap edit filter IN.trc|IN.c3d -o OUT.trc|OUT.c3d` calls it.
"""

from __future__ import annotations

import numpy as np

from mocap.edit import signals
from mocap.errors import UsageError

__all__ = ["contiguous_runs", "run_table", "filter_markers", "filter_marker_take", "MARKER_FILTER_OPTIONS"]

# The options of 'mocap edit filter' that apply to marker trajectories (joints and channels do not).
MARKER_FILTER_OPTIONS = ("method", "cutoff", "order", "window", "polyorder", "sigma", "threshold")


def contiguous_runs(valid: np.ndarray) -> list[tuple[int, int]]:
    """(start, stop) half-open index ranges of the runs of True in a 1-D boolean array."""
    v = np.concatenate([[False], np.asarray(valid, dtype=bool), [False]])
    edges = np.flatnonzero(v[1:] != v[:-1])
    return list(zip(edges[::2].tolist(), edges[1::2].tolist(), strict=True))


def run_table(valid: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Every run of True down the columns of an (F, M) boolean array: (starts, lengths, columns), in column
    then frame order, without a Python loop."""
    v = np.asarray(valid, dtype=bool)
    f, m = v.shape
    pad = np.zeros((1, m), bool)
    d = np.diff(np.concatenate([pad, v, pad]).astype(np.int8), axis=0)
    col_s, start = np.nonzero(d.T == 1)  # row-major over (M, F+1): column order, then frame order
    _, stop = np.nonzero(d.T == -1)
    return start, stop - start, col_s


def _row_filter(method: str, fps: float, params: dict):
    """(row filter, reach, savgol (window, polyorder) or None): the filter of (rows, frames) arrays, and the
    frames of odd reflection it adds at each end (its reach beyond a run's ends: the Butterworth's padding,
    after which its start-up transient is below 1e-14, the Gaussian's radius, half the median's window or
    Savitzky-Golay's). Runs with at least ``reach + 1`` frames (Savitzky-Golay: ``window``) get the full
    treatment; shorter ones what fits."""
    if method == "butterworth":
        cutoff = signals.check_cutoff(params.get("cutoff"), fps)
        order = signals.check_order(params.get("order", 4))
        return (lambda x: signals.butterworth(x, fps, cutoff, order)), signals.butterworth_pad(
            fps, cutoff, order), None
    if method == "savgol":
        polyorder = params.get("polyorder", 3)
        window = signals.check_window(params.get("window"), minimum=signals.savgol_min_window(polyorder))

        def sg(x):
            w = min(window, x.shape[-1] if x.shape[-1] % 2 else x.shape[-1] - 1)
            return signals.savgol(x, w, polyorder) if w > polyorder else x

        return sg, window // 2, (window, polyorder)
    if method == "gaussian":
        sigma = signals.check_sigma(params.get("sigma"))
        return (lambda x: signals.gaussian(x, sigma)), int(4.0 * sigma + 0.5), None
    if method == "median":
        window = signals.check_window(params.get("window", 5))
        threshold = float(params.get("threshold", 3.0))
        if not threshold >= 0:
            raise UsageError(f"--threshold must be a number >= 0, got {threshold!r}")
        return (lambda x: signals.despike(x, window, threshold)), window // 2, None
    raise UsageError(f"--method must be one of butterworth, savgol, gaussian, median, not {method!r}")


def filter_markers(markers, fps: float, method: str = "butterworth", **params) -> np.ndarray:
    """Filtered copy of marker trajectories (F, M, 3) (NaN = gap) at ``fps``, per contiguous run.

    method: 'butterworth' (cutoff Hz, order), 'savgol' (window frames, polyorder), 'gaussian' (sigma
    frames) or 'median' (window frames, threshold).
    """
    x = np.array(markers, dtype=np.float64)
    if x.ndim != 3 or x.shape[2] != 3:
        raise UsageError(f"marker trajectories must have shape (frames, markers, 3), not {x.shape}")
    fps = signals.check_positive(fps, "fps", "a positive frame rate")
    fn, reach, sg = _row_filter(method, fps, params)
    seen = np.isfinite(x).all(axis=2)
    x[~seen] = np.nan  # a partly missing sample is a gap
    starts, lengths, cols = run_table(seen)
    full = lengths >= (sg[0] if sg else reach + 1)
    _by_length(x, starts[~full], lengths[~full], cols[~full], fn)
    _bucketed(x, starts[full], lengths[full], cols[full], fn, reach, sg)
    return x


def _by_length(x, starts, lengths, cols, fn) -> None:
    """Runs filtered in place as rows of one array per distinct length (for the short runs: few lengths)."""
    for length in np.unique(lengths[lengths >= 2]).tolist():
        pick = lengths == length
        frames = starts[pick][:, None] + np.arange(length)  # (n, L)
        col = cols[pick][:, None]
        rows = x[frames, col].transpose(0, 2, 1).reshape(-1, length)  # (n * 3, L): x, y, z of each run
        out = fn(np.ascontiguousarray(rows)).reshape(-1, 3, length).transpose(0, 2, 1)
        x[frames, col] = out


_PER_OCTAVE = 4  # length classes per doubling of the run length (rows padded up to the longest in each)
_BUCKET_VALUES = 1 << 22  # values per block of rows filtered at once (~32 MB)


def _bucketed(x, starts, lengths, cols, fn, reach: int, sg) -> None:
    """Runs of at least ``reach + 1`` frames filtered in place, those of similar length together: each run
    laid out in a row of its class's common length as [its first padded value, reach times | ``reach``
    frames of odd reflection | the run | ``reach`` frames of odd reflection | its last padded value up to
    the row's end]. Within the run a row filter then sees what it sees of the run alone (its own odd
    padding, then, for the Butterworth, the constant continuation both its paths assume; a FIR filter
    reaches no further than ``reach``), so the results are the run's own (to ~1e-14, for the Butterworth
    whose impulse response is cut there). Savitzky-Golay's ends are polynomial fits over the run's first
    and last windows, not a padding: they are refitted per run (``sg``)."""
    from mocap.edit import _kernels as K

    if starts.size == 0:
        return
    jit = K.jit()
    if jit is None:  # without the compiled layout, a length at a time is faster than numpy's gathers
        _by_length(x, starts, lengths, cols, fn)
        return
    cls = np.floor(_PER_OCTAVE * np.log2(lengths)).astype(np.int64)
    for c in np.unique(cls).tolist():
        idx = np.flatnonzero(cls == c)
        width = int(lengths[idx].max()) + 4 * reach
        per = max(1, _BUCKET_VALUES // (3 * width))
        for k in range(0, idx.size, per):
            _filter_rows(x, starts[idx[k:k + per]], lengths[idx[k:k + per]], cols[idx[k:k + per]], width,
                         fn, reach, sg, jit)


def _filter_rows(x, s, n, c, width: int, fn, reach: int, sg, jit) -> None:
    rows = np.empty((s.size, 3, width))
    jit.gather_runs(x, s, n, c, reach, rows)
    out = fn(rows.reshape(-1, width)).reshape(-1, 3, width)  # (R, 3, T)
    if sg is not None:
        _savgol_ends(out, rows, n, reach, *sg)
    jit.scatter_runs(np.ascontiguousarray(out), s, n, c, reach, x)


def _savgol_ends(out, rows, n, reach: int, window: int, polyorder: int) -> None:
    """Savitzky-Golay's ``mode="interp"`` at both ends of every run (filtered rows ``out`` and the runs' laid
    out rows, both (R, 3, T), the run from offset 2 ``reach``): the polynomial fitted to the run's first
    (last) ``window`` samples, evaluated at its first (last) ``window // 2`` frames."""
    h = window // 2
    vander = np.vander(np.arange(window, dtype=np.float64) - h, polyorder + 1, increasing=True)  # centred
    fit = np.linalg.pinv(vander)  # (p + 1, window): the coefficients from the samples
    head, tail = vander[:h] @ fit, vander[window - h:] @ fit  # (h, window) each
    o = 2 * reach
    out[:, :, o:o + h] = rows[:, :, o:o + window] @ head.T
    cols = o + n[:, None] - window + np.arange(window)  # (R, window): each run's last window
    rr = np.arange(n.size)[:, None, None]
    last = rows[rr, np.arange(3)[None, :, None], cols[:, None, :]]  # (R, 3, window)
    tail_cols = (o + n[:, None] - h + np.arange(h))[:, None, :]  # (R, 1, h)
    out[rr, np.arange(3)[None, :, None], tail_cols] = last @ tail.T


def filter_marker_take(take, values: dict):
    """`Markers` ``take`` filtered per contiguous run with the options of ``mocap edit filter`` (``values``:
    name -> raw value, None = not given; times in frames or seconds such as "0.05s"). Names, rate, frames,
    residuals and filled flags are kept; gaps stay gaps."""
    from mocap.edit.ops import OPS, _check_required
    from mocap.edit.times import parse_time
    from mocap.markerset import Markers

    op = OPS["filter"]
    given = {k: v for k, v in values.items() if v is not None}
    extra = sorted(set(given) - set(MARKER_FILTER_OPTIONS))
    if extra:
        raise UsageError(f"filter: --{extra[0].replace('_', '-')} applies to BVH motions, not marker files "
                         f"(marker files take {', '.join('--' + o for o in MARKER_FILTER_OPTIONS)})")
    values = {o.name: values.get(o.name) for o in op.options if o.name in MARKER_FILTER_OPTIONS}
    _check_required(op, values)
    defaults = {o.name: o.default for o in op.options}
    get = {k: (defaults[k] if v is None else v) for k, v in values.items()}
    method = get["method"]
    if method not in ("butterworth", "savgol", "gaussian", "median"):
        raise UsageError(f"--method must be one of butterworth, savgol, gaussian, median, not {method!r}")
    frame_time = 1.0 / take.rate

    def number(name, integer=False):
        v = get[name]
        try:
            if isinstance(v, bool):
                raise ValueError
            return int(v) if integer else float(v)
        except (TypeError, ValueError):
            what = "a whole number" if integer else "a number"
            raise UsageError(f"--{name} must be {what}, not {v!r}") from None

    params: dict = {}
    if method == "butterworth":
        if get["cutoff"] is None:
            raise UsageError("--cutoff is required for the Butterworth filter (Hz, below half the frame rate "
                             f"{take.rate / 2:.6g})")
        params = dict(cutoff=number("cutoff"), order=number("order", integer=True))
    elif method == "savgol":
        params = dict(window=parse_time(get["window"], frame_time, "--window"),
                      polyorder=number("polyorder", integer=True))
    elif method == "gaussian":
        if get["sigma"] is None:
            raise UsageError("--sigma is required for the Gaussian filter (frames, or seconds such as 0.02s)")
        params = dict(sigma=parse_time(get["sigma"], frame_time, "--sigma", fractional=True))
    else:
        params = dict(window=parse_time(get["window"], frame_time, "--window"), threshold=number("threshold"))
    pos = filter_markers(take.positions, take.rate, method, **params)
    return Markers(take.names, pos, take.rate, take.frames, take.times, take.residuals, take.filled)

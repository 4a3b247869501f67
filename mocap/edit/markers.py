"""Filtering marker trajectories: (F, M, 3) float arrays of marker positions with NaN where a marker is
not seen, and a frame rate. Each marker is filtered separately on each contiguous run of frames where it
is seen (all three coordinates finite), so a filter never reaches across a gap; gaps stay NaN.

The filters are those of ``mocap.edit.signals`` with the same options as for motions. A run shorter than a
filter needs is handled with what fits (a shorter Savitzky-Golay or median window, a shorter reflection for
the Butterworth filter); a single-frame run is kept as it is. (Marker files come with the TRC / C3D
readers; these functions take the arrays.)
"""

from __future__ import annotations

import numpy as np

from mocap.edit import signals
from mocap.errors import UsageError

__all__ = ["contiguous_runs", "filter_markers"]


def contiguous_runs(valid: np.ndarray) -> list[tuple[int, int]]:
    """(start, stop) half-open index ranges of the runs of True in a 1-D boolean array."""
    v = np.concatenate([[False], np.asarray(valid, dtype=bool), [False]])
    edges = np.flatnonzero(v[1:] != v[:-1])
    return list(zip(edges[::2].tolist(), edges[1::2].tolist(), strict=True))


def _row_filter(method: str, fps: float, params: dict):
    if method == "butterworth":
        cutoff = signals.check_cutoff(params.get("cutoff"), fps)
        order = signals.check_order(params.get("order", 4))
        return lambda x: signals.butterworth(x, fps, cutoff, order)
    if method == "savgol":
        polyorder = params.get("polyorder", 3)
        window = signals.check_window(params.get("window"), minimum=signals.savgol_min_window(polyorder))

        def sg(x):
            w = min(window, x.shape[-1] if x.shape[-1] % 2 else x.shape[-1] - 1)
            return signals.savgol(x, w, polyorder) if w > polyorder else x

        return sg
    if method == "gaussian":
        sigma = signals.check_positive(params.get("sigma"), "--sigma", "a positive number of frames")
        return lambda x: signals.gaussian(x, sigma)
    if method == "median":
        window = signals.check_window(params.get("window", 5))
        threshold = float(params.get("threshold", 3.0))
        if not threshold >= 0:
            raise UsageError(f"--threshold must be a number >= 0, got {threshold!r}")
        return lambda x: signals.despike(x, window, threshold)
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
    fn = _row_filter(method, fps, params)
    seen = np.isfinite(x).all(axis=2)
    x[~seen] = np.nan  # a partly missing sample is a gap
    for m in range(x.shape[1]):
        for a, b in contiguous_runs(seen[:, m]):
            if b - a >= 2:
                x[a:b, m] = fn(np.ascontiguousarray(x[a:b, m].T)).T
    return x

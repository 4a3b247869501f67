"""Temporal smoothing of the labelled marker trajectories (the reconstruct step before gap filling).

Per-frame triangulation already reaches the Cramér-Rao bound of the views; what is left is the noise that
varies from frame to frame. As Vicon Nexus's "Filter Trajectories - Woltring" (GCVSPL) does, every
**run** of a marker's measured samples (consecutive frames; a gap, a filled sample or a NaN ends a run)
is smoothed on its own, each axis apart, by a **discrete smoothing spline** (Whittaker-Henderson): z
minimises ``|y - z|^2 + lam |D z|^2`` with D the ``order``-th differences (order 3: the sampled counterpart
of Woltring's quintic spline, which penalises jerk; order 2 a cubic spline's; order 4, the default,
measured best on the synthetic walk and jumping-jacks). Its gain at frequency f is
``1 / (1 + lam (2 sin(pi f / rate))^(2 order))``: one half at the cutoff
``lam = (2 sin(pi fc / rate))^(-2 order)``.

``lam`` is chosen per run and axis by **generalised cross-validation** (Craven & Wahba; Woltring's
mode 2): the minimum of ``n RSS / (n - tr H)^2``, H the hat matrix ``(I + lam D'D)^-1``, over a
geometric grid of cutoffs, refined by a parabola through the three best points in log cutoff. tr H
depends on n and lam only: ``sum 1 / (1 + lam mu_i)`` over the eigenvalues mu_i of D'D (cached per
length), and beyond 128 samples ``tr H(128) + (n - 128) a(lam)`` with the per-sample density a from
a 512-sample case (off by under 0.01 samples of freedom for cutoffs from rate / 120 up with order 3,
0.05 with order 4; under 0.6 at half that, where it changes a score by 0.3 %). All runs of all markers
form one block-diagonal banded system, solved in a dual form that stays exact where lam is large
(`_Runs.smooth`): every grid point is one `scipy.linalg.solveh_banded` call for the whole capture (three
right-hand sides), the final one a call per axis; the loops run over grid points and distinct run
lengths, never frames.

Runs shorter than ``min_run`` samples are left as they are (too few samples to tell motion from noise);
nothing is smoothed across a gap and gap-filled samples are never used. Metres; shapes (F, M, 3).
"""

from __future__ import annotations

import functools

import numpy as np

from mocap.markerset import Markers

__all__ = ["cutoff_lambda", "lambda_cutoff", "smooth_markers", "smooth_runs", "trace_hat", "runs_of"]

_EXACT = 128  # runs up to this length: trace from their own eigenvalues; longer: the asymptote


def _coeffs(order: int) -> np.ndarray:
    c = np.array([1.0])
    for _ in range(order):
        c = np.convolve(c, [-1.0, 1.0])
    return c


def cutoff_lambda(cutoff_hz, rate: float, order: int = 4):
    """The smoothing parameter whose gain is one half at ``cutoff_hz`` (Hz) for samples at ``rate`` Hz."""
    s = 2.0 * np.sin(np.pi * np.minimum(np.asarray(cutoff_hz, np.float64) / rate, 0.5))
    return s ** (-2.0 * order)


def lambda_cutoff(lam, rate: float, order: int = 4):
    """Inverse of `cutoff_lambda`: the half-gain frequency (Hz) of ``lam``."""
    s = np.minimum(np.asarray(lam, np.float64) ** (-0.5 / order), 2.0)
    return rate / np.pi * np.arcsin(s / 2.0)


def _penalty_bands(lengths: np.ndarray, order: int) -> np.ndarray:
    """D'D of the block-diagonal difference operator (one block per run of ``lengths`` samples) in
    `solveh_banded`'s upper form: (order + 1, sum(lengths)), ``ab[order - k, j] = A[j - k, j]``."""
    n = int(lengths.sum())
    ab = np.zeros((order + 1, n))
    if n == 0:
        return ab
    c = _coeffs(order)
    start = np.repeat(np.cumsum(lengths) - lengths, lengths)
    pos = np.arange(n) - start  # index within the run
    rows = np.flatnonzero(pos <= np.repeat(lengths, lengths) - 1 - order)  # difference rows inside a run
    for a in range(order + 1):
        for b in range(a, order + 1):
            ab[order - (b - a), rows + b] += c[a] * c[b]  # rows + b: distinct per (a, b)
    return ab


@functools.lru_cache(maxsize=4096)
def _eigenvalues(n: int, order: int) -> np.ndarray:
    """Eigenvalues of D'D for one run of ``n`` samples."""
    from scipy.linalg import eigvals_banded

    if n <= order:
        return np.zeros(n)
    ab = _penalty_bands(np.array([n]), order)
    return np.clip(eigvals_banded(ab, lower=False), 0.0, None)


@functools.lru_cache(maxsize=8)
def _asymptote(order: int) -> tuple[np.ndarray, np.ndarray]:
    return _eigenvalues(_EXACT, order), _eigenvalues(4 * _EXACT, order)


def trace_hat(n, lam, order: int = 4) -> np.ndarray:
    """tr (I + lam D'D)^-1 for runs of ``n`` samples (broadcast with ``lam``): the smoother's degrees of
    freedom."""
    n, lam = np.broadcast_arrays(np.asarray(n, np.int64), np.asarray(lam, np.float64))
    out = np.empty(n.shape)
    short = n <= _EXACT
    for m in np.unique(n[short]):
        sel = short & (n == m)
        mu = _eigenvalues(int(m), order)
        out[sel] = (1.0 / (1.0 + lam[sel][:, None] * mu)).sum(axis=1)
    if (~short).any():
        mu1, mu4 = _asymptote(order)
        lm = lam[~short][:, None]
        t1 = (1.0 / (1.0 + lm * mu1)).sum(axis=1)
        t4 = (1.0 / (1.0 + lm * mu4)).sum(axis=1)
        out[~short] = t1 + (n[~short] - _EXACT) * (t4 - t1) / (3 * _EXACT)
    return out


class _Runs:
    """The difference operator D of consecutive runs (``lengths`` samples each, one after another) and
    the band of D D' in `solveh_banded`'s upper form."""

    def __init__(self, lengths: np.ndarray, order: int):
        self.lengths, self.order = lengths, order
        self.c = _coeffs(order)
        self.n = int(lengths.sum())
        self.starts = np.cumsum(lengths) - lengths
        rows = np.maximum(lengths - order, 0)  # difference rows per run
        self.rows = rows
        pos = np.arange(self.n) - np.repeat(self.starts, lengths)
        self.row_at = np.flatnonzero(pos <= np.repeat(lengths, lengths) - 1 - order)  # first sample of a row
        rpos = np.arange(int(rows.sum())) - np.repeat(np.cumsum(rows) - rows, rows)
        self.band = np.zeros((order + 1, rpos.size))
        for k in range(order + 1):
            self.band[order - k, rpos >= k] = np.dot(self.c[:order + 1 - k], self.c[k:])

    def D(self, y: np.ndarray) -> np.ndarray:
        out = self.c[0] * y
        for a in range(1, self.order + 1):
            out[:-a] += self.c[a] * y[a:]
        return out[self.row_at]

    def DT(self, w: np.ndarray) -> np.ndarray:
        full = np.zeros((self.n,) + w.shape[1:])
        full[self.row_at] = w
        out = self.c[0] * full
        for a in range(1, self.order + 1):  # a run's last `order` samples start no row: no spill-over
            out[a:] += self.c[a] * full[:-a]
        return out

    def solve(self, dy: np.ndarray, lam_rows) -> np.ndarray:
        """w of (I / lam + D D') w = D y (``dy``), lam per difference row or one for all."""
        from scipy.linalg import solveh_banded

        ab = self.band.copy()
        ab[-1] += 1.0 / lam_rows
        return solveh_banded(ab, dy, check_finite=False, overwrite_ab=True)

    def smooth(self, y: np.ndarray, lam_rows) -> np.ndarray:
        """argmin |y - z|^2 + lam |D z|^2, as z = y - D' w with (I / lam + D D') w = D y: the same solution
        as (I + lam D'D) z = y, whose condition number (lam 4^order, up to 1e15) loses millimetres
        on long runs at low cutoffs, while this form is exact to nanometres (D removes the trend first,
        and D' damps the poorly determined slow part of w)."""
        if self.band.shape[1] == 0:
            return y.copy()
        return y - self.DT(self.solve(self.D(y), lam_rows))


def runs_of(present: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(marker, first frame, stop) of every run of consecutive True frames of ``present`` (F, M), ordered
    by marker then frame."""
    F, M = present.shape
    p = np.zeros((M, F + 2), bool)
    p[:, 1:-1] = present.T
    d = np.diff(p.view(np.int8), axis=1)
    m0, a = np.nonzero(d == 1)
    _, b = np.nonzero(d == -1)
    return m0, a, b


def smooth_runs(y: np.ndarray, lengths: np.ndarray, rate: float, *, method: str = "gcv",
                cutoff_hz: float | None = None, order: int = 4, cutoff_range=(0.5, 60.0),
                grid_ratio: float = 1.25) -> tuple[np.ndarray, np.ndarray]:
    """Smooth consecutive runs: ``y`` (N, K) is the runs' samples one after another (``lengths`` (R,),
    summing to N), K independent series (axes). Returns (smoothed (N, K), lam (R, K)). ``method``
    "gcv": lam per run and series by generalised cross-validation over cutoffs in ``cutoff_range`` Hz
    (capped at 0.45 ``rate``) spaced by ``grid_ratio``; "cutoff": the lam of ``cutoff_hz``."""
    lengths = np.asarray(lengths, np.int64)
    y = np.asarray(y, np.float64)
    R, K = lengths.size, y.shape[1]
    if y.shape[0] == 0:
        return y.copy(), np.zeros((R, K))
    ops = _Runs(lengths, order)
    if method == "cutoff":
        lam = min(float(cutoff_lambda(cutoff_hz, rate, order)), 1e12 / 4.0 ** order)
        return ops.smooth(y, lam), np.full((R, K), lam)
    if method != "gcv":
        raise ValueError(f"unknown smoothing method {method!r}")
    # the lowest cutoff keeps lam 4^order (the dual system's condition number) under 1e12
    lo = max(cutoff_range[0], float(lambda_cutoff(1e12 / 4.0 ** order, rate, order)))
    hi = min(cutoff_range[1], 0.45 * rate)
    lo = min(lo, hi / grid_ratio ** 2)  # at least three grid points, whatever the rate
    fc = lo * grid_ratio ** np.arange(int(np.floor(np.log(hi / lo) / np.log(grid_ratio))) + 1)
    grid = cutoff_lambda(fc, rate, order)  # decreasing
    if ops.band.shape[1] == 0:
        return y.copy(), np.full((R, K), grid[-1])
    dy = ops.D(y)
    row_run = np.repeat(np.arange(R), ops.rows)
    score = np.empty((grid.size, R, K))
    for g, lam in enumerate(grid):
        w = ops.solve(dy, lam)
        # |y - z|^2 = |D'w|^2 = w' D D' w = w' (D y - w / lam): no D' needed per grid point
        e = w * (dy - w / lam)
        rss = np.stack([np.bincount(row_run, e[:, k], R) for k in range(K)], axis=1)
        dof = trace_hat(lengths, lam, order)
        with np.errstate(divide="ignore", invalid="ignore"):
            score[g] = lengths[:, None] * np.maximum(rss, 0.0) / np.maximum(lengths - dof, 1e-9)[:, None] ** 2
    score = np.log(np.maximum(score, 1e-300))
    raw = score.argmin(axis=0)
    best = np.clip(raw, 1, grid.size - 2)
    # parabola through the best grid point and its neighbours, in log cutoff (the grid's even spacing)
    s0 = np.take_along_axis(score, best[None] - 1, 0)[0]
    s1 = np.take_along_axis(score, best[None], 0)[0]
    s2 = np.take_along_axis(score, best[None] + 1, 0)[0]
    curv = s0 - 2 * s1 + s2
    with np.errstate(divide="ignore", invalid="ignore"):
        shift = np.where(curv > 0, 0.5 * (s0 - s2) / curv, 0.0)
    shift = np.clip(np.nan_to_num(shift), -1.0, 1.0)
    # at an end of the grid where the score still falls there: that end
    shift = np.where((raw == 0) | (raw == grid.size - 1), raw - best, shift)
    loglam = np.log(cutoff_lambda(fc[best] * grid_ratio ** shift, rate, order))
    lam = np.exp(loglam)
    out = np.empty_like(y)
    for k in range(K):
        out[:, k] = ops.smooth(y[:, k], np.repeat(lam[:, k], ops.rows))
    return out, lam


def smooth_markers(markers: Markers, *, method: str = "gcv", cutoff_hz: float | None = None, order: int = 4,
                   min_run: int = 10) -> tuple[Markers, dict]:
    """``markers`` with each run of measured samples (visible, not flagged filled) of at least
    ``min_run`` frames smoothed (`smooth_runs`); other samples, residuals and flags unchanged.
    Returns (markers, info): runs and samples smoothed, samples left alone, the cutoffs chosen (Hz) and
    the RMS change (mm)."""
    present = markers.visible()
    if markers.filled is not None:
        present &= ~markers.filled
    m, a, b = runs_of(present)
    n = b - a
    keep = n >= max(min_run, order + 2)
    m, a, n = m[keep], a[keep], n[keep]
    info = {"method": method, "order": order, "runs": int(n.size), "samples": int(n.sum()),
            "samples_left": int(present.sum() - n.sum())}
    if method == "cutoff":
        info["cutoff_hz"] = float(cutoff_hz)
    if n.size == 0:
        info["rms_change_mm"] = 0.0
        return markers, info
    fi = np.arange(int(n.sum())) - np.repeat(np.cumsum(n) - n, n) + np.repeat(a, n)
    mi = np.repeat(m, n)
    y = markers.positions[fi, mi]
    z, lam = smooth_runs(y, n, markers.rate, method=method, cutoff_hz=cutoff_hz, order=order)
    pos = markers.positions.copy()
    pos[fi, mi] = z
    d = np.linalg.norm(z - y, axis=1)
    info["rms_change_mm"] = float(1000 * np.sqrt(np.mean(d * d)))
    if method == "gcv":
        fc = np.repeat(lambda_cutoff(lam, markers.rate, order), n, axis=0)  # sample-weighted
        info["cutoff_hz"] = {"median": float(np.median(fc)), "p10": float(np.percentile(fc, 10)),
                             "p90": float(np.percentile(fc, 90))}
    return Markers(markers.names, pos, markers.rate, markers.frames, markers.times, markers.residuals,
                   markers.filled), info

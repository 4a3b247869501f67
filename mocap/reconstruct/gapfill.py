"""Gap filling of marker trajectories: short gaps by cubic spline, longer ones from the marker's segment.

A **gap** is a run of missing frames of one marker with a measured sample on both sides (interior): the
ends of a trajectory are never extended, and nothing else is invented.

1. **Spline** (gaps of at most ``max_spline_gap`` frames): a cubic spline (`scipy.interpolate.CubicSpline`,
   not-a-knot) through up to ``context`` measured samples on each side of the gap (at least
   ``min_context`` each side), evaluated at the missing frames.
2. **Rigid body** (longer gaps, up to ``max_rigid_gap`` frames or any length when None; needs the marker
   set): markers on the same joint move as one rigid body. At each missing frame, the marker's position
   relative to the other markers of its joint measured in that frame (at least ``min_donors``, three:
   a rotation needs three points) is taken from a reference frame where the marker and those markers were
   all measured: the last before the gap and the first after it, each moved by the best rigid fit
   (Kabsch, SVD) of the donors from the reference frame to the missing frame, the two blended linearly
   across the gap. All missing frames of a gap are fitted at once. A frame where fewer donors are
   measured, or whose donors do not fit rigidly within ``max_rigid_rms``, stays missing.

Filled samples are flagged in ``Markers.filled`` (with those already flagged); their residuals are NaN.
Units: metres, frames.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from mocap.markerset import Markers, MarkerSet

__all__ = ["GapFillOptions", "fill_gaps", "interior_gaps"]


@dataclass(frozen=True)
class GapFillOptions:
    """context: measured samples used on each side of a spline gap; min_context: fewest on each side;
    min_donors: markers of the same joint needed for a rigid fill; max_rigid_rms: largest RMS (metres) of
    the donors' rigid fit; reference_search: frames searched on each side of a gap for a reference frame
    where the marker and its donors were measured together."""

    context: int = 4
    min_context: int = 2
    min_donors: int = 3
    max_rigid_rms: float = 0.003
    reference_search: int = 600


def interior_gaps(present: np.ndarray) -> list[tuple[int, int, int]]:
    """(marker, first missing frame, stop) of every interior gap of the (F, M) bool ``present``."""
    out = []
    f = present.shape[0]
    for m in range(present.shape[1]):
        v = present[:, m]
        d = np.diff(np.concatenate([[1], v.astype(np.int8), [1]]))
        starts = np.flatnonzero(d == -1)
        stops = np.flatnonzero(d == 1)
        for s, e in zip(starts.tolist(), stops.tolist(), strict=True):
            if s > 0 and e < f:
                out.append((m, s, e))
    return out


def _spline_fill(pos: np.ndarray, present: np.ndarray, gaps, opt: GapFillOptions, max_gap: int):
    from scipy.interpolate import CubicSpline

    out = pos.copy()
    done = np.zeros(present.shape, dtype=bool)
    for m, s, e in gaps:
        if e - s > max_gap:
            continue
        before = np.flatnonzero(present[max(0, s - 4 * opt.context):s, m]) + max(0, s - 4 * opt.context)
        after = np.flatnonzero(present[e:e + 4 * opt.context, m]) + e
        before, after = before[-opt.context:], after[:opt.context]
        if before.size < opt.min_context or after.size < opt.min_context:
            continue
        t = np.concatenate([before, after])
        fr = np.arange(s, e)
        out[fr, m] = CubicSpline(t, pos[t, m], axis=0)(fr)
        done[fr, m] = True
    return out, done


def _kabsch_batch(a: np.ndarray, b: np.ndarray, w: np.ndarray):
    """Weighted best rigid fits b ~ R a + t over a batch: a, b (G, K, 3), w (G, K) >= 0. Returns R (G, 3, 3),
    the centroids ca, cb (G, 3) and the weighted RMS of the fit (G,)."""
    ws = w.sum(axis=1, keepdims=True)
    ca = (a * w[..., None]).sum(axis=1) / ws
    cb = (b * w[..., None]).sum(axis=1) / ws
    a0, b0 = a - ca[:, None], b - cb[:, None]
    h = np.einsum("gki,gkj->gij", a0 * w[..., None], b0)
    u, _, vt = np.linalg.svd(h)
    d = np.sign(np.linalg.det(u @ vt))
    u[:, :, 2] *= d[:, None]
    r = np.transpose(u @ vt, (0, 2, 1))
    res = b0 - np.einsum("gij,gkj->gki", r, a0)
    rms = np.sqrt(((res ** 2).sum(axis=-1) * w).sum(axis=1) / ws[:, 0])
    return r, ca, cb, rms


def _rigid_fill(pos, measured, gaps, markerset: MarkerSet, names, opt: GapFillOptions, max_gap):
    index = {n: i for i, n in enumerate(names)}
    joint_of = {}
    for n, j in zip(markerset.names, markerset.joints, strict=True):
        if n in index:
            joint_of[index[n]] = j
    members: dict[str, list[int]] = {}
    for m, j in joint_of.items():
        members.setdefault(j, []).append(m)
    out = pos.copy()
    done = np.zeros(measured.shape, dtype=bool)
    n_f = pos.shape[0]
    for m, s, e in gaps:
        if max_gap is not None and e - s > max_gap:
            continue
        if m not in joint_of:
            continue
        donors = np.array([k for k in members[joint_of[m]] if k != m], dtype=np.int64)
        if donors.size < opt.min_donors:
            continue
        # Reference frames: the marker and at least min_donors donors measured.
        lo = max(0, s - opt.reference_search)
        hi = min(n_f, e + opt.reference_search)
        okb = measured[lo:s, m] & (measured[lo:s][:, donors].sum(axis=1) >= opt.min_donors)
        oka = measured[e:hi, m] & (measured[e:hi][:, donors].sum(axis=1) >= opt.min_donors)
        refs = []
        if okb.any():
            refs.append(lo + int(np.flatnonzero(okb)[-1]))
        if oka.any():
            refs.append(e + int(np.flatnonzero(oka)[0]))
        if not refs:
            continue
        fr = np.arange(s, e)
        fills = []
        for r in refs:
            w = (measured[fr][:, donors] & measured[r, donors][None]).astype(np.float64)  # (G, K)
            enough = w.sum(axis=1) >= opt.min_donors
            a = np.broadcast_to(pos[r, donors], (fr.size, donors.size, 3))
            b = np.nan_to_num(pos[fr][:, donors])
            est = np.full((fr.size, 3), np.nan)
            if enough.any():
                rot, ca, cb, rms = _kabsch_batch(np.nan_to_num(a[enough]), b[enough], w[enough])
                p = cb + np.einsum("gij,gj->gi", rot, pos[r, m] - ca)
                p[rms > opt.max_rigid_rms] = np.nan
                est[enough] = p
            fills.append(est)
        if len(fills) == 2:
            u = ((fr - refs[0]) / (refs[1] - refs[0]))[:, None]
            both = np.isfinite(fills[0]).all(axis=1) & np.isfinite(fills[1]).all(axis=1)
            est = np.where(both[:, None], (1 - u) * fills[0] + u * fills[1],
                           np.where(np.isfinite(fills[0]), fills[0], fills[1]))
        else:
            est = fills[0]
        ok = np.isfinite(est).all(axis=1)
        out[fr[ok], m] = est[ok]
        done[fr[ok], m] = True
    return out, done


def fill_gaps(markers: Markers, *, markerset: MarkerSet | None = None, max_spline_gap: int = 10,
              max_rigid_gap: int | None = None, options: GapFillOptions | None = None) -> Markers:
    """``markers`` with interior gaps filled: cubic spline up to ``max_spline_gap`` frames, rigid-body
    fill from the marker's joint (``markerset`` given; gaps up to ``max_rigid_gap`` frames, None: any)
    for longer ones and any spline gap that lacked context. Filled samples are flagged in ``filled``."""
    opt = options or GapFillOptions()
    if max_spline_gap < 0:
        raise ValueError(f"max_spline_gap must be >= 0, not {max_spline_gap}")
    if max_rigid_gap is not None and max_rigid_gap < 0:
        raise ValueError(f"max_rigid_gap must be >= 0 or None, not {max_rigid_gap}")
    pos = np.array(markers.positions)
    present = np.isfinite(pos).all(axis=-1)
    prev = markers.filled if markers.filled is not None else np.zeros(present.shape, dtype=bool)
    measured = present & ~prev
    gaps = interior_gaps(present)
    pos, done = _spline_fill(pos, present, gaps, opt, max_spline_gap)
    if markerset is not None:
        left = [(m, s, e) for m, s, e in gaps if not done[s:e, m].all()]
        # A spline gap the spline could not fill is filled frame by frame where the rigid fit can.
        left = [g for g in left if (g[2] - g[1] > max_spline_gap) or not done[g[1]:g[2], g[0]].any()]
        pos, done_r = _rigid_fill(pos, measured, left, markerset, markers.names, opt, max_rigid_gap)
        done |= done_r
    filled = prev | done
    res = None
    if markers.residuals is not None:
        res = np.array(markers.residuals)
        res[done] = np.nan
    return Markers(markers.names, pos, markers.rate, frames=markers.frames, times=markers.times,
                   residuals=res, filled=filled)

"""Gap filling of marker trajectories: short gaps by cubic spline, longer ones from the marker's segment.

A **gap** is a run of missing frames of one marker with a measured sample on both sides (interior): the
ends of a trajectory are never extended, and nothing else is invented.

1. **Spline** (gaps of at most ``max_spline_gap`` frames): a cubic Hermite spline across the gap whose
   end positions and velocities come from a least-squares quadratic through up to ``context`` measured
   samples on each side (at least ``min_context``; within twice ``context`` frames of the gap). Measured
   samples carry noise: an interpolating spline through the last samples doubles or triples it at the
   middle of a 10-frame gap (1.7 mm median for 0.3 mm noise on walk), the fitted ends halve that (1.0 mm).
   The fill is linear in the samples, so gaps with the same context pattern are filled in one product.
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
from functools import lru_cache

import numpy as np

from mocap.markerset import Markers, MarkerSet
from mocap.rotations.rigid import rigid_fit

__all__ = ["GapFillOptions", "fill_gaps", "interior_gaps"]


@dataclass(frozen=True)
class GapFillOptions:
    """context: measured samples used on each side of a spline gap; min_context: fewest on each side;
    min_donors: markers of the same joint needed for a rigid fill; max_rigid_rms: largest RMS (metres) of
    the donors' rigid fit; reference_search: frames searched on each side of a gap for a reference frame
    where the marker and its donors were measured together."""

    context: int = 6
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


@lru_cache(maxsize=4096)
def _hermite_weights(tb: tuple, ta: tuple, length: int) -> np.ndarray:
    """(length, kb + ka) weights giving the gap's frames 0..length-1 from the context samples at frames
    ``tb`` (before, < 0) and ``ta`` (after, >= length): a cubic (Hermite) through the position and
    velocity at the last sample before and the first after, each from a least-squares polynomial (degree
    2, or 1 with two samples) through that side's samples."""

    def edge(t, t0):
        t = np.asarray(t, dtype=np.float64)
        deg = min(2, t.size - 1)
        v = np.vander(t - t0, deg + 1, increasing=True)
        p = np.linalg.pinv(v)
        return p[0], p[1]

    t0, t1 = float(tb[-1]), float(ta[0])
    pb, vb = edge(tb, t0)
    pa, va = edge(ta, t1)
    span = t1 - t0
    u = (np.arange(length) - t0) / span
    h00 = 2 * u ** 3 - 3 * u ** 2 + 1
    h10 = u ** 3 - 2 * u ** 2 + u
    h01 = -2 * u ** 3 + 3 * u ** 2
    h11 = u ** 3 - u ** 2
    w = np.empty((length, len(tb) + len(ta)))
    w[:, :len(tb)] = h00[:, None] * pb + (h10 * span)[:, None] * vb
    w[:, len(tb):] = h01[:, None] * pa + (h11 * span)[:, None] * va
    w.setflags(write=False)
    return w


def _spline_fill(pos: np.ndarray, measured: np.ndarray, gaps, opt: GapFillOptions, max_gap: int):
    out = pos.copy()
    done = np.zeros(measured.shape, dtype=bool)
    batches: dict[tuple, list] = {}
    reach = 2 * opt.context
    for m, s, e in gaps:
        if e - s > max_gap:
            continue
        lo = max(0, s - reach)
        before = (np.flatnonzero(measured[lo:s, m]) + lo)[-opt.context:]
        after = (np.flatnonzero(measured[e:e + reach, m]) + e)[:opt.context]
        if before.size < opt.min_context or after.size < opt.min_context:
            continue
        key = (tuple((before - s).tolist()), tuple((after - s).tolist()), e - s)
        batches.setdefault(key, []).append((m, s, np.concatenate([before, after])))
    # Gaps with the same shape of context share their weights: one product per shape.
    for (tb, ta, length), items in batches.items():
        w = _hermite_weights(tb, ta, length)
        ms = np.array([it[0] for it in items])
        ss = np.array([it[1] for it in items])
        ctx = np.stack([it[2] for it in items])  # (G, K) frames
        vals = pos[ctx, ms[:, None]]  # (G, K, 3)
        est = np.einsum("lk,gkc->glc", w, vals)
        fr = ss[:, None] + np.arange(length)[None]
        out[fr, ms[:, None]] = est
        done[fr, ms[:, None]] = True
    return out, done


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
                fit = rigid_fit(np.nan_to_num(a[enough]), b[enough], w[enough])
                p = fit.dst_mean + np.einsum("gij,gj->gi", fit.R, pos[r, m] - fit.src_mean)
                p[fit.rms > opt.max_rigid_rms] = np.nan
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
    pos, done = _spline_fill(pos, measured, gaps, opt, max_spline_gap)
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

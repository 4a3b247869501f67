"""Tracking: unlabelled 3D points of a capture linked over time into trajectories.

Each frame, every live track predicts where its marker is now: a quadratic through its last three samples
(constant acceleration; exact for the frame spacing, misses included), a line through two, or, for a track
seen once, its position moved by the velocity of the nearest established track (markers close on the body
move alike), else it stays put with a gate wide enough for the fastest marker. Points are assigned to the
predictions inside each track's gate by `scipy.optimize.linear_sum_assignment` on the gate-normalised
squared distance, with a dummy "unassigned" option of cost 1 per track, so a track never takes a point
outside its gate. Frames where every gated pair is unique (the common case) skip the assignment.

A link is **ambiguous** when another candidate is of comparable cost: a second point inside the track's
gate, or a second track claiming the same point, at a distance below ``ambiguity_ratio`` times the best
plus ``ambiguity_margin``. Then the link is not made: the track ends there and the point starts a new track
(labelling joins the pieces; guessing would swap markers). A track also ends after ``max_misses`` frames
without a point. Tracks shorter than ``min_length`` samples (stray ghosts) are dropped.

Units: metres, frame indices 0-based as in `Points3D`; the output `Markers` has frames 1..F.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.optimize import linear_sum_assignment

from mocap.markerset import Markers
from mocap.reconstruct.points import Points3D

__all__ = ["TrackOptions", "link_points", "track", "track_names"]

_BIG = 1e9


@dataclass(frozen=True)
class TrackOptions:
    """Tracking parameters (metres, frames, metres per second).

    gate: gate radius of a track with three or more samples (constant-acceleration prediction; the
      prediction error on the synthetic presets is below 4 mm plus noise), growing with the square root
      of the frames since the track was last seen (a ghost next to an occluded marker should not be
      carried onto the marker when it reappears; a fast marker's track may end instead); at least
      ``gate_sigmas`` times the RMS prediction error of the established tracks (a running mean square
      over the frames: with 1 mm noise on the points the gate grows to about 30 mm);
    gate_young: a track with two samples (constant velocity: up to 17 mm at 12 m/s finger speeds);
    gate_newborn: a track seen once, predicted with a neighbour's velocity (within neighbour_radius);
    max_speed: bounds the gate of a track seen once with no moving neighbour (max_speed / rate);
    max_misses: frames a track may go unseen before it ends;
    min_length: tracks with fewer samples are dropped (ghosts);
    ambiguity_ratio, ambiguity_margin: a competing candidate at a distance below ratio * best + margin
      makes the link ambiguous (the track ends)."""

    gate: float = 0.012
    gate_sigmas: float = 4.0
    gate_young: float = 0.03
    gate_newborn: float = 0.04
    max_speed: float = 15.0
    neighbour_radius: float = 0.25
    max_misses: int = 3
    min_length: int = 3
    ambiguity_ratio: float = 2.0
    ambiguity_margin: float = 0.002


def track_names(n: int) -> tuple[str, ...]:
    """Names of ``n`` unlabelled trajectories: M001, M002, ... (more digits past 999)."""
    width = max(3, len(str(n)))
    return tuple(f"M{k + 1:0{width}d}" for k in range(n))


class _Tracks:
    """Live tracks as growable arrays: the last three samples (newest first) and their frames."""

    def __init__(self, capacity: int = 256):
        self.pos = np.zeros((capacity, 3, 3))
        self.t = np.zeros((capacity, 3))
        self.nobs = np.zeros(capacity, dtype=np.int64)
        self.ident = np.zeros(capacity, dtype=np.int64)
        self.n = 0

    def add(self, xyz: np.ndarray, frame: int, idents: np.ndarray) -> None:
        k = xyz.shape[0]
        if self.n + k > self.pos.shape[0]:
            cap = max(2 * self.pos.shape[0], self.n + k)
            for name in ("pos", "t", "nobs", "ident"):
                old = getattr(self, name)
                new = np.zeros((cap,) + old.shape[1:], dtype=old.dtype)
                new[:self.n] = old[:self.n]
                setattr(self, name, new)
        s = slice(self.n, self.n + k)
        self.pos[s, 0] = xyz
        self.t[s, 0] = frame
        self.nobs[s] = 1
        self.ident[s] = idents
        self.n += k

    def keep(self, mask: np.ndarray) -> None:
        k = int(mask.sum())
        for name in ("pos", "t", "nobs", "ident"):
            a = getattr(self, name)
            a[:k] = a[:self.n][mask]
        self.n = k

    def update(self, rows: np.ndarray, xyz: np.ndarray, frame: int) -> None:
        self.pos[rows, 1:] = self.pos[rows, :2]
        self.t[rows, 1:] = self.t[rows, :2]
        self.pos[rows, 0] = xyz
        self.t[rows, 0] = frame
        self.nobs[rows] += 1


def _predict(tr: _Tracks, frame: int, opt: TrackOptions, rate: float,
             gate_est: float) -> tuple[np.ndarray, np.ndarray]:
    """Predicted positions (K, 3) and gate radii (K,) of the live tracks at ``frame``."""
    n = tr.n
    p, t, nobs = tr.pos[:n], tr.t[:n], tr.nobs[:n]
    t0, t1, t2 = t[:, 0], t[:, 1], t[:, 2]
    dt = frame - t0
    q = nobs >= 3
    y = nobs == 2
    # Lagrange weights of the quadratic (three samples) and of the line (two), for every row at once
    # (rows of the other kinds get unused values: their frames are made distinct to avoid dividing by 0).
    s1 = np.where(nobs >= 2, t1, t0 - 1.0)
    s2 = np.where(q, t2, s1 - 1.0)
    d01, d02, d12 = t0 - s1, t0 - s2, s1 - s2
    f0, f1, f2 = frame - t0, frame - s1, frame - s2
    w0 = np.where(q, f1 * f2 / (d01 * d02), np.where(y, f1 / d01, 1.0))
    w1 = np.where(q, -f0 * f2 / (d01 * d12), np.where(y, -f0 / d01, 0.0))
    w2 = np.where(q, f0 * f1 / (d02 * d12), 0.0)
    pred = w0[:, None] * p[:, 0] + w1[:, None] * p[:, 1] + w2[:, None] * p[:, 2]
    gate = np.where(q, gate_est * np.sqrt(dt), np.where(y, opt.gate_young * dt, opt.max_speed / rate * dt))
    b = nobs == 1
    if b.any():
        est = np.flatnonzero(~b & (t0 == frame - 1))
        if est.size:
            vel = (p[est, 0] - p[est, 1]) / (t0[est] - t1[est])[:, None]
            nb = np.flatnonzero(b)
            d2 = ((p[nb, 0][:, None] - p[est, 0][None]) ** 2).sum(-1)
            near = np.argmin(d2, axis=1)
            ok = d2[np.arange(nb.size), near] < opt.neighbour_radius ** 2
            rows = nb[ok]
            pred[rows] += vel[near[ok]] * dt[rows, None]
            gate[rows] = np.minimum(gate[rows], opt.gate_newborn * dt[rows])
    return pred, gate


def _assign(cost: np.ndarray, cand: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Rows and columns linked: direct where every gated pair is unique, else a linear assignment with
    an "unassigned" option of cost 1 per row on the rows and columns that compete."""
    rc = cand.sum(axis=1)
    cc = cand.sum(axis=0)
    if rc.max(initial=0) <= 1 and cc.max(initial=0) <= 1:
        r, c = np.nonzero(cand)
        return r, c
    # Unique pairs stay direct; the rest goes to the assignment.
    uniq = cand & (rc[:, None] == 1) & (cc[None, :] == 1)
    r0, c0 = np.nonzero(uniq)
    rows = np.flatnonzero((rc > 1) | ((rc == 1) & ~uniq.any(axis=1)))
    cols = np.flatnonzero(cand[rows].any(axis=0)) if rows.size else np.zeros(0, dtype=np.int64)
    if not rows.size:
        return r0, c0
    sub = np.where(cand[np.ix_(rows, cols)], cost[np.ix_(rows, cols)], _BIG)
    k = rows.size
    full = np.full((k, cols.size + k), _BIG)
    full[:, :cols.size] = sub
    full[np.arange(k), cols.size + np.arange(k)] = 1.0
    rr, cc2 = linear_sum_assignment(full)
    real = cc2 < cols.size
    rr, cc2 = rr[real], cc2[real]
    ok = sub[rr, cc2] < _BIG
    return np.concatenate([r0, rows[rr[ok]]]), np.concatenate([c0, cols[cc2[ok]]])


def link_points(points: Points3D, rate: float, *, options: TrackOptions | None = None) -> np.ndarray:
    """(N,) int64: the trajectory of each point of ``points`` (0, 1, ... in order of first frame, dense
    over the kept tracks) or -1 (a point in no kept track: a track shorter than ``min_length``)."""
    opt = options or TrackOptions()
    if not (np.isfinite(rate) and rate > 0):
        raise ValueError(f"rate must be a positive number of Hz, not {rate!r}")
    n_pts = len(points)
    owner = np.full(n_pts, -1, dtype=np.int64)
    if not n_pts:
        return owner
    xyz = points.xyz
    off = points.offsets()
    tr = _Tracks()
    next_id = 0
    ratio, margin = opt.ambiguity_ratio, opt.ambiguity_margin
    innov_ms = (opt.gate / opt.gate_sigmas) ** 2
    frames_with = np.flatnonzero(np.diff(off) > 0)
    for f in frames_with.tolist():
        a, b = int(off[f]), int(off[f + 1])
        pts = xyz[a:b]
        n = b - a
        # End the tracks unseen for too long.
        if tr.n:
            alive = (f - tr.t[:tr.n, 0]) <= opt.max_misses + 1
            if not alive.all():
                tr.keep(alive)
        taken = np.zeros(n, dtype=bool)
        if tr.n:
            pred, gate = _predict(tr, f, opt, rate, max(opt.gate, opt.gate_sigmas * np.sqrt(innov_ms)))
            est_rows = (tr.nobs[:tr.n] >= 3) & (tr.t[:tr.n, 0] == f - 1)
            d2 = ((pred[:, None, :] - pts[None, :, :]) ** 2).sum(-1)
            g2 = gate[:, None] ** 2
            cand = d2 < g2
            if cand.any():
                rows, cols = _assign(d2 / g2, cand)
                if rows.size:
                    d = np.sqrt(d2)
                    best = d[rows, cols]
                    lim = ratio * best + margin
                    # Another point in this track's gate, or another track's gate holding this point,
                    # at a comparable distance: ambiguous.
                    dr = np.where(cand[rows], d[rows], np.inf)
                    dr[np.arange(rows.size), cols] = np.inf
                    dc = np.where(cand[:, cols], d[:, cols], np.inf).T
                    dc[np.arange(rows.size), rows] = np.inf
                    amb = (dr.min(axis=1) < lim) | (dc.min(axis=1) < lim)
                    good = ~amb
                    gr, gc = rows[good], cols[good]
                    # Running mean square of the innovations of established tracks: the noise sets the gate.
                    sel = est_rows[gr]
                    if sel.any():
                        innov_ms = 0.98 * innov_ms + 0.02 * float(np.mean(best[good][sel] ** 2))
                    owner[a + gc] = tr.ident[gr]
                    tr.update(gr, pts[gc], f)
                    taken[gc] = True
                    if amb.any():
                        # End the ambiguous tracks now (their points start new tracks below), and the
                        # unlinked tracks that contested their points too: left alive, such a track
                        # (e.g. one of two newborn duplicates of a marker) contests the point's new
                        # track in every following frame, and the marker is never tracked again.
                        keep = np.ones(tr.n, dtype=bool)
                        keep[rows[amb]] = False
                        contest = cand[:, cols[amb]] & (d[:, cols[amb]] < lim[amb][None, :])
                        linked = np.zeros(tr.n, dtype=bool)
                        linked[gr] = True
                        keep &= ~(contest.any(axis=1) & ~linked)
                        tr.keep(keep)
        new = np.flatnonzero(~taken)
        if new.size:
            ids = np.arange(next_id, next_id + new.size)
            next_id += new.size
            owner[a + new] = ids
            tr.add(pts[new], f, ids)
    # Drop short tracks; renumber the rest densely in order of first appearance (ids are born in order).
    counts = np.bincount(owner[owner >= 0], minlength=next_id)
    keep = counts >= max(1, opt.min_length)
    new_id = np.cumsum(keep) - 1
    out = np.where(owner >= 0, np.where(keep[np.maximum(owner, 0)], new_id[np.maximum(owner, 0)], -1), -1)
    return out.astype(np.int64)


def track(points: Points3D, rate: float, *, options: TrackOptions | None = None) -> Markers:
    """Trajectories of the unlabelled ``points`` (metres) of a capture at ``rate`` Hz.

    Returns `Markers` named M001, M002, ... (in order of first appearance), positions (n_frames, T, 3)
    metres with NaN where a trajectory has no point; ``residuals`` all NaN (the points' residuals are
    reprojection errors in pixels, not the 3D residual the container holds; `link_points` gives each
    point's trajectory for callers that need them); ``filled`` None."""
    owner = link_points(points, rate, options=options)
    n_tracks = int(owner.max()) + 1 if owner.size else 0
    pos = np.full((points.n_frames, n_tracks, 3), np.nan)
    k = owner >= 0
    pos[points.frame[k], owner[k]] = points.xyz[k]
    return Markers(track_names(n_tracks), pos, rate,
                   residuals=np.full((points.n_frames, n_tracks), np.nan))

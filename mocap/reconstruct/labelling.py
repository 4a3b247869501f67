"""Labelling: unlabelled trajectories named with a marker set and skeleton template.

The template (`_label_template`): markers on one joint keep exact mutual distances (the marker set's
offsets); any two markers stay within bounds given by the tree path between their joints. The
trajectories are cut into pieces where needed (swap repair) and every piece gets one label or none.

1. **Seed**: the first window of ``seed_frames`` frames where at least ``seed_fraction`` of the marker
   set is seen (on trajectories of ``seed_min_length`` frames or more). A pair of trajectories may carry
   a pair of labels only if their distance over ``seed_stats_frames`` frames matches (median and 5-95 %
   spread: within ``tol_exact`` of an exact distance with a spread under ``rigid_spread``, or inside the
   bounds within ``tol_bound``). A branch-and-bound search over the segments with two or more markers
   picks, per segment, the trajectories matching its exact distances (and, with three or more, a rigid
   Kabsch fit within ``tol_exact``; adjacent segments agree on their joint within ``joint_tol``: where one
   side's fit places it, it lies at exact distances from the other side's markers, and two fits put it
   at one place); distances cannot tell a mirror image, so a trunk segment (root to
   head) must stand within ``upright_tolerance_deg`` of upright, the trunk must fit the rest template as
   one body within ``trunk_tol`` and its segments turn less than ``trunk_twist_deg`` from one another,
   and a limb marker on the wrong side of the trunk costs half a missing marker (cost: 10 per marker
   left out plus the squared exact-distance errors in units of ``tol_exact``). Any heading works: the
   search is over the data, not over angles. Labels the window does not determine (a segment whose
   trajectories fit in another order as well, one marker of a segment alone) are dropped; single markers
   are then given where a trajectory and a label are each other's only fit (bounds, side), repeatedly.
2. **Propagation**, forward from the seed then backward, pieces of ``short_length`` frames or more before
   shorter ones, pass after pass while labels are added: a piece gets the free label (carried by no other
   piece in any of its frames) whose exact distances to the labelled markers of its segment fit (median
   error under ``tol_exact``), whose bounds hold in 95 % of its frames, and whose prediction agrees: the
   label's last sample before the piece (first after), moved by the rigid fit of up to six neighbour
   markers (its segment's, then the adjacent segments') to the piece's first (last) frame, within
   ``pred_tol`` plus ``pred_growth`` per frame of gap (up to ``pred_max_gap`` frames). Without exact
   evidence the prediction must be within half its tolerance; short pieces (stray ghosts mostly) need
   exact evidence within half of ``tol_exact``. The joints placed by the fits of the adjacent segments
   (three or more labelled markers) must lie at the label's exact distances (median error under
   ``joint_tol``; costed like an exact distance). The best label must beat the second by ``margin``.
3. **Re-seeding** where long unlabelled pieces remain: the seed search over a window there, the labelled
   pieces keeping their labels; then propagation near it.
4. **Swap repair**: a labelled sample whose mean exact-distance error to its segment's other markers
   exceeds ``tol_exact`` cuts its piece there; the part before keeps its label, the rest is labelled
   again by steps 2-3 (a piece that changes label counts as a swap repaired).

Where the skeleton's rest pose does not stand (`Template.standing`), up is each trunk segment's own trunk
bone, the side of a limb marker is taken in its attachment segment's own frame, and the trunk-as-one-body
checks are skipped. Frame counts are meant at 120 Hz and shrink with the rate below it (`_for_rate`).

Output: `Markers` with the marker set's names in its order, NaN where unlabelled; ``residuals`` carried
from the trajectories. Info: ``confidence`` per marker (0 to 1, samples-weighted over its pieces: how far
the chosen label's cost beats the second's, a quarter of the cost scale giving 1; 1 for the seed, 0.5 for
re-seeded pieces), ``trajectories`` (input), ``used`` (labelled), ``unlabelled`` (ghosts mostly),
``unlabelled_samples``, ``swaps_repaired``, ``seed_frame`` (0-based, -1 if none), ``labelled_fraction``
(of the input samples).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from mocap.markerset import Markers, MarkerSet
from mocap.reconstruct._label_template import Template, make_template
from mocap.rotations.rigid import rigid_fit
from mocap.skeleton import Skeleton

__all__ = ["LabelOptions", "label_trajectories"]

_MISS = 10.0


@dataclass(frozen=True)
class LabelOptions:
    """Labelling parameters (metres, frames, degrees, metres per second): see the module docstring.

    seed_frames: frames of the seed window (trajectories seen in 80 % of it take part);
    seed_stats_frames: frames from the window's start over which pair distances are compared (markers
    on neighbouring segments can look rigid for a moment); rigid_spread: largest 5-95 % spread of the
    distance of two markers on one joint over those frames; seed_fraction: share of the marker set that
    must be seen to seed; seed_min_length: trajectories shorter than this do not take part in the seed;
    tol_exact: error allowed on an exact (same-joint) distance; tol_bound: slack on the distance bounds;
    upright_tolerance_deg: tilt allowed for trunk segments at the seed; trunk_tol: largest distance of a
    trunk marker from the trunk's rigid fit to the rest template at the seed (the trunk bends little);
    trunk_twist_deg: largest rotation between two trunk segments at the seed; max_speed: continuity limit
    between pieces of one label; min_length: shorter trajectories are left unlabelled; margin: the best
    candidate's cost must be at least ``margin`` below the second's (cost: the squared exact-distance
    error in units of tol_exact, 3 without one; plus half the squared prediction error in units of its
    tolerance, capped at 2, 2 without one; plus 10 times the share of frames breaking a bound);
    short_length: pieces shorter than this need exact evidence; eval_frames: at most this many frames of
    a trajectory are compared (evenly spread); swap_min_frames: consecutive inconsistent samples that
    split a trajectory; max_nodes: search budget of the seed; max_reseeds: further searches where long
    unlabelled pieces remain; max_gap: frames a label's prediction reaches across a gap; pred_tol,
    pred_growth: tolerance of the neighbour prediction (metres, plus metres per frame of gap);
    pred_max_gap: frames beyond which a prediction is no evidence; joint_tol: largest disagreement of two
    adjacent segments' rigid fits (three or more markers each) on the joint between them at the seed."""

    seed_frames: int = 30
    seed_stats_frames: int = 120
    rigid_spread: float = 0.01
    seed_fraction: float = 0.8
    seed_min_length: int = 20
    tol_exact: float = 0.005
    tol_bound: float = 0.01
    upright_tolerance_deg: float = 60.0
    trunk_tol: float = 0.1
    trunk_twist_deg: float = 90.0
    max_speed: float = 15.0
    min_length: int = 3
    margin: float = 1.0
    short_length: int = 10
    eval_frames: int = 60
    swap_min_frames: int = 1
    max_nodes: int = 20_000
    max_gap: int = 240
    max_reseeds: int = 20
    pred_tol: float = 0.03
    pred_growth: float = 0.0005
    pred_max_gap: int = 60
    joint_tol: float = 0.02


class _Seed:
    """Depth-first search with forward checking for the seed window's labels."""

    def __init__(self, tpl: Template, opt: LabelOptions, x: np.ndarray, fixed: np.ndarray | None = None):
        # x: (W, C, 3) candidate positions over the window (NaN where unseen).
        self.tpl, self.opt = tpl, opt
        m = tpl.rest.shape[0]
        c = x.shape[1]
        d = np.linalg.norm(x[:, :, None] - x[:, None], axis=-1)  # (W, C, C)
        # Robust statistics over the window (NaN sorts last): median and 5th / 95th percentiles.
        ds = np.sort(d, axis=0)
        n = np.isfinite(d).sum(axis=0)
        ok = n > 0
        nm = np.maximum(n - 1, 0)

        def pick(frac):
            i = np.floor(frac * nm + 0.5).astype(np.int64)[None]
            return np.take_along_axis(ds, i, axis=0)[0]

        med = np.where(ok, pick(0.5), np.nan)
        q = np.stack([np.where(ok, pick(0.05), np.nan), np.where(ok, pick(0.95), np.nan)])
        ex = tpl.exact[:, :, None, None]
        dev = np.abs(med[None, None] - tpl.lo[:, :, None, None])  # lo == hi for exact pairs
        spread = (q[1] - q[0])[None, None]
        compat_ex = (dev < opt.tol_exact) & (spread < opt.rigid_spread)
        compat_bd = ((q[0][None, None] >= tpl.lo[:, :, None, None] - opt.tol_bound)
                     & (q[1][None, None] <= tpl.hi[:, :, None, None] + opt.tol_bound))
        self.compat = np.where(ex, compat_ex, compat_bd) & ok[None, None]
        eye = np.eye(c, dtype=bool)
        self.compat &= ~eye[None, None]
        self.cost = np.where(ex, (dev / opt.tol_exact) ** 2, 0.0)
        # Reference frame for the rigid checks: the window frame where most candidates are seen; a
        # candidate unseen there takes its nearest seen frame.
        seen = np.isfinite(x).all(axis=-1)
        ref = int(np.argmax(seen.sum(axis=1)))
        y = x[ref].copy()
        for k in np.flatnonzero(~seen[ref]):
            fr = np.flatnonzero(seen[:, k])
            if fr.size:
                y[k] = x[fr[np.argmin(np.abs(fr - ref))], k]
        self.y = y
        self.m, self.c = m, c
        self.best_cost = np.inf
        self.best = None
        self.nodes = 0
        self.floor = _MISS * max(0, m - c) + 0.5  # a solution this cheap is not improved on
        # fixed: (C,) the label a candidate already carries, or -1
        self.fixed = np.full(c, -1, dtype=np.int64) if fixed is None else np.asarray(fixed, dtype=np.int64)
        self.n_exact = tpl.exact.sum(axis=1)
        self.cos_up = np.cos(np.radians(opt.upright_tolerance_deg))
        self.up = (tpl.up if tpl.up is not None else np.tile([0.0, 0.0, 1.0], (m, 1)))
        self.attach = (np.unique(tpl.side_joint[tpl.side_joint >= 0]) if tpl.side_joint is not None
                       else np.zeros(0, dtype=np.int64))
        self.group_of = np.full(m, -1)
        for g, idx in enumerate(tpl.groups):
            self.group_of[idx] = g

    def _rigid_ok(self, asg: np.ndarray, a: int) -> bool:
        g = self.group_of[a]
        if g < 0:
            return True
        idx = self.tpl.groups[g]
        idx = idx[asg[idx] >= 0]
        if idx.size < 3:
            return True
        fit = rigid_fit(self.tpl.rest[idx], self.y[asg[idx]])
        if not np.isfinite(fit.rms) or fit.rms > self.opt.tol_exact:
            return False
        if self.tpl.upright[a] and (fit.R @ self.up[a])[2] < self.cos_up:
            return False
        return True

    def _attach_fits(self, asg: np.ndarray) -> dict:
        """For a template whose rest pose does not stand: per trunk joint with mirror limbs and three or
        more labelled markers, the rigid fit of its markers (rest to the window)."""
        out = {}
        for c in self.attach:
            idx = np.flatnonzero((self.tpl.joint == c) & (asg >= 0))
            if idx.size >= 3:
                out[c] = rigid_fit(self.tpl.rest[idx], self.y[asg[idx]])
        return out

    def _lateral(self, labels: np.ndarray, frags: np.ndarray, fits: dict) -> np.ndarray:
        """(L, F) how far candidate ``frags`` lie on label ``labels``' own side of its attachment's plane
        of symmetry (metres, in that segment's frame; > 0 right side; NaN where no fit tells)."""
        out = np.full((labels.size, frags.size), np.nan)
        sj = self.tpl.side_joint
        for i, a in enumerate(labels.tolist()):
            fit = fits.get(int(sj[a])) if sj[a] >= 0 else None
            if fit is None:
                continue
            local = (self.y[frags] - fit.dst_mean) @ fit.R + fit.src_mean
            out[i] = (local - self.tpl.side_mid[a]) @ self.tpl.side_axis[a]
        return out

    def _trunk_ok(self, asg: np.ndarray) -> bool:
        """The trunk's labelled markers (root to head) fit the rest template as one body within
        ``trunk_tol``, and its segments with three or more labelled markers turn less than
        ``trunk_twist_deg`` from one another (a head facing backwards, or front and back markers
        swapped, do not)."""
        if not self.tpl.standing:  # the rest pose is no body pose: each segment's own fit is all there is
            return True
        idx = np.flatnonzero(self.tpl.upright & (asg >= 0))
        if idx.size < 4 or np.unique(self.tpl.joint[idx]).size < 2:
            return True
        rots = []
        for g in self.tpl.groups:
            gi = g[self.tpl.upright[g] & (asg[g] >= 0)]
            if gi.size >= 3:
                rots.append(rigid_fit(self.tpl.rest[gi], self.y[asg[gi]]).R)
        cos_max = np.cos(np.radians(self.opt.trunk_twist_deg))
        for i in range(len(rots)):
            for j in range(i + 1, len(rots)):
                if (np.trace(rots[i].T @ rots[j]) - 1) / 2 < cos_max:
                    return False
        y = self.y[asg[idx]]
        a = self.tpl.rest[idx]
        fit = rigid_fit(a, y)
        res = (y - fit.dst_mean) - (a - fit.src_mean) @ fit.R.T
        return bool(np.sqrt((res ** 2).sum(axis=1)).max() < self.opt.trunk_tol)

    def _hypotheses(self, unit: np.ndarray) -> list[tuple[np.ndarray, float]]:
        """Assignments (fragment per marker of ``unit``, -1 missing) consistent with the exact distances
        and the rigid checks, with their cost; two or more markers matched, or one (a single marker)."""
        out = []
        k = unit.size
        cur = np.full(k, -1, dtype=np.int64)

        def rec(i, cost):
            if i == k:
                n = int((cur >= 0).sum())
                if n >= 2 or (n == 1 and k == 1):
                    out.append((cur.copy(), cost + _MISS * (k - n)))
                return
            a = unit[i]
            ok = np.ones(self.c, dtype=bool)
            extra = np.zeros(self.c)
            for jj in range(i):
                if cur[jj] >= 0:
                    ok &= self.compat[a, unit[jj], :, cur[jj]]
                    extra += self.cost[a, unit[jj], :, cur[jj]]
            ok[cur[cur >= 0]] = False
            for f in np.flatnonzero(ok):
                cur[i] = f
                asg = np.full(self.m, -1, dtype=np.int64)
                asg[unit[:i + 1]] = cur[:i + 1]
                if self._rigid_ok(asg, a):
                    rec(i + 1, cost + float(extra[f]))
            cur[i] = -1
            rec(i + 1, cost)

        rec(0, 0.0)
        out.sort(key=lambda h: h[1])
        return out

    def solve(self) -> np.ndarray:
        tpl = self.tpl
        units = [g for g in tpl.groups]
        hyps = [self._hypotheses(u) for u in units]
        self.floor = _MISS * max(0, sum(u.size for u in units) - self.c) + 0.5
        self.units, self.hyps = units, hyps
        # Units whose best hypothesis has a symmetric twin (the same trajectories in another order at
        # about the same cost, e.g. a rectangle of head markers turned half round) go after the others.
        self.twin = []
        for hs in hyps:
            twin = False
            if hs and (hs[0][0] >= 0).sum() >= 2:
                key = set(hs[0][0][hs[0][0] >= 0].tolist())
                twin = any(set(h[h >= 0].tolist()) == key and c - hs[0][1] < 1.0
                           for h, c in hs[1:] if (h >= 0).sum() == len(key))
            self.twin.append(twin)
        self.hmat = [np.array([h for h, _ in hs], dtype=np.int64).reshape(len(hs), u.size)
                     for hs, u in zip(hyps, units, strict=True)]
        self.hcost = [np.array([c for _, c in hs], dtype=np.float64) for hs in hyps]
        self._joint_predictions()
        asg = np.full(self.m, -1, dtype=np.int64)
        fc = np.flatnonzero(self.fixed >= 0)
        asg[self.fixed[fc]] = fc
        opts = {}
        for v, u in enumerate(units):
            idx = np.arange(len(hyps[v]))
            hm = self.hmat[v]
            inside = asg[u] >= 0
            if inside.any():  # hypotheses must keep the labels already given
                idx = idx[(hm[:, inside] == asg[u][inside]).all(axis=1)] if hm.size else idx
            out_l = np.setdiff1d(self.fixed[fc], u)
            if out_l.size:
                idx = self._filter(v, idx, out_l, asg[out_l])
            if inside.all():
                idx = idx[:1]
            elif self.adj:  # the joints shared with segments already labelled
                idx = self._joint_consistent(v, idx, asg)
            opts[v] = idx
        if units:
            self._dfs_units(asg, opts, 0.0)
        best = self._unique(self.best) if self.best is not None else asg
        return self._singles(best)

    def _joint_predictions(self) -> None:
        """Per unit and hypothesis with three or more markers: where its rigid fit puts the segment's own
        joint and its children's joints (NaN otherwise). Adjacent segments must agree on the joint between
        them within ``joint_tol``: the check that tells apart segments whose markers happen to form
        alike triangles (three markers on every segment)."""
        tpl = self.tpl
        self.adj = {}
        self.jpred = []
        if tpl.joint_rest is None:
            self.jpred = [None] * len(self.units)
            return
        ujoint = [int(tpl.joint[u[0]]) for u in self.units]
        unit_of = {j: v for v, j in enumerate(ujoint)}
        for v, j in enumerate(ujoint):
            p = int(tpl.parents[j])
            if p in unit_of:
                w = unit_of[p]
                self.adj.setdefault(v, []).append((w, j))  # w (parent) and v share joint j
                self.adj.setdefault(w, []).append((v, j))
        for v, u in enumerate(self.units):
            hm = self.hmat[v]
            j = ujoint[v]
            pred = {}
            if hm.shape[0]:
                valid = hm >= 0
                n3 = valid.sum(axis=1) >= 3
                src = np.broadcast_to(tpl.rest[u], hm.shape + (3,))
                dst = np.where(valid[..., None], self.y[np.maximum(hm, 0)], 0.0)
                shared = [j] + [jj for _w, jj in self.adj.get(v, []) if jj != j]
                if n3.any():
                    fit = rigid_fit(src[n3], dst[n3], valid[n3].astype(float))
                    for jj in shared:
                        pj = np.full((hm.shape[0], 3), np.nan)
                        pj[n3] = fit.dst_mean + np.einsum("nij,nj->ni", fit.R,
                                                          tpl.joint_rest[jj] - fit.src_mean)
                        pred[jj] = pj
            self.jpred.append(pred)

    def _pair_keep(self, w: int, idx: np.ndarray, v: int, hv: np.ndarray, kv: int, jj: int) -> np.ndarray:
        """The hypotheses ``idx`` of unit ``w`` consistent on joint ``jj`` with unit ``v`` placed as ``hv``
        (hypothesis ``kv``, -1 if not one of v's): a joint is a point of both segments, so where one
        side's fit (three or more markers) places it, it lies at exact distances from the other side's
        markers, and two fits place it at one spot (within ``joint_tol``)."""
        tol = self.opt.joint_tol
        tpl = self.tpl
        keep = np.ones(idx.size, dtype=bool)
        hm = self.hmat[w][idx]  # (n, k)
        pv = self.jpred[v].get(jj) if kv >= 0 else None
        pv = pv[kv] if pv is not None and np.isfinite(pv[kv]).all() else None
        if pv is not None:
            valid = hm >= 0
            d = np.linalg.norm(self.y[np.maximum(hm, 0)] - pv, axis=-1)
            want = np.linalg.norm(tpl.rest[self.units[w]] - tpl.joint_rest[jj], axis=-1)
            keep &= np.where(valid, np.abs(d - want[None]), 0.0).max(axis=1) <= tol
        pw = self.jpred[w].get(jj)
        if pw is not None:
            pw = pw[idx]  # (n, 3), NaN for hypotheses of fewer than three markers
            if pv is not None:
                keep &= ~(np.linalg.norm(pw - pv, axis=1) > tol)
            sel = hv >= 0
            if sel.any():
                d = np.linalg.norm(self.y[hv[sel]][None] - pw[:, None], axis=-1)  # (n, s)
                want = np.linalg.norm(tpl.rest[self.units[v][sel]] - tpl.joint_rest[jj], axis=-1)
                keep &= ~(np.abs(d - want[None]).max(axis=1) > tol)
        return idx[keep]

    def _joint_filter(self, v: int, k: int, opts: dict) -> dict:
        """``opts`` with the hypotheses of units adjacent to ``v`` that disagree with ``v``'s hypothesis
        ``k`` on their shared joint dropped."""
        if not self.adj.get(v):
            return opts
        out = dict(opts)
        hv = self.hmat[v][k]
        for w, jj in self.adj[v]:
            if w in out and out[w].size:
                out[w] = self._pair_keep(w, out[w], v, hv, k, jj)
        return out

    def _joint_consistent(self, v: int, idx: np.ndarray, asg: np.ndarray) -> np.ndarray:
        """The hypotheses ``idx`` of unit ``v`` consistent on the shared joints with the adjacent
        segments placed in ``asg``."""
        for w, jj in self.adj.get(v, []):
            if not idx.size:
                break
            hw = asg[self.units[w]]
            if not (hw >= 0).any():
                continue
            kw = np.flatnonzero((self.hmat[w] == hw).all(axis=1)) if self.hmat[w].size else np.zeros(0, int)
            idx = self._pair_keep(v, idx, w, hw, int(kw[0]) if kw.size else -1, jj)
        return idx

    def _singles(self, asg: np.ndarray) -> np.ndarray:
        """The labels left (single markers, and markers of segments seen alone): a label goes to a
        trajectory when each is the other's only fit with everything placed (distance bounds, and the
        side of the trunk for limb markers), repeatedly."""
        asg = asg.copy()
        for _ in range(self.m):
            free_l = np.flatnonzero(asg < 0)
            used = np.zeros(self.c, dtype=bool)
            used[asg[asg >= 0]] = True
            free_f = np.flatnonzero(~used)
            if not free_l.size or not free_f.size:
                break
            placed = np.flatnonzero(asg >= 0)
            if placed.size:
                feas = self.compat[free_l[:, None, None], placed[None, None, :], free_f[None, :, None],
                                   asg[placed][None, None, :]].all(axis=2)
            else:
                feas = np.ones((free_l.size, free_f.size), dtype=bool)
            side = self._side_of(asg) if self.tpl.standing else None
            if not self.tpl.standing:
                lat = self._lateral(free_l, free_f, self._attach_fits(asg))
                feas &= ~(lat <= 0)
            if side is not None:
                limb = ~self.tpl.upright[free_l] & (np.abs(self.tpl.rest[free_l, 0]) >= 0.1)
                want = np.sign(self.tpl.rest[free_l, 0])
                feas &= ~limb[:, None] | (np.sign(side[free_f])[None, :] == want[:, None])
            if self.adj:
                feas &= self._joint_feasible(asg, free_l, free_f)
            one = (feas.sum(axis=1) == 1) & (feas.sum(axis=0)[np.argmax(feas, axis=1)] == 1)
            if not one.any():
                break
            for i in np.flatnonzero(one):
                asg[free_l[i]] = free_f[int(np.argmax(feas[i]))]
        return asg

    def _joint_feasible(self, asg: np.ndarray, labels: np.ndarray, frags: np.ndarray) -> np.ndarray:
        """(L, F) False where a joint placed by an adjacent segment's fit is not at the label's exact
        distance from the trajectory (within ``joint_tol``)."""
        out = np.ones((labels.size, frags.size), dtype=bool)
        unit_of = np.full(self.m, -1)
        for v, u in enumerate(self.units):
            unit_of[u] = v
        placed = {}
        for i, a in enumerate(labels.tolist()):
            v = int(unit_of[a])
            if v < 0:
                continue
            for w, jj in self.adj.get(v, []):
                key = (w, jj)
                if key not in placed:
                    hw = asg[self.units[w]]
                    pv = self.jpred[w].get(jj)
                    kw = (np.flatnonzero((self.hmat[w] == hw).all(axis=1))
                          if pv is not None and (hw >= 0).sum() >= 3 else np.zeros(0, dtype=np.int64))
                    placed[key] = pv[kw[0]] if kw.size and np.isfinite(pv[kw[0]]).all() else None
                pos = placed[key]
                if pos is None:
                    continue
                want = float(np.linalg.norm(self.tpl.rest[a] - self.tpl.joint_rest[jj]))
                out[i] &= np.abs(np.linalg.norm(self.y[frags] - pos, axis=1) - want) <= self.opt.joint_tol
        return out

    def _side_of(self, asg: np.ndarray):
        """(C,) lateral coordinate of every candidate in the trunk's frame (rest axes), or None."""
        idx = np.flatnonzero(self.tpl.upright & (asg >= 0))
        if idx.size < 3:
            return None
        a, y = self.tpl.rest[idx], self.y[asg[idx]]
        fit = rigid_fit(a, y)
        return ((self.y - fit.dst_mean) @ fit.R + fit.src_mean)[:, 0]

    def _unique(self, asg: np.ndarray) -> np.ndarray:
        """Drop labels the window does not determine: a segment's labels when the same trajectories in
        another order fit as well (e.g. heel and toe with no ankle in view), and a label resting on one
        trajectory alone when another unplaced label would fit it as well (one head marker: which?)."""
        out = asg.copy()
        fixed_frag = self.fixed >= 0
        for v, u in enumerate(self.units):
            placed_u = u[asg[u] >= 0]
            if not placed_u.size or fixed_frag[asg[placed_u]].any():
                continue
            others = np.flatnonzero(asg >= 0)
            others = others[~np.isin(others, u)]
            h_now = asg[u]
            frags = set(h_now[h_now >= 0].tolist())
            # another order of the same trajectories on this segment, consistent with the rest
            hm = self.hmat[v]
            same = np.array([set(h[h >= 0].tolist()) == frags and not np.array_equal(h, h_now) for h in hm],
                            dtype=bool)
            idx = np.flatnonzero(same)
            if idx.size and others.size:
                idx = self._filter(v, idx, others, asg[others])
            if idx.size and self.adj:
                idx = self._joint_consistent(v, idx, asg)
            cost_now = self.hcost[v][np.flatnonzero([np.array_equal(h, h_now) for h in hm])]
            base = float(cost_now.min()) if cost_now.size else 0.0
            idx = idx[self.hcost[v][idx] < base + 1.0] if idx.size else idx
            trunk = bool(self.tpl.upright[u].any())
            sides = self._side_errors(asg)
            twin = False
            for k in idx:
                alt = asg.copy()
                alt[u] = hm[k]
                if (not trunk or self._trunk_ok(alt)) and self._side_errors(alt) <= sides:
                    twin = True
                    break
            if twin:
                out[u] = -1
                continue
            if placed_u.size == 1:
                a = int(placed_u[0])
                f = int(asg[a])
                free = np.flatnonzero(asg < 0)
                if free.size:
                    ok = (self.compat[free[:, None], others[None, :], f, asg[others][None, :]].all(axis=1)
                          if others.size else np.ones(free.size, dtype=bool))
                    if ok.any():
                        out[a] = -1
        return out

    def _side_errors(self, asg: np.ndarray) -> int:
        """Limb markers on the wrong side of the trunk's plane of symmetry (left markers to the right):
        distances cannot tell a mirror image, the trunk's orientation can (without a standing rest pose:
        each limb's attachment segment's own frame)."""
        if not self.tpl.standing:
            lab = np.flatnonzero((self.tpl.side_joint >= 0) & (asg >= 0))
            if not lab.size:
                return 0
            fits = self._attach_fits(asg)
            lat = np.diagonal(self._lateral(lab, asg[lab], fits))
            return int((lat <= 0).sum())
        idx = np.flatnonzero(self.tpl.upright & (asg >= 0))
        if idx.size < 3:
            return 0
        a, y = self.tpl.rest[idx], self.y[asg[idx]]
        fit = rigid_fit(a, y)
        limb = np.flatnonzero(~self.tpl.upright & (asg >= 0) & (np.abs(self.tpl.rest[:, 0]) >= 0.1))
        if not limb.size:
            return 0
        local = (self.y[asg[limb]] - fit.dst_mean) @ fit.R + fit.src_mean
        return int((np.sign(local[:, 0]) != np.sign(self.tpl.rest[limb, 0])).sum())

    def _filter(self, v: int, idx: np.ndarray, unit: np.ndarray, h: np.ndarray) -> np.ndarray:
        """The hypotheses ``idx`` of unit ``v`` consistent with ``unit`` placed as ``h``."""
        sel = h >= 0
        if not sel.any() or not idx.size:
            return idx
        mk, hv = unit[sel], h[sel]
        hm = self.hmat[v][idx]  # (n, k)
        valid = hm >= 0
        used = np.zeros(self.c + 1, dtype=bool)
        used[hv] = True
        clash = (used[hm] & valid).any(axis=1)
        uv = self.units[v]
        comp = self.compat[uv[None, :, None], mk[None, None, :], hm[:, :, None], hv[None, None, :]]
        good = (comp | ~valid[:, :, None]).all(axis=(1, 2)) & ~clash
        return idx[good]

    def _dfs_units(self, asg: np.ndarray, opts: dict, cost: float) -> None:
        self.nodes += 1
        if self.nodes > self.opt.max_nodes or self.best_cost <= self.floor:
            return
        if not opts:
            cost += _MISS * 0.5 * self._side_errors(asg)
            if cost < self.best_cost:
                self.best_cost, self.best = cost, asg.copy()
            return
        bound = cost
        for v, idx in opts.items():
            bound += float(self.hcost[v][idx].min()) if idx.size else _MISS * self.units[v].size
        if bound >= self.best_cost:
            return
        # Units without a symmetric twin first, largest first, then the fewest options.
        u = min(opts, key=lambda v: (self.twin[v], -self.units[v].size, opts[v].size))
        unit = self.units[u]
        trunk = bool(self.tpl.upright[unit].any())
        rest = {v: i for v, i in opts.items() if v != u}
        for k in opts[u]:
            c = float(self.hcost[u][k])
            if cost + c >= self.best_cost:
                break
            h = self.hmat[u][k]
            asg[unit] = h
            if trunk and not self._trunk_ok(asg):
                asg[unit] = -1
                continue
            sub = self._joint_filter(u, int(k), {v: self._filter(v, i, unit, h) for v, i in rest.items()})
            self._dfs_units(asg, sub, cost + c)
            asg[unit] = -1
            if self.nodes > self.opt.max_nodes or self.best_cost <= self.floor:
                return
        self._dfs_units(asg, rest, cost + _MISS * unit.size)


class _State:
    """Labelled positions, which piece carries each (frame, label), and the pieces of trajectories."""

    def __init__(self, tracks: Markers, tpl: Template, opt: LabelOptions):
        self.x = np.asarray(tracks.positions)
        self.vis = np.isfinite(self.x).all(axis=-1)
        self.tpl, self.opt = tpl, opt
        n_f = self.x.shape[0]
        m = tpl.rest.shape[0]
        self.lp = np.full((n_f, m, 3), np.nan)
        self.owner = np.full((n_f, m), -1, dtype=np.int64)
        # Each label's neighbours for predictions: its segment's markers, then those of the adjacent
        # segments (nearest at rest first), then two joints away if that leaves fewer than three.
        rd = np.linalg.norm(tpl.rest[:, None] - tpl.rest[None], axis=-1)
        key = np.where(tpl.hops <= 1, 0.0, np.where(tpl.hops <= 2, 10.0, 100.0)) + rd
        np.fill_diagonal(key, np.inf)
        k = min(6, max(m - 1, 1))
        nb = np.argsort(key, axis=1)[:, :k]
        self.neighbours = nb
        # Joint evidence: a joint is a point of the two segments it joins, so its distance to each marker
        # of one is exact; where the other segment has three or more labelled markers, its fit places
        # the joint. Per label up to K joints: index into the (F, 2J) predictions (J + j: by j's own
        # segment, j: by its parent's), and the exact distance (NaN: none).
        self._setup_joints()
        # pieces: column, first frame, last frame (inclusive), label (-1), confidence, previous label
        self.pieces: list[list] = []
        for t in range(self.x.shape[1]):
            fr = np.flatnonzero(self.vis[:, t])
            if fr.size:
                self.pieces.append([t, int(fr[0]), int(fr[-1]), -1, 0.0, -1])

    def _setup_joints(self) -> None:
        tpl = self.tpl
        m = tpl.rest.shape[0]
        self.jgroups = [g for g in tpl.groups if g.size >= 3]
        self.jp = None
        self.jdirty = True
        if tpl.joint_rest is None or not self.jgroups:
            self.jidx = np.zeros((m, 0), dtype=np.int64)
            self.jwant = np.zeros((m, 0))
            return
        n_j = tpl.joint_rest.shape[0]
        fitted = {int(tpl.joint[g[0]]) for g in self.jgroups}
        rows = []
        for a in range(m):
            s_ = int(tpl.joint[a])
            r = []
            p = int(tpl.parents[s_])
            if p in fitted:
                r.append((s_, s_))  # s's own joint, placed by the parent's fit
            for c in np.flatnonzero(tpl.parents == s_).tolist():
                if c in fitted:
                    r.append((n_j + c, c))  # a child's joint, placed by the child's fit
            rows.append(r)
        k = max((len(r) for r in rows), default=0)
        self.jidx = np.full((m, k), -1, dtype=np.int64)
        self.jwant = np.full((m, k), np.nan)
        for a, r in enumerate(rows):
            for i, (ix, jj) in enumerate(r):
                self.jidx[a, i] = ix
                self.jwant[a, i] = float(np.linalg.norm(tpl.rest[a] - tpl.joint_rest[jj]))

    def joint_positions(self) -> np.ndarray:
        """(F, 2J, 3) joints placed by the fits of the labelled segments (NaN where fewer than three of a
        segment's markers are labelled); recomputed after labels change."""
        if self.jp is not None and not self.jdirty:
            return self.jp
        tpl = self.tpl
        n_f = self.lp.shape[0]
        n_j = tpl.joint_rest.shape[0] if tpl.joint_rest is not None else 0
        jp = np.full((n_f, 2 * n_j, 3), np.nan)
        for g in self.jgroups:
            sub = self.lp[:, g]
            w = np.isfinite(sub).all(axis=-1)
            ok = w.sum(axis=1) >= 3
            if not ok.any():
                continue
            j = int(tpl.joint[g[0]])
            fit = rigid_fit(tpl.rest[g], np.nan_to_num(sub[ok]), w[ok].astype(float))
            kids = np.flatnonzero(tpl.parents == j)
            for col, jj in [(n_j + j, j)] + [(int(c), int(c)) for c in kids]:
                jp[ok, col] = fit.dst_mean + np.einsum("fij,fj->fi", fit.R, tpl.joint_rest[jj] - fit.src_mean)
        self.jp, self.jdirty = jp, False
        return jp

    def frames(self, p: int) -> np.ndarray:
        col, s, e = self.pieces[p][:3]
        return s + np.flatnonzero(self.vis[s:e + 1, col])

    def set_label(self, p: int, a: int, conf: float) -> None:
        col = self.pieces[p][0]
        fr = self.frames(p)
        self.lp[fr, a] = self.x[fr, col]
        self.owner[fr, a] = p
        self.pieces[p][3] = a
        self.pieces[p][4] = conf
        self.jdirty = True

    def clear(self, p: int) -> None:
        a = self.pieces[p][3]
        if a >= 0:
            fr = self.frames(p)
            self.lp[fr, a] = np.nan
            self.owner[fr, a] = -1
            self.jdirty = True
        self.pieces[p][3] = -1

    def evaluate(self, p: int) -> tuple[np.ndarray, np.ndarray]:
        """Per label: the cost of giving piece ``p`` that label (inf: not acceptable), and whether any
        evidence (exact distances or a prediction) bears on it."""
        tpl, opt = self.tpl, self.opt
        m = tpl.rest.shape[0]
        col = self.pieces[p][0]
        fr = self.frames(p)
        free = ~(self.owner[fr] >= 0).any(axis=0)
        cost = np.full(m, np.inf)
        if not free.any():
            return cost, np.zeros(m, bool)
        if fr.size > opt.eval_frames:
            fr_e = fr[np.linspace(0, fr.size - 1, opt.eval_frames).round().astype(np.int64)]
        else:
            fr_e = fr
        xi = self.x[fr_e, col]  # (E, 3)
        d = np.linalg.norm(self.lp[fr_e] - xi[:, None], axis=-1)  # (E, M) NaN where unlabelled
        seen = np.isfinite(d)
        # Exact evidence: per frame and candidate label, mean |d - D| over its visible segment partners.
        ex = tpl.exact[None] & seen[:, None, :]  # (E, Ma, Mb)
        n_ex = ex.sum(axis=2)
        err = np.where(ex, np.abs(np.where(seen, d, 0.0)[:, None, :] - tpl.lo[None]), 0.0).sum(axis=2)
        has_ex = (n_ex > 0).sum(axis=0) >= min(3, fr_e.size)
        e_t = np.where(n_ex > 0, err / np.maximum(n_ex, 1), np.nan)
        e_med = np.full(m, np.nan)
        if has_ex.any():
            sub = np.sort(e_t[:, has_ex], axis=0)  # NaN last
            k = (np.isfinite(sub).sum(axis=0) - 1) // 2
            e_med[has_ex] = sub[k, np.arange(sub.shape[1])]
        # Bounds: share of frames where some labelled marker is out of reach (or too close).
        dd = np.where(seen, d, np.nan)[:, None, :]
        with np.errstate(invalid="ignore"):
            viol = np.fmax(tpl.lo[None] - dd, dd - tpl.hi[None])
        viol = np.where(np.isnan(viol), -np.inf, viol).max(axis=2)
        bad_frac = (viol > opt.tol_bound).mean(axis=0)
        # Joints placed by the adjacent segments' fits: median over the frames of the mean distance error.
        has_j = np.zeros(m, dtype=bool)
        e_j = np.full(m, np.nan)
        if self.jidx.shape[1]:
            jp = self._jp_now[fr_e] if self._jp_now is not None else self.joint_positions()[fr_e]
            pts = jp[:, np.maximum(self.jidx, 0)]  # (E, M, K, 3)
            dj = np.abs(np.linalg.norm(pts - xi[:, None, None], axis=-1) - self.jwant[None])
            dj = np.where((self.jidx >= 0)[None], dj, np.nan)
            nj = np.isfinite(dj).sum(axis=2)
            ej_t = np.where(nj > 0, np.nansum(dj, axis=2) / np.maximum(nj, 1), np.nan)  # (E, M)
            has_j = (nj > 0).sum(axis=0) >= min(3, fr_e.size)
            if has_j.any():
                sub = np.sort(ej_t[:, has_j], axis=0)
                kk = (np.isfinite(sub).sum(axis=0) - 1) // 2
                e_j[has_j] = sub[kk, np.arange(sub.shape[1])]
        # Prediction from the label's neighbours, at both ends of the piece.
        pr = self._prediction(fr[0], fr[-1], self.x[fr[0], col], self.x[fr[-1], col], free)
        has_pr = np.isfinite(pr)
        ok = free & (bad_frac < 0.05)
        # Exact distances decide; a prediction alone must be close; a far prediction rejects a label
        # only without exact evidence (the label's last piece may be the one that was wrong).
        ok &= np.where(has_ex, e_med < opt.tol_exact, has_pr & (pr < 0.5))
        ok &= ~(~has_ex & has_pr & (pr > 3.0))
        if fr.size < opt.short_length:  # short pieces (stray ghosts mostly): exact evidence, and close
            ok &= has_ex & (e_med < 0.5 * opt.tol_exact) & ~(has_pr & (pr > 1.0))
        ok &= ~(has_j & (e_j > opt.joint_tol))
        c = (np.where(has_j, (e_j / (0.5 * opt.tol_exact)) ** 2, 0.0)
             + np.where(has_ex, (e_med / opt.tol_exact) ** 2, 3.0)
             + np.where(has_pr, 0.5 * np.minimum(pr, 2.0) ** 2, 2.0) + 10.0 * bad_frac)
        cost[ok] = c[ok]
        return cost, has_ex | has_pr

    def _prediction(self, s: int, e: int, xs: np.ndarray, xe: np.ndarray, labels: np.ndarray) -> np.ndarray:
        """Per label (NaN where none): distance from the piece's first (last) sample to where the label's
        neighbours put it, moved rigidly from the label's last sample before (first after), in units of
        the tolerance ``pred_tol`` (grown by ``pred_growth`` per frame of gap); the worse end."""
        opt = self.opt
        m = self.tpl.rest.shape[0]
        out = np.full(m, np.nan)
        labs = np.flatnonzero(labels)
        if not labs.size:
            return out
        n_f = self.lp.shape[0]
        for side in (0, 1):
            if side == 0:
                lo = max(0, s - opt.max_gap)
                seg = self.owner[lo:s, labs] >= 0
                if not seg.size:
                    continue
                has = seg.any(axis=0)
                ref = lo + seg.shape[0] - 1 - np.argmax(seg[::-1], axis=0)
                t, x = s, xs
            else:
                hi = min(n_f, e + 1 + opt.max_gap)
                seg = self.owner[e + 1:hi, labs] >= 0
                if not seg.size:
                    continue
                has = seg.any(axis=0)
                ref = e + 1 + np.argmax(seg, axis=0)
                t, x = e, xe
            if not has.any():
                continue
            la, ref = labs[has], ref[has]
            nb = self.neighbours[la]  # (L, K)
            p_ref = self.lp[ref[:, None], nb]  # (L, K, 3)
            p_now = self.lp[t, nb]  # (L, K, 3)
            w = (np.isfinite(p_ref).all(axis=-1) & np.isfinite(p_now).all(axis=-1)).astype(float)
            own = self.lp[ref, la]  # (L, 3)
            gap = np.abs(t - ref)
            pred = own.copy()  # without neighbours: the label stays where it was
            enough = w.sum(axis=1) >= 3
            if enough.any():
                fit = rigid_fit(np.nan_to_num(p_ref[enough]), np.nan_to_num(p_now[enough]), w[enough])
                pred[enough] = fit.dst_mean + np.einsum("lij,lj->li", fit.R, own[enough] - fit.src_mean)
            # Without three neighbours to carry it, only a loose reach check (a large value rejects,
            # none supports).
            tol = opt.pred_tol + opt.pred_growth * gap
            reach = opt.pred_tol + opt.max_speed * gap / self._rate
            raw = np.linalg.norm(x - pred, axis=-1)
            dist = np.where(enough & (gap <= opt.pred_max_gap), raw / tol,
                            np.where(raw > reach, 10.0, np.nan))
            out[la] = np.fmax(out[la], dist)
        return out

    _rate = 120.0
    _jp_now = None


def _segment_errors(st: _State) -> np.ndarray:
    """(F, M) mean exact-distance error of each labelled sample to its visible segment partners (NaN where
    there is none). Two exchanged markers still agree with each other, and the others disagree with both,
    so every marker of the segment shows it; the pieces are cut there and labelled again."""
    tpl = st.tpl
    lp = st.lp
    n_f, m = lp.shape[:2]
    out = np.full((n_f, m), np.nan)
    for g in tpl.groups:
        sub = lp[:, g]
        d = np.linalg.norm(sub[:, :, None] - sub[:, None], axis=-1)
        err = np.abs(d - tpl.lo[np.ix_(g, g)][None])
        mask = np.isfinite(err) & ~np.eye(g.size, dtype=bool)[None]
        n = mask.sum(axis=2)
        out[:, g] = np.where(n > 0, np.where(mask, err, 0.0).sum(axis=2) / np.maximum(n, 1), np.nan)
    return out


def _runs(mask: np.ndarray) -> list[tuple[int, int]]:
    """(start, stop) of the runs of True in a 1-D bool array."""
    d = np.diff(np.concatenate([[0], mask.astype(np.int8), [0]]))
    return list(zip(np.flatnonzero(d == 1).tolist(), np.flatnonzero(d == -1).tolist(), strict=True))


def _propagate(st: _State, order: list[int], counts: dict, near: tuple[int, int] | None = None) -> None:
    """Label the pieces ``order`` (in that order; long pieces first, then short ones), pass after pass
    while labels are added: a piece is evaluated again only once a piece near it in time was labelled
    (``near``: only the pieces near that window at first)."""
    opt = st.opt
    for min_len in (opt.short_length, opt.min_length):  # long pieces settle first, then short ones
        _passes(st, [p for p in order if st.pieces[p][3] < 0 and st.frames(p).size >= min_len], counts, near)


def _passes(st: _State, pending: list[int], counts: dict, near: tuple[int, int] | None = None) -> None:
    opt = st.opt
    if near is None:
        dirty = set(pending)
    else:  # only the pieces near a window where labels were just added
        lo, hi = near[0] - opt.max_gap, near[1] + opt.max_gap
        dirty = {p for p in pending if st.pieces[p][1] <= hi and st.pieces[p][2] >= lo}
    for _pass in range(8):
        changed = []
        st._jp_now = st.joint_positions()  # the joints as the labels stood at the pass's start
        for p in pending:
            if st.pieces[p][3] >= 0 or p not in dirty:
                continue
            dirty.discard(p)
            cost, _evidence = st.evaluate(p)
            fin = np.isfinite(cost)
            if not fin.any():
                continue
            o = np.argsort(cost)
            best = int(o[0])
            second = float(cost[o[1]]) if o.size > 1 else np.inf
            if second - cost[best] < opt.margin:
                continue  # two labels fit about as well: leave it for now
            conf = 1.0 if not np.isfinite(second) else float(min(1.0, (second - cost[best]) / 4.0))
            st.set_label(p, best, conf)
            changed.append(p)
            if st.pieces[p][5] >= 0 and st.pieces[p][5] != best:
                counts["swaps_repaired"] += 1
        if not changed:
            break
        # Pieces within max_gap of a newly labelled piece get another look.
        lo = np.array([st.pieces[p][1] for p in changed]) - opt.max_gap
        hi = np.array([st.pieces[p][2] for p in changed]) + opt.max_gap
        pending = [p for p in pending if st.pieces[p][3] < 0]
        for p in pending:
            s, e = st.pieces[p][1], st.pieces[p][2]
            if ((s <= hi) & (e >= lo)).any():
                dirty.add(p)


def _reseed(st: _State, order: list[int], counts: dict) -> None:
    """Where long unlabelled pieces remain (markers first seen after the seed, or left ambiguous), search
    again over a window there, the labelled pieces keeping their labels, then propagate again."""
    opt = st.opt
    n_f = st.vis.shape[0]
    tried: list[int] = []
    idle = 0
    for _round in range(opt.max_reseeds):
        long_un = [p for p in range(len(st.pieces)) if st.pieces[p][3] < 0
                   and st.frames(p).size >= opt.seed_min_length]
        if not long_un:
            return
        count = np.zeros(n_f + 1, dtype=np.int64)
        for p in long_un:
            count[st.pieces[p][1]] += 1
            count[st.pieces[p][2] + 1] -= 1
        count = np.cumsum(count)[:n_f]
        for t in tried:
            count[max(0, t - opt.seed_frames):t + opt.seed_frames] = 0
        t0 = int(np.argmax(count))
        if count[t0] < 1:
            return
        tried.append(t0)
        t1 = min(n_f, t0 + opt.seed_frames)
        cands, fixed = [], []
        for p, pc in enumerate(st.pieces):
            if pc[2] < t0 or pc[1] >= t1:
                continue
            fr = st.frames(p)
            inside = fr[(fr >= t0) & (fr < t1)]
            if inside.size >= 0.8 * (t1 - t0) and (pc[3] >= 0 or fr.size >= opt.seed_min_length):
                cands.append(p)
                fixed.append(pc[3])
        if len(cands) < 3:
            continue
        t2 = min(n_f, t0 + opt.seed_stats_frames)  # rigidity is judged over a longer stretch
        x = np.full((t2 - t0, len(cands), 3), np.nan)
        for k, p in enumerate(cands):
            fr = st.frames(p)
            fr = fr[(fr >= t0) & (fr < t2)]
            x[fr - t0, k] = st.x[fr, st.pieces[p][0]]
        asg = _Seed(st.tpl, opt, x, np.array(fixed)).solve()
        added = 0
        for a in np.flatnonzero(asg >= 0):
            p = cands[int(asg[a])]
            if st.pieces[p][3] >= 0:
                continue
            if (st.owner[st.frames(p), a] >= 0).any():
                continue
            st.set_label(p, int(a), 0.5)
            added += 1
        if added:
            _propagate(st, order, counts, near=(t0, t1))
            idle = 0
        else:
            idle += 1
            if idle >= 3:
                return


def _for_rate(opt: LabelOptions, rate: float) -> LabelOptions:
    """The frame counts of ``opt`` are meant at 120 Hz: below that, the seed window, the trajectory
    lengths that take part and the short-piece length shrink with the rate (the same time span), and
    the prediction's tolerance grows faster per frame."""
    from dataclasses import replace

    if not np.isfinite(rate) or rate <= 0 or rate >= 120.0:
        return opt
    r = rate / 120.0

    def sc(n: int, lo: int) -> int:
        return max(min(n, lo), int(round(n * r)))

    return replace(opt, seed_frames=sc(opt.seed_frames, 8),
                   seed_min_length=sc(opt.seed_min_length, 6), short_length=sc(opt.short_length, 5),
                   pred_growth=opt.pred_growth / r)


def label_trajectories(tracks: Markers, markerset: MarkerSet, skeleton: Skeleton, *,
                       options: LabelOptions | None = None) -> tuple[Markers, dict]:
    """Label the trajectories ``tracks`` (metres, e.g. from `track`) with ``markerset`` on ``skeleton``.

    Returns (Markers named as the marker set, in its order, NaN where no trajectory carries the label;
    residuals from ``tracks``; filled None) and an info dict (see the module docstring)."""
    opt = _for_rate(options or LabelOptions(), float(tracks.rate))
    tpl = make_template(markerset, skeleton)
    m = len(markerset)
    st = _State(tracks, tpl, opt)
    st._rate = tracks.rate
    n_f, n_t = st.vis.shape
    counts = {"swaps_repaired": 0}
    lengths = st.vis.sum(axis=0)
    seed_frame = -1
    if n_t and n_f:
        long_vis = st.vis & (lengths >= opt.seed_min_length)[None]
        seen = long_vis.sum(axis=1)
        need = int(np.ceil(opt.seed_fraction * m))
        hit = np.flatnonzero(seen >= need)
        f0 = int(hit[0]) if hit.size else int(np.argmax(seen))
        w = slice(f0, min(n_f, f0 + opt.seed_frames))
        share = long_vis[w].mean(axis=0)
        cand = np.flatnonzero(share >= 0.8)
        if cand.size >= 3:
            seed_frame = f0
            ws = slice(f0, min(n_f, f0 + opt.seed_stats_frames))  # rigidity over a longer stretch
            x = np.where(st.vis[ws][:, cand, None], st.x[ws][:, cand], np.nan)
            asg = _Seed(tpl, opt, x).solve()
            col_piece = {pc[0]: k for k, pc in enumerate(st.pieces)}
            for a in np.flatnonzero(asg >= 0):
                st.set_label(col_piece[int(cand[asg[a]])], int(a), 1.0)
    # Forward in time from the seed, then backward before it (a label's last samples predict the next).
    f_seed = max(seed_frame, 0)
    order = sorted(range(len(st.pieces)), key=lambda p: (st.pieces[p][1] < f_seed,
                                                         st.pieces[p][1] if st.pieces[p][1] >= f_seed
                                                         else -st.pieces[p][2]))
    _propagate(st, order, counts)
    _reseed(st, order, counts)
    # Swap repair: split pieces at runs of inconsistent samples and label the pieces again.
    for _round in range(3):
        err = _segment_errors(st)
        bad = err > opt.tol_exact
        new_pieces = []
        for p in range(len(st.pieces)):
            col, s, e, a = st.pieces[p][:4]
            if a < 0:
                continue
            fr = st.frames(p)
            b = bad[fr, a]
            runs = [(i, j) for i, j in _runs(b) if j - i >= opt.swap_min_frames]
            if not runs:
                continue
            cuts = sorted({int(fr[i]) for i, _ in runs} | {int(fr[j]) for _, j in runs if j < fr.size})
            st.clear(p)
            bounds = [s] + cuts + [e + 1]
            first = True
            for lo_f, hi_f in zip(bounds[:-1], bounds[1:], strict=True):
                if hi_f <= lo_f:
                    continue
                if first:
                    # The part before the first inconsistency keeps its label (unless it is itself one).
                    st.pieces[p][1], st.pieces[p][2], st.pieces[p][5] = lo_f, hi_f - 1, a
                    if b[0]:
                        new_pieces.append(p)
                    else:
                        st.set_label(p, a, st.pieces[p][4])
                    first = False
                else:
                    st.pieces.append([col, lo_f, hi_f - 1, -1, 0.0, a])
                    new_pieces.append(len(st.pieces) - 1)
        if not new_pieces:
            break
        new_pieces.sort(key=lambda p: st.pieces[p][1])
        _propagate(st, new_pieces, counts)
    order = sorted(range(len(st.pieces)), key=lambda p: st.pieces[p][1])
    _reseed(st, order, counts)
    # Output.
    res_in = tracks.residuals
    res = np.full((n_f, m), np.nan)
    conf_num = np.zeros(m)
    conf_den = np.zeros(m)
    used = set()
    for pc in st.pieces:
        col, s, e, a, conf = pc[:5]
        if a < 0:
            continue
        used.add(col)
        fr = s + np.flatnonzero(st.vis[s:e + 1, col])
        if res_in is not None:
            res[fr, a] = res_in[fr, col]
        conf_num[a] += conf * fr.size
        conf_den[a] += fr.size
    labelled = np.isfinite(st.lp).all(axis=-1)
    total = int(st.vis.sum())
    info = {
        "confidence": {markerset.names[a]: (float(conf_num[a] / conf_den[a]) if conf_den[a] else 0.0)
                       for a in range(m)},
        "trajectories": int(n_t),
        "used": len(used),
        "unlabelled": int(n_t - len(used)),
        "unlabelled_samples": int(total - labelled.sum()),
        "swaps_repaired": int(counts["swaps_repaired"]),
        "seed_frame": int(seed_frame),
        "labelled_fraction": float(labelled.sum() / total) if total else 0.0,
    }
    out = Markers(markerset.names, st.lp, tracks.rate, frames=tracks.frames, times=tracks.times,
                  residuals=res)
    return out, info

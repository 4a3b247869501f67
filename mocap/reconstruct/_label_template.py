"""The geometric template labelling uses: marker rest positions, exact distances between markers on one
joint, bounds on the distance between any two markers, and the segments that stay upright.

Rest pose: every rotation identity, so a joint's local frame is the world's (library axes, Z-up) and a
marker's rest position is its joint's plus its offset. Between markers a (joint A) and b (joint B), the
vector a - b is a sum of vectors fixed in the segments on the tree path between A and B (a's offset, the
bones up to the common ancestor C, C's vector between the two branches, the bones down to b), each turning
with its own segment: |a - b| lies in [max(0, 2 max |v| - sum |v|), sum |v|], exact when A = B.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from mocap.markerset import MarkerSet
from mocap.skeleton import Skeleton

__all__ = ["Template", "make_template"]


@dataclass(frozen=True, eq=False)
class Template:
    """rest: (M, 3) marker rest positions (metres); joint: (M,) joint index of each marker; lo, hi: (M, M)
    distance bounds (metres; lo == hi for markers on the same joint); exact: (M, M) bool, same joint
    (diagonal False); upright: (M,) bool, the marker's segment lies on the trunk chain (root to the
    highest end) and so stands roughly upright while the subject stands; groups: the marker indices of
    each joint carrying two or more markers; hops: (M, M) joints between the markers' joints along the
    tree (0 on one joint, 1 on adjacent joints; large across separate trees)."""

    rest: np.ndarray
    joint: np.ndarray
    lo: np.ndarray
    hi: np.ndarray
    exact: np.ndarray
    upright: np.ndarray
    groups: tuple[np.ndarray, ...]
    hops: np.ndarray


def _library(skeleton: Skeleton) -> Skeleton:
    if skeleton.units == "m" and skeleton.up == "z":
        return skeleton
    from mocap.synth.markers import library_skeleton

    return library_skeleton(skeleton)


def make_template(markerset: MarkerSet, skeleton: Skeleton) -> Template:
    """The template of ``markerset`` on ``skeleton`` (MocapError if a marker's joint is missing)."""
    sk = _library(skeleton)
    jidx = markerset.check(sk)
    n_j = sk.n_joints
    parents = sk.parents
    rest_j = np.zeros((n_j, 3))
    depth = np.zeros(n_j, dtype=np.int64)
    for j in range(n_j):
        p = parents[j]
        rest_j[j] = sk.offsets[j] + (rest_j[p] if p >= 0 else 0.0)
        depth[j] = depth[p] + 1 if p >= 0 else 0
    rest = rest_j[jidx] + markerset.offsets
    m = len(markerset)

    def chain(j):
        out = [j]
        while parents[out[-1]] >= 0:
            out.append(int(parents[out[-1]]))
        return out

    chains = [chain(int(j)) for j in jidx]
    lo = np.zeros((m, m))
    hi = np.zeros((m, m))
    hops = np.zeros((m, m), dtype=np.int64)
    for a in range(m):
        for b in range(a + 1, m):
            ca, cb = chains[a], chains[b]
            common = set(ca) & set(cb)
            if not common:  # separate trees: no bound
                lo[a, b], hi[a, b] = 0.0, np.inf
                hops[a, b] = 10 ** 6
                continue
            lca = max(common, key=lambda j: depth[j])
            hops[a, b] = depth[jidx[a]] + depth[jidx[b]] - 2 * depth[lca]
            norms = []
            # a's side: from the marker up to (not including) the common ancestor; the point where the
            # branch leaves the ancestor's segment.
            pa, pb = rest[a], rest[b]
            for side, c, p in (("a", ca, pa), ("b", cb, pb)):
                pt = p
                for j in c:
                    if j == lca:
                        break
                    norms.append(float(np.linalg.norm(pt - rest_j[j])))
                    pt = rest_j[j]
                if side == "a":
                    pa = pt
                else:
                    pb = pt
            norms.append(float(np.linalg.norm(pa - pb)))
            nn = np.array(norms)
            s = nn.sum()
            lo[a, b] = max(0.0, 2 * nn.max() - s)
            hi[a, b] = s
    lo = lo + lo.T
    hi = hi + hi.T
    hops = hops + hops.T
    exact = (jidx[:, None] == jidx[None, :]) & ~np.eye(m, dtype=bool)
    # The trunk chain: root to the highest joint or end site.
    pts = list(range(n_j)) + [int(e) for e in sk.end_parents]
    heights = list(rest_j[:, 2]) + list(rest_j[sk.end_parents, 2] + sk.end_offsets[:, 2])
    top = pts[int(np.argmax(heights))]
    trunk = set(chain(top))
    upright = np.array([int(j) in trunk for j in jidx])
    groups = tuple(np.flatnonzero(jidx == j) for j in np.unique(jidx) if (jidx == j).sum() >= 2)
    return Template(rest, jidx, lo, hi, exact, upright, groups, hops)

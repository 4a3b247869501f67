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
    tree (0 on one joint, 1 on adjacent joints; large across separate trees).

    standing: the rest pose stands (trunk rising along +Z, mirror limbs apart along X, as the built-in
    subject): rest positions then tell up and left from right directly. Otherwise (a BVH whose zero pose
    lies flat, local frames turned from one segment to the next) only each segment's own frame means
    anything, and: up: (M, 3) the rest-frame direction of the marker's trunk segment that points up (along
    the trunk towards the head; +Z when standing); side_joint: (M,) the trunk joint where the marker's
    limb branches off between mirror-image twins (-1 for trunk markers and markers of unpaired branches);
    side_axis, side_mid: (M, 3) in the rest frame, the unit axis from the twin's attachment towards the
    marker's and the midpoint between the two attachments (a marker's own side is (p - mid) . axis > 0 in
    its attachment segment's frame). joint_rest: (J, 3) joint rest positions; parents: (J,) the skeleton's
    parent indices (a joint sits at one place in its parent's frame and its own: adjacent segments'
    fits must agree on it)."""

    rest: np.ndarray
    joint: np.ndarray
    lo: np.ndarray
    hi: np.ndarray
    exact: np.ndarray
    upright: np.ndarray
    groups: tuple[np.ndarray, ...]
    hops: np.ndarray
    standing: bool = True
    up: np.ndarray | None = None
    side_joint: np.ndarray | None = None
    side_axis: np.ndarray | None = None
    side_mid: np.ndarray | None = None
    joint_rest: np.ndarray | None = None
    parents: np.ndarray | None = None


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
    groups = tuple(np.flatnonzero(jidx == j) for j in np.unique(jidx) if (jidx == j).sum() >= 2)
    trunk_list, twins = _trunk_and_twins(sk)
    standing = _stands(sk, rest_j, trunk_list, twins)
    if standing:
        # The trunk chain: root to the highest joint or end site.
        pts = list(range(n_j)) + [int(e) for e in sk.end_parents]
        heights = list(rest_j[:, 2]) + list(rest_j[sk.end_parents, 2] + sk.end_offsets[:, 2])
        top = pts[int(np.argmax(heights))]
        trunk = set(chain(top))
    else:
        trunk = set(trunk_list)
    upright = np.array([int(j) in trunk for j in jidx])
    # Per joint: the rest direction that points up (along the trunk towards the head).
    up_j = np.tile([0.0, 0.0, 1.0], (n_j, 1))
    if not standing:
        for i, j in enumerate(trunk_list):
            if i + 1 < len(trunk_list):
                v = sk.offsets[trunk_list[i + 1]]
            else:
                ends = (sk.end_offsets[np.asarray(sk.end_parents) == j] if len(sk.end_parents)
                        else np.zeros((0, 3)))
                v = ends[0] if ends.size and np.linalg.norm(ends[0]) > 1e-6 else sk.offsets[j]
            nv = float(np.linalg.norm(v))
            if nv > 1e-9:
                up_j[j] = v / nv
    # Mirror-image limbs: the trunk joint each marker's branch leaves from, and the lateral axis there.
    side_j = np.full(n_j, -1, dtype=np.int64)
    axis_j = np.zeros((n_j, 3))
    mid_j = np.zeros((n_j, 3))
    for c, a, b in twins:
        for k, other in ((a, b), (b, a)):
            ax = rest_j[k] - rest_j[other]
            na = float(np.linalg.norm(ax))
            if na < 1e-6:
                continue
            for d in _subtree(sk, k):
                side_j[d], axis_j[d], mid_j[d] = c, ax / na, 0.5 * (rest_j[k] + rest_j[other])
    return Template(rest, jidx, lo, hi, exact, upright, groups, hops, standing, up_j[jidx],
                    side_j[jidx], axis_j[jidx], mid_j[jidx], rest_j, np.asarray(parents, dtype=np.int64))


def _subtree(sk: Skeleton, j: int) -> list[int]:
    out, todo = [], [j]
    while todo:
        k = todo.pop()
        out.append(k)
        todo.extend(int(c) for c in sk.children(k))
    return out


def _trunk_and_twins(sk: Skeleton) -> tuple[list[int], list[tuple[int, int, int]]]:
    """The trunk chain from the root (at every joint the one child without a mirror-image sibling:
    siblings whose subtrees have the same bone lengths are twins, i.e. limbs), and the twin pairs as
    (trunk joint, child a, child b). Pose-independent: only offsets' lengths are compared."""
    ends = {}
    for e, p in enumerate(np.asarray(sk.end_parents).tolist()):
        ends.setdefault(int(p), []).append(round(float(np.linalg.norm(sk.end_offsets[e])), 3))
    memo: dict[int, tuple] = {}

    def sig(j: int) -> tuple:
        if j not in memo:
            memo[j] = (round(float(np.linalg.norm(sk.offsets[j])), 3), tuple(sorted(ends.get(j, []))),
                       tuple(sorted(sig(int(k)) for k in sk.children(j))))
        return memo[j]

    trunk, twins = [], []
    roots = [j for j in range(sk.n_joints) if sk.parents[j] < 0]
    j = roots[0] if roots else -1
    while j >= 0:
        trunk.append(j)
        kids = [int(k) for k in sk.children(j)]
        by_sig: dict[tuple, list[int]] = {}
        for k in kids:
            by_sig.setdefault(sig(k), []).append(k)
        single = [v[0] for v in by_sig.values() if len(v) == 1]
        for v in by_sig.values():
            if len(v) == 2:
                twins.append((j, v[0], v[1]))
        j = single[0] if len(single) == 1 else -1
    return trunk, twins


def _stands(sk: Skeleton, rest_j: np.ndarray, trunk: list[int], twins: list) -> bool:
    """Whether the rest pose is a standing one: the trunk rises along +Z (within 30 degrees) and every
    pair of mirror-image limbs lies apart along X."""
    if len(trunk) >= 2:
        v = rest_j[trunk[-1]] - rest_j[trunk[0]]
        n = float(np.linalg.norm(v))
        if n > 1e-6 and v[2] < np.cos(np.radians(30.0)) * n:
            return False
    for _c, a, b in twins:
        d = rest_j[a] - rest_j[b]
        if abs(d[0]) < 0.9 * float(np.linalg.norm(d)):
            return False
    return True

"""Mirroring a take left to right: a reflection of the world in a vertical plane, with the left and right
joints exchanged and every rotation reflected correctly.

**Pairs** come from the joint names: ``Left``/``Right`` (any case), prefixes ``L_``/``R_`` (also ``l_``,
``L.``, ``L-``, ``L `` and after a namespace ``ns:L_``), suffixes ``_L``/``_R`` (``.L``, ``-l``, ...), a
separate letter inside a name (``Bip01 L Thigh``), a capital ``L``/``R`` before a capital (``LHand``), a
lowercase ``l``/``r`` before a lowercase word (``lfemur``); a candidate counts only if a joint of that name
exists. Pairs must match the hierarchy (the partner of a joint's parent is the partner's parent). Joints
without a partner (the spine) mirror onto themselves.

**Rotations.** A world reflection ``M`` (plane through ``pivot`` with horizontal normal, default x) maps world
positions ``p -> M p``. The skeleton itself is reflected per joint: for each joint ``j`` a reflection ``S_j``
of its own frame maps the rest offsets of its partner's children onto those of its children
(``S_j off(partner of c) = off(c)``), found from the offsets (a skeleton whose bones all point along local x,
as in the professional takes, gets a different ``S_j`` per joint; a T-pose rig gets ``S_j = M``). Then the
mirrored world rotation of ``j``'s partner is ``M W_j S_j`` (a proper rotation: two reflections) and its local
rotation ``S_parent R_j S_j``; local positions become ``S_parent p``. Mirroring twice gives the take back.
"""

from __future__ import annotations

import re

import numpy as np

from mocap.edit.spatial import pivot_point
from mocap.errors import MocapError, UsageError
from mocap.motion import Motion
from mocap.skeleton import Skeleton

__all__ = ["mirror_pairs", "mirror_normals", "mirror"]

_WORDS = {"Left": "Right", "Right": "Left", "left": "right", "right": "left", "LEFT": "RIGHT",
          "RIGHT": "LEFT"}
_LETTER = {"L": "R", "R": "L", "l": "r", "r": "l"}
_RULES = [
    (re.compile(r"LEFT|RIGHT|Left|Right|left|right"), lambda m: _WORDS[m.group(0)]),
    (re.compile(r"(^|[:|])([LlRr])(?=[_.\- ])"), lambda m: m.group(1) + _LETTER[m.group(2)]),
    (re.compile(r"(?<=[_.\- ])([LlRr])$"), lambda m: _LETTER[m.group(1)]),
    (re.compile(r"(?<=[_.\- ])([LlRr])(?=\d+$)"), lambda m: _LETTER[m.group(1)]),
    (re.compile(r"(?<=[_.\- :|])([LlRr])(?=[_.\- ])"), lambda m: _LETTER[m.group(1)]),
    (re.compile(r"(^|[:|])([LR])(?=[A-Z])"), lambda m: m.group(1) + _LETTER[m.group(2)]),
    (re.compile(r"(^|[:|])([lr])(?=[a-z]{3})"), lambda m: m.group(1) + _LETTER[m.group(2)]),
]
_SNAP = 1e-3  # radians: a reflection normal this close to a coordinate axis is taken as that axis


def _partner_name(name: str, names: set[str]) -> str | None:
    for rule, swap in _RULES:
        other = rule.sub(swap, name)
        if other != name and other in names:
            return other
    return None


def mirror_pairs(skeleton: Skeleton, pairs=()) -> np.ndarray:
    """(J,) index of each joint's mirror partner (itself if none), from the names and the explicit ``pairs``
    ((left, right) names, which take precedence). MocapError if the pairing is not consistent."""
    names = skeleton.names
    known = set(names)
    sigma = np.arange(skeleton.n_joints)
    explicit = {}
    for a, b in pairs:
        for x in (a, b):
            if x not in known:
                raise UsageError(f"--pair: no joint named {x!r}; the joints are {', '.join(names)}")
        explicit[a], explicit[b] = b, a
    for j, name in enumerate(names):
        other = explicit.get(name) or _partner_name(name, known)
        if other is not None:
            sigma[j] = skeleton.index(other)
    for j in range(skeleton.n_joints):
        if sigma[sigma[j]] != j:
            raise MocapError(f"mirror: joint names pair {names[j]!r} with {names[sigma[j]]!r} but that one "
                             f"with {names[sigma[sigma[j]]]!r}; give the pairs with --pair LEFT=RIGHT")
        p, q = skeleton.parents[j], skeleton.parents[sigma[j]]
        if (p < 0) != (q < 0) or (p >= 0 and sigma[p] != q):
            raise MocapError(f"mirror: {names[j]!r} and {names[sigma[j]]!r} are paired but their parents "
                             f"({names[p] if p >= 0 else 'none'}, {names[q] if q >= 0 else 'none'}) are not; "
                             "give the pairs with --pair LEFT=RIGHT")
    return sigma


def _unit(v: np.ndarray) -> np.ndarray:
    n = np.linalg.norm(v)
    u = v / n
    k = int(np.argmax(np.abs(u)))
    if abs(u[k]) >= np.cos(_SNAP):
        u = np.zeros(3)
        u[k] = 1.0
    elif u[k] < 0:
        u = -u
    return u


def _plane_normal(prefer: np.ndarray, diffs: list, spans: list) -> np.ndarray:
    """Normal of a reflection mapping partner offsets onto offsets: along the differences if there are
    any, else ``prefer`` made orthogonal to the vectors that must lie in the plane."""
    if diffs:
        d = np.array(diffs)
        return _unit(np.linalg.svd(d, full_matrices=False)[2][0])
    n = prefer.copy()
    if spans:
        s = np.array(spans)
        _, sv, vt = np.linalg.svd(s, full_matrices=False)
        basis = vt[sv > 1e-9 * max(sv[0], 1e-300)]
        n = n - basis.T @ (basis @ n)
        if np.linalg.norm(n) < 1e-6:
            n = np.cross(basis[0], basis[1]) if len(basis) >= 2 else prefer
            if len(basis) == 1 and abs(basis[0] @ prefer) > 1 - 1e-9:
                n = np.cross(basis[0], [1.0, 0.0, 0.0] if abs(basis[0][0]) < 0.9 else [0.0, 1.0, 0.0])
    return _unit(n)


def mirror_normals(skeleton: Skeleton, sigma: np.ndarray, world_normal) -> np.ndarray:
    """(J, 3) unit normal of each joint's frame reflection ``S_j`` (the same for a joint and its partner)."""
    world_normal = _unit(np.asarray(world_normal, dtype=np.float64))
    off, ends = skeleton.offsets, skeleton.end_offsets
    scale = max(float(np.abs(off).max(initial=0.0)), float(np.abs(ends).max(initial=0.0)), 1e-300)
    tol = 1e-6 * scale
    normals = np.zeros((skeleton.n_joints, 3))
    done = np.zeros(skeleton.n_joints, bool)
    for j in range(skeleton.n_joints):
        if done[j]:
            continue
        k = int(sigma[j])
        p = skeleton.parents[j]
        prefer = world_normal if p < 0 else normals[p]
        diffs, spans = [], []
        pairs = [(off[c], off[sigma[c]]) for c in skeleton.children(j)]
        ej, ek = np.flatnonzero(skeleton.end_parents == j), np.flatnonzero(skeleton.end_parents == k)
        if ej.size == ek.size:
            pairs += [(ends[a], ends[b]) for a, b in zip(ej, ek, strict=True)]
        for a, b in pairs:
            d = a - b
            if np.linalg.norm(d) > tol:
                diffs.append(d)
            elif np.linalg.norm(a) > tol:
                spans.append(0.5 * (a + b))
        normals[j] = normals[k] = _plane_normal(prefer, diffs, spans)
        done[j] = done[k] = True
    return normals


def _reflection(n: np.ndarray) -> np.ndarray:
    """(..., 3, 3) reflections in the planes with unit normals n (..., 3)."""
    return np.eye(3) - 2.0 * n[..., :, None] * n[..., None, :]


def _quat_map(n_left: np.ndarray, n_right: np.ndarray) -> np.ndarray:
    """(..., 4, 4) linear maps q -> quaternion of ``S_left R(q) S_right`` (reflections with normals
    n_left, n_right): ``conj_{S_left}(q) * Q`` with ``Q = -(n_left n_right)`` as a quaternion product."""
    j = n_left.shape[0]
    conj = np.zeros((j, 4, 4))
    conj[:, 0, 0] = 1.0
    conj[:, 1:, 1:] = -_reflection(n_left)  # vector part v -> 2 n (n . v) - v
    qw = np.einsum("jk,jk->j", n_left, n_right)
    qv = -np.cross(n_left, n_right)
    # right multiplication by Q = (qw, qv): q * Q as a matrix acting on q
    right = np.zeros((j, 4, 4))
    x, y, z = qv[:, 0], qv[:, 1], qv[:, 2]
    right[:, 0] = np.stack([qw, -x, -y, -z], -1)
    right[:, 1] = np.stack([x, qw, z, -y], -1)
    right[:, 2] = np.stack([y, -z, qw, x], -1)
    right[:, 3] = np.stack([z, y, -x, qw], -1)
    same = np.all(n_left == n_right, axis=-1)
    right[same] = np.eye(4)
    return right @ conj


def _apply_maps(x: np.ndarray, maps: np.ndarray, order: np.ndarray, block: int = 4096) -> np.ndarray:
    """out[:, k] = maps[order[k]] @ x[:, order[k]] for x (F, N, D) and per-column maps (N, D, D); columns
    whose map is a signed identity are a sign flip, the others D broadcast multiply-adds per component.
    Blocks of frames, each mapped in place (column j by maps[j]) as component planes (frames, columns) and
    then permuted into the output: the temporaries stay in cache and no inner loop is D long."""
    f, n, d = x.shape
    out = np.empty((f, order.size, d))
    if np.all(maps * (1 - np.eye(d)) == 0):
        diag = np.einsum("nkk->nk", maps[order])
        for a in range(0, f, block):
            np.multiply(x[a:a + block, order], diag, out=out[a:a + block])
        return out
    y = np.empty((min(block, f), n, d))
    t = np.empty((min(block, f), n))
    for a in range(0, f, block):
        xb = x[a:a + block]
        yb, tb = y[:xb.shape[0]], t[:xb.shape[0]]
        for i in range(d):
            yi = yb[..., i]
            np.multiply(xb[..., 0], maps[:, i, 0], out=yi)
            for k in range(1, d):
                np.multiply(xb[..., k], maps[:, i, k], out=tb)
                yi += tb
        np.take(yb, order, axis=1, out=out[a:a + block])
    return out


def mirror(motion: Motion, normal=None, pivot=None, pairs=()) -> Motion:
    """The take reflected in the vertical plane through ``pivot`` (default: the origin) with horizontal
    ``normal`` (default: x), left and right joints exchanged (see the module docstring)."""
    sk = motion.skeleton
    up = 2 if sk.up == "z" else 1
    n_w = np.array([1.0, 0.0, 0.0]) if normal is None else np.asarray(normal, dtype=np.float64)
    if n_w.shape != (3,) or not np.all(np.isfinite(n_w)) or not np.any(n_w):
        raise UsageError(f"--normal must be x, y or three numbers (a horizontal direction), not {normal!r}")
    n_w = n_w / np.abs(n_w).max()  # scaled first: a tiny normal's norm would underflow
    n_w = n_w / np.linalg.norm(n_w)
    if abs(n_w[up]) > 1e-9:
        raise UsageError(f"--normal must be horizontal (no {'xyz'[up]} component: the mirror plane is "
                         f"vertical), not {normal!r}")
    c = pivot_point(motion, pivot)
    sigma = mirror_pairs(sk, pairs)
    normals = mirror_normals(sk, sigma, n_w)
    par = sk.parents
    left = np.where((par < 0)[:, None], n_w, normals[np.maximum(par, 0)])
    rot = _apply_maps(motion.rotations, _quat_map(left, normals), sigma)
    # positions: S_parent p (M (p - c) + c for roots), moved to the partner
    pj = sk.position_joints
    slot = np.full(sk.n_joints, -1)
    slot[pj] = np.arange(pj.size)
    if np.all(slot[sigma[pj]] >= 0):  # partners of joints with position channels have them too
        src = slot[sigma[pj]]  # output slot k takes the mirrored channels of slot src[k]
        pos = _apply_maps(motion.positions, _reflection(left[pj]), src)
        shift = c - _reflection(n_w) @ c
        roots = np.flatnonzero(par[pj] < 0)
        if np.any(shift) and roots.size:
            pos[:, roots] += shift
    else:
        loc = _apply_maps(motion.local_positions(), _reflection(left), sigma)
        loc[:, sk.roots] += c - _reflection(n_w) @ c
        pos = np.ascontiguousarray(loc[:, pj])
    return motion.replace(rotations=rot, positions=pos)

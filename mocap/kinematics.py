"""Forward kinematics: world rotations and positions of every joint for every frame at once.

One implementation for numpy and JAX (jit-able, differentiable with respect to rotations and positions).
There is no loop over frames: joints are processed one depth level at a time (all joints with the same
number of ancestors together), so a 60-joint skeleton costs about 10 batched steps.

    world_rot[j] = world_rot[parent] * local_rot[j]
    world_pos[j] = world_pos[parent] + world_rot[parent] (local_pos[j])

where local_pos is the joint's rest offset, or its position channels where it has them.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from mocap.rotations import quat_apply, quat_mul
from mocap.rotations._backend import namespace
from mocap.skeleton import Skeleton

__all__ = ["forward_kinematics", "end_site_positions", "local_positions", "jax_forward_kinematics"]


@dataclass(frozen=True)
class _Plan:
    levels: tuple[tuple[np.ndarray, np.ndarray], ...]  # per depth level: (joints, index of parent in level-1)
    order: np.ndarray  # (J,) joints sorted by level (the concatenation of the levels)
    inverse: np.ndarray  # (J,) position of each joint in ``order``
    gather: np.ndarray  # (J,) index into concat(offsets, positions) giving each joint's local position


@lru_cache(maxsize=64)
def _plan_cached(parents: bytes, position_joints: bytes, n: int) -> _Plan:
    par = np.frombuffer(parents, np.int64)
    pj = np.frombuffer(position_joints, np.int64)
    depth = np.zeros(n, np.int64)
    for j in range(n):
        if par[j] >= 0:
            depth[j] = depth[par[j]] + 1
    levels = []
    order = []
    prev = None
    for d in range(int(depth.max()) + 1 if n else 0):
        joints = np.flatnonzero(depth == d)
        if prev is None:
            pidx = np.zeros(0, np.int64)
        else:
            where = {int(j): i for i, j in enumerate(prev)}
            pidx = np.array([where[int(p)] for p in par[joints]], np.int64)
        levels.append((joints, pidx))
        order.append(joints)
        prev = joints
    order = np.concatenate(order) if order else np.zeros(0, np.int64)
    inverse = np.empty(n, np.int64)
    inverse[order] = np.arange(n)
    gather = np.arange(n)
    gather[pj] = n + np.arange(pj.size)
    return _Plan(tuple(levels), order, inverse, gather)


def _plan(skeleton: Skeleton) -> _Plan:
    return _plan_cached(skeleton.parents.tobytes(), skeleton.position_joints.tobytes(), skeleton.n_joints)


def local_positions(skeleton: Skeleton, positions):
    """(..., J, 3) each joint's local position from the (..., P, 3) position-channel values."""
    xp = namespace(positions)
    positions = xp.asarray(positions)
    offsets = xp.asarray(skeleton.offsets, dtype=positions.dtype)
    lead = positions.shape[:-2]
    full = xp.concatenate([xp.broadcast_to(offsets, lead + offsets.shape), positions], axis=-2)
    return full[..., _plan(skeleton).gather, :]


def forward_kinematics(skeleton: Skeleton, rotations, positions):
    """World rotations (..., J, 4) and positions (..., J, 3).

    rotations: (..., J, 4) local unit quaternions (w, x, y, z); positions: (..., P, 3) values of the
    position channels of ``skeleton.position_joints`` (P may be 0). Any leading batch shape (frames, ...).
    """
    xp = namespace(rotations, positions)
    plan = _plan(skeleton)
    if xp is np:
        return _forward_kinematics_numpy(plan, skeleton, np.asarray(rotations, dtype=np.float64),
                                         np.asarray(positions, dtype=np.float64))
    lpos = local_positions(skeleton, positions)
    wq_levels = []
    wp_levels = []
    for level, (joints, pidx) in enumerate(plan.levels):
        lq = rotations[..., joints, :]
        lp = lpos[..., joints, :]
        if level == 0:
            wq, wp = lq, lp
        else:
            pq = wq_levels[-1][..., pidx, :]
            wq = quat_mul(pq, lq)
            wp = wp_levels[-1][..., pidx, :] + quat_apply(pq, lp)
        wq_levels.append(wq)
        wp_levels.append(wp)
    wq = xp.concatenate(wq_levels, axis=-2)[..., plan.inverse, :]
    wp = xp.concatenate(wp_levels, axis=-2)[..., plan.inverse, :]
    return wq, wp


def _forward_kinematics_numpy(plan: _Plan, skeleton: Skeleton, rotations: np.ndarray, positions: np.ndarray):
    """The same recursion on numpy arrays in component-major layout ((4, J, N) and (3, J, N), frames last
    and contiguous) with joints sorted by level so each level is a slice: about twice as fast as working
    on interleaved (N, J, 4) arrays."""
    lead = rotations.shape[:-2]
    n_joints = rotations.shape[-2]
    order = plan.order
    q = rotations.reshape(-1, n_joints, 4).transpose(2, 1, 0)[:, order]  # one gathering copy
    t = np.empty((3, n_joints, q.shape[-1]))
    t[:] = skeleton.offsets[order].T[:, :, None]
    if positions.shape[-2]:
        slots = plan.inverse[skeleton.position_joints]
        t[:, slots] = positions.reshape(-1, positions.shape[-2], 3).transpose(2, 1, 0)
    wq = np.empty_like(q)
    wp = np.empty_like(t)
    start = 0
    prev_start = 0
    for level, (joints, pidx) in enumerate(plan.levels):
        sl = slice(start, start + joints.size)
        if level == 0:
            wq[:, sl] = q[:, sl]
            wp[:, sl] = t[:, sl]
        else:
            parents = prev_start + pidx
            pw, px, py, pz = wq[:, parents]
            bw, bx, by, bz = q[:, sl]
            wq[0, sl] = pw * bw - px * bx - py * by - pz * bz
            wq[1, sl] = pw * bx + px * bw + py * bz - pz * by
            wq[2, sl] = pw * by - px * bz + py * bw + pz * bx
            wq[3, sl] = pw * bz + px * by - py * bx + pz * bw
            # v' = v + 2w (u x v) + 2 u x (u x v), u the vector part of the parent's world rotation.
            vx, vy, vz = t[:, sl]
            cx = 2.0 * (py * vz - pz * vy)
            cy = 2.0 * (pz * vx - px * vz)
            cz = 2.0 * (px * vy - py * vx)
            base = wp[:, parents]
            wp[0, sl] = base[0] + vx + pw * cx + (py * cz - pz * cy)
            wp[1, sl] = base[1] + vy + pw * cy + (pz * cx - px * cz)
            wp[2, sl] = base[2] + vz + pw * cz + (px * cy - py * cx)
        prev_start = start
        start += joints.size
    wq = wq.transpose(2, 1, 0)[:, plan.inverse].reshape(lead + (n_joints, 4))
    wp = wp.transpose(2, 1, 0)[:, plan.inverse].reshape(lead + (n_joints, 3))
    return wq, wp


def end_site_positions(skeleton: Skeleton, world_rotations, world_positions):
    """(..., E, 3) world positions of the end sites, from the joints' world rotations and positions."""
    par = skeleton.end_parents
    xp = namespace(world_rotations, world_positions)
    offsets = xp.asarray(skeleton.end_offsets)
    return world_positions[..., par, :] + quat_apply(world_rotations[..., par, :], offsets)


@lru_cache(maxsize=16)
def _jitted_fk(skeleton: Skeleton):
    from mocap._jax import configure_jax

    jax = configure_jax()
    return jax.jit(lambda r, p: forward_kinematics(skeleton, r, p))


def jax_forward_kinematics(skeleton: Skeleton, rotations, positions):
    """`forward_kinematics` compiled with JAX (float64), frames padded to a power-of-two bucket so that
    motions of different lengths reuse a few compiled shapes (and the persistent cache across runs).
    rotations (F, J, 4), positions (F, P, 3) -> numpy world rotations (F, J, 4), positions (F, J, 3)."""
    from mocap._jax import bucket

    rotations = np.asarray(rotations, dtype=np.float64)
    positions = np.asarray(positions, dtype=np.float64)
    n = rotations.shape[0]
    b = bucket(n)
    pad = [(0, b - n)] + [(0, 0)] * (rotations.ndim - 1)
    r = np.pad(rotations, pad, mode="edge") if n else np.zeros((b,) + rotations.shape[1:])
    p = np.pad(positions, [(0, b - n)] + [(0, 0)] * (positions.ndim - 1), mode="edge") if n else \
        np.zeros((b,) + positions.shape[1:])
    wq, wp = _jitted_fk(skeleton)(r, p)
    return np.asarray(wq)[:n], np.asarray(wp)[:n]


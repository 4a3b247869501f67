"""Skin markers on a moving skeleton: world positions for every frame, and automatic placement on any
skeleton (a BVH given with ``--motion``) when no marker set file is given.

Everything is in the library frame (metres, Z-up); motions in other units or axes are converted first.
"""

from __future__ import annotations

import numpy as np

from mocap.markerset import Markers, MarkerSet
from mocap.motion import Motion, change_units, change_up
from mocap.rotations import quat_apply
from mocap.skeleton import Skeleton

__all__ = ["MARKER_RADIUS", "library_skeleton", "marker_positions", "marker_trajectories", "place_markers",
           "segment_axes", "segment_bones", "segment_joints"]

MARKER_RADIUS = 0.007  # metres: a 14 mm retro-reflective marker


def library_skeleton(skeleton: Skeleton) -> Skeleton:
    """The skeleton in metres, Z-up (offsets converted as `read_bvh` converts them)."""
    from mocap.rotations import quat_identity

    pj = skeleton.position_joints
    rest = Motion(skeleton, quat_identity((1, skeleton.n_joints)), skeleton.offsets[pj][None], 1.0)
    return change_up(change_units(rest, "m"), "z").skeleton


def _library_motion(motion: Motion) -> Motion:
    return change_up(change_units(motion, "m"), "z")


def marker_positions(motion: Motion, markerset: MarkerSet) -> np.ndarray:
    """(F, M, 3) world positions in metres, Z-up: p = p_joint + R_joint · offset, all frames at once.
    MocapError if a marker names a joint the skeleton lacks."""
    m = _library_motion(motion)
    idx = markerset.check(m.skeleton)
    wq, wp = m.forward_kinematics()
    return wp[:, idx] + quat_apply(wq[:, idx], markerset.offsets)


def marker_trajectories(motion: Motion, markerset: MarkerSet) -> Markers:
    """`marker_positions` as a `Markers` container at the motion's frame rate (frames 1..F)."""
    return Markers(markerset.names, marker_positions(motion, markerset), motion.fps)


def segment_bones(skeleton: Skeleton) -> list[np.ndarray]:
    """Per joint, (K, 3) vectors in its local frame (metres, library axes) from the joint to each child
    joint's rest position and each end site: the bones of the segment it carries (K may be 0)."""
    sk = library_skeleton(skeleton)
    bones: list[list[np.ndarray]] = [[] for _ in range(sk.n_joints)]
    for j, p in enumerate(sk.parents):
        if p >= 0:
            bones[p].append(sk.offsets[j])
    for e, j in enumerate(sk.end_parents):
        bones[j].append(sk.end_offsets[e])
    return [np.array(b, dtype=np.float64).reshape(-1, 3) for b in bones]


def segment_joints(skeleton: Skeleton) -> np.ndarray:
    """Joints that carry a body segment: all but roots whose every child has position channels (a
    reference or trajectory node, such as a floor-level root above the hips, moves no rigid body)."""
    pos = set(skeleton.position_joints.tolist())
    keep = []
    for j in range(skeleton.n_joints):
        kids = skeleton.children(j)
        if skeleton.parents[j] < 0 and kids.size and all(int(k) in pos for k in kids):
            continue
        keep.append(j)
    return np.array(keep, dtype=np.int64)


def segment_axes(skeleton: Skeleton) -> tuple[np.ndarray, np.ndarray]:
    """Per joint, the unit direction (J, 3) (local frame, library axes) and length (J,) metres of the bone
    that `place_markers` puts markers around: the segment's longest bone; for a segment without one (a
    leaf whose end site is at the joint) the continuation of its own offset, with half that offset's length
    or half the median bone length, whichever is longer."""
    sk = library_skeleton(skeleton)
    bones = segment_bones(sk)
    lengths = np.concatenate([np.linalg.norm(b, axis=1) for b in bones] + [np.zeros(0)])
    lengths = lengths[lengths > 1e-6]
    ref = float(np.median(lengths)) if lengths.size else 0.2
    axes, out_len = np.zeros((sk.n_joints, 3)), np.zeros(sk.n_joints)
    for j, b in enumerate(bones):
        norms = np.linalg.norm(b, axis=1)
        if norms.size and norms.max() > 1e-6:
            k = int(np.argmax(norms))
            axes[j], out_len[j] = b[k] / norms[k], norms[k]
        else:
            own = sk.offsets[j]
            n_own = float(np.linalg.norm(own))
            axes[j] = own / n_own if n_own > 1e-6 else (0.0, 0.0, 1.0)
            out_len[j] = max(0.5 * n_own, 0.5 * ref)
    return axes, out_len


def _perpendicular_basis(d: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    a = np.eye(3)[int(np.argmin(np.abs(d)))]
    e1 = np.cross(d, a)
    e1 /= np.linalg.norm(e1)
    return e1, np.cross(d, e1)


def place_markers(skeleton: Skeleton, seed: int = 0, per_segment: int = 3) -> MarkerSet:
    """A marker set for any skeleton: ``per_segment`` (>= 3) markers on every segment (`segment_joints`),
    around its bone (`segment_axes`) at 30 to 80 % of its length, on a circle of radius 18 % of the bone
    length (3 to 8 cm) about the bone line, spread evenly round it with a seeded jitter (so no two markers
    on a segment are closer than 1.3 times the radius, i.e. 4 cm, and no three are collinear). Markers are
    named ``<joint>_<k>``; offsets in metres, library axes. Deterministic per seed."""
    if per_segment < 3:
        raise ValueError(f"per_segment must be at least 3, not {per_segment}")
    sk = library_skeleton(skeleton)
    axes, lengths = segment_axes(sk)
    rng = np.random.default_rng(seed)
    names, joints, offsets = [], [], []
    taken = set()
    for j in segment_joints(sk):
        d, length = axes[j], float(lengths[j])
        radius = float(np.clip(0.18 * length, 0.03, 0.08))
        e1, e2 = _perpendicular_basis(d)
        spacing = 2 * np.pi / per_segment
        theta = rng.uniform(0, 2 * np.pi) + spacing * (np.arange(per_segment)
                                                      + rng.uniform(-0.15, 0.15, per_segment))
        t = rng.uniform(0.3, 0.8, per_segment) * length
        off = t[:, None] * d + radius * (np.cos(theta)[:, None] * e1 + np.sin(theta)[:, None] * e2)
        for i in range(per_segment):
            name = f"{sk.names[j]}_{i + 1}"
            while name in taken:
                name += "_"
            taken.add(name)
            names.append(name)
            joints.append(sk.names[j])
            offsets.append(off[i])
    return MarkerSet(tuple(names), tuple(joints), np.array(offsets).reshape(-1, 3), None,
                     f"placed automatically (seed {seed}, {per_segment} per segment)")

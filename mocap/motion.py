"""`Motion`: a skeleton animated over frames, and the unit / up-axis conversions used at file edges.

Per frame: local rotations of every joint as unit quaternions (w, x, y, z), shape (F, J, 4), and local
positions (relative to the parent, replacing the rest offset) of the joints that have position channels,
shape (F, P, 3) for ``skeleton.position_joints``; other joints sit at their rest offsets.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from mocap.skeleton import Skeleton, length_scale

__all__ = ["Motion", "change_up", "change_units", "scale_lengths"]


@dataclass(frozen=True, eq=False)
class Motion:
    """skeleton; rotations (F, J, 4) wxyz local; positions (F, P, 3) local, in skeleton units;
    frame_time in seconds, kept exactly as read (0.0333333 s is 30.00003 fps)."""

    skeleton: Skeleton
    rotations: np.ndarray
    positions: np.ndarray
    frame_time: float

    def __post_init__(self):
        sk = self.skeleton
        rot = np.asarray(self.rotations, dtype=np.float64)
        pos = np.asarray(self.positions, dtype=np.float64)
        if rot.ndim != 3 or rot.shape[1:] != (sk.n_joints, 4):
            raise ValueError(f"rotations must have shape (frames, {sk.n_joints}, 4), not {rot.shape}")
        npos = len(sk.position_joints)
        if pos.shape != (rot.shape[0], npos, 3):
            raise ValueError(f"positions must have shape ({rot.shape[0]}, {npos}, 3), not {pos.shape}")
        ft = float(self.frame_time)
        if not (np.isfinite(ft) and ft > 0):
            raise ValueError(f"frame time must be a positive number of seconds, not {self.frame_time!r}")
        object.__setattr__(self, "rotations", rot)
        object.__setattr__(self, "positions", pos)
        object.__setattr__(self, "frame_time", ft)

    @property
    def n_frames(self) -> int:
        return self.rotations.shape[0]

    @property
    def fps(self) -> float:
        return 1.0 / self.frame_time

    @property
    def duration(self) -> float:
        """Seconds from the first to the last frame."""
        return max(self.n_frames - 1, 0) * self.frame_time

    def local_positions(self) -> np.ndarray:
        """(F, J, 3) every joint's local position: rest offset, or its position channels' values."""
        from mocap.kinematics import local_positions

        return local_positions(self.skeleton, self.positions)

    def forward_kinematics(self):
        """World rotations (F, J, 4) and positions (F, J, 3); see `mocap.kinematics`."""
        from mocap.kinematics import forward_kinematics

        return forward_kinematics(self.skeleton, self.rotations, self.positions)

    def world_positions(self) -> np.ndarray:
        """(F, J, 3) joint positions in the world, in skeleton units."""
        return self.forward_kinematics()[1]

    def replace(self, **changes) -> Motion:
        fields = dict(skeleton=self.skeleton, rotations=self.rotations, positions=self.positions,
                      frame_time=self.frame_time)
        fields.update(changes)
        return Motion(**fields)

    def __repr__(self) -> str:
        return (f"Motion({self.n_frames} frames at {self.fps:.6g} fps, {self.skeleton.n_joints} joints, "
                f"units={self.skeleton.units!r}, up={self.skeleton.up!r})")


def _with_skeleton_lengths(sk: Skeleton, factor: float, units: str) -> Skeleton:
    return Skeleton(sk.names, sk.parents, sk.offsets * factor, sk.channels, sk.end_parents,
                    sk.end_offsets * factor, units, sk.up)


def scale_lengths(motion: Motion, factor: float) -> Motion:
    """Multiply every length (offsets, end sites, position channels) by ``factor``; units label unchanged."""
    sk = _with_skeleton_lengths(motion.skeleton, float(factor), motion.skeleton.units)
    return motion.replace(skeleton=sk, positions=motion.positions * factor)


def change_units(motion: Motion, units: str) -> Motion:
    """The same motion with lengths expressed in ``units`` ('m', 'cm', 'mm', ...)."""
    sk = motion.skeleton
    if units == sk.units:
        return motion
    f = length_scale(sk.units, units)
    return motion.replace(skeleton=_with_skeleton_lengths(sk, f, units), positions=motion.positions * f)


# Y-up to Z-up is a +90 degree turn about x: y -> z and z -> -y (Blender's BVH import: -Z forward, Y up).
# As a signed permutation it is exact: no rounding from cos(45 degrees).
_Y_TO_Z = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])


def change_up(motion: Motion, up: str) -> Motion:
    """The same motion with the world's vertical axis ``up`` ('y' or 'z'): a rigid change of axes, so
    world positions are rotated and every local rotation is conjugated (joint angles keep their meaning).
    Conjugating a quaternion by a rotation C rotates its vector part: C q C* = (w, C v)."""
    sk = motion.skeleton
    if up not in ("y", "z"):
        raise ValueError(f"up axis must be 'y' or 'z', not {up!r}")
    if up == sk.up:
        return motion
    c = _Y_TO_Z if up == "z" else _Y_TO_Z.T
    new_sk = Skeleton(sk.names, sk.parents, sk.offsets @ c.T, sk.channels, sk.end_parents,
                      sk.end_offsets @ c.T, sk.units, up)
    rot = np.empty_like(motion.rotations)
    rot[..., 0] = motion.rotations[..., 0]
    rot[..., 1:] = motion.rotations[..., 1:] @ c.T
    return motion.replace(skeleton=new_sk, rotations=rot, positions=motion.positions @ c.T)

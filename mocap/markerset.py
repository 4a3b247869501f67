"""`MarkerSet` (where markers sit on a skeleton) and `Markers` (marker trajectories over frames).

A marker set attaches each skin marker to one joint's segment: ``offsets[m]`` is the marker's position in
that joint's local frame, in metres, along the joint's axes as the library holds the skeleton (Z-up, as
``read_bvh`` returns it). With identity rest rotations (the BVH convention) that is the marker's rest
position minus the joint's rest position. World position: ``p = p_joint + R_joint_world · offset``.

`Markers` holds measured or synthetic trajectories: positions (F, M, 3) in metres, Z-up, NaN where a marker
is missing in a frame, a sample rate in Hz and per-frame numbers and times (as a TRC file stores them).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import cached_property

import numpy as np

from mocap.errors import MocapError
from mocap.skeleton import Skeleton

__all__ = ["MarkerSet", "Markers"]


def _readonly(a: np.ndarray) -> np.ndarray:
    a.setflags(write=False)
    return a


def _unique_names(names: tuple[str, ...], what: str) -> None:
    seen: set[str] = set()
    for n in names:
        if not n:
            raise ValueError(f"{what} names must not be empty")
        if n in seen:
            raise ValueError(f"duplicate {what} name {n!r}")
        seen.add(n)


@dataclass(frozen=True, eq=False)
class MarkerSet:
    """names: (M,) unique marker names; joints: (M,) the joint whose segment carries each marker;
    offsets: (M, 3) metres in that joint's local frame (library axes, Z-up); weights: (M,) >= 0 (solver
    weights, default 1); name: a label for the set."""

    names: tuple[str, ...]
    joints: tuple[str, ...]
    offsets: np.ndarray
    weights: np.ndarray | None = None
    name: str = "markers"

    def __post_init__(self):
        names = tuple(str(n) for n in self.names)
        joints = tuple(str(j) for j in self.joints)
        offsets = np.array(self.offsets, dtype=np.float64).reshape(-1, 3)
        n = len(names)
        weights = np.ones(n) if self.weights is None else np.array(self.weights, dtype=np.float64).reshape(-1)
        if not (len(joints) == n and offsets.shape == (n, 3) and weights.shape == (n,)):
            raise ValueError(f"marker set arrays disagree: {n} names, {len(joints)} joints, "
                             f"{offsets.shape[0]} offsets, {weights.shape[0]} weights")
        _unique_names(names, "marker")
        if any(not j for j in joints):
            raise ValueError("every marker needs a joint name")
        if not np.isfinite(offsets).all():
            m = int(np.flatnonzero(~np.isfinite(offsets).all(axis=1))[0])
            raise ValueError(f"marker {names[m]!r}: offset is not finite")
        if not (np.isfinite(weights).all() and (weights >= 0).all()):
            m = int(np.flatnonzero(~(np.isfinite(weights) & (weights >= 0)))[0])
            raise ValueError(f"marker {names[m]!r}: weight must be a finite number >= 0")
        object.__setattr__(self, "names", names)
        object.__setattr__(self, "joints", joints)
        object.__setattr__(self, "offsets", _readonly(offsets))
        object.__setattr__(self, "weights", _readonly(weights))
        object.__setattr__(self, "name", str(self.name))

    def __len__(self) -> int:
        return len(self.names)

    def index(self, name: str) -> int:
        """Index of the marker called ``name`` (KeyError naming it otherwise)."""
        try:
            return self._name_index[name]
        except KeyError:
            raise KeyError(f"no marker named {name!r}") from None

    @cached_property
    def _name_index(self) -> dict[str, int]:
        return {n: i for i, n in enumerate(self.names)}

    def check(self, skeleton: Skeleton) -> np.ndarray:
        """(M,) index in ``skeleton`` of each marker's joint; MocapError naming the marker and the joint
        when the skeleton has no joint of that name."""
        known = {n: i for i, n in enumerate(skeleton.names)}
        for m, j in zip(self.names, self.joints, strict=True):
            if j not in known:
                shown = ", ".join(skeleton.names[:8]) + (", ..." if skeleton.n_joints > 8 else "")
                raise MocapError(f"marker set {self.name!r}: marker {m!r} is on joint {j!r}, which the "
                                 f"skeleton does not have (its joints: {shown})")
        return np.array([known[j] for j in self.joints], dtype=np.int64)

    def select(self, names) -> MarkerSet:
        """The markers called ``names``, in that order."""
        idx = [self.index(n) for n in names]
        return MarkerSet(tuple(self.names[i] for i in idx), tuple(self.joints[i] for i in idx),
                         self.offsets[idx], self.weights[idx], self.name)

    def __repr__(self) -> str:
        return f"MarkerSet({self.name!r}, {len(self)} markers on {len(set(self.joints))} joints)"


@dataclass(frozen=True, eq=False)
class Markers:
    """names: (M,) unique; positions: (F, M, 3) metres, Z-up, NaN where missing; rate: Hz;
    frames: (F,) frame numbers (default 1..F, as TRC counts); times: (F,) seconds (default (frame -
    first frame) / rate); residuals: (F, M) metres (a reconstruction's 3D residual, as C3D stores it;
    NaN where unknown) or None; filled: (F, M) bool, True where a sample was filled (gap filling), or
    None (nothing filled)."""

    names: tuple[str, ...]
    positions: np.ndarray
    rate: float
    frames: np.ndarray | None = field(default=None)
    times: np.ndarray | None = field(default=None)
    residuals: np.ndarray | None = field(default=None)
    filled: np.ndarray | None = field(default=None)

    def __post_init__(self):
        names = tuple(str(n) for n in self.names)
        pos = np.array(self.positions, dtype=np.float64)
        if pos.ndim != 3 or pos.shape[1:] != (len(names), 3):
            raise ValueError(f"positions must have shape (frames, {len(names)}, 3), not {pos.shape}")
        _unique_names(names, "marker")
        rate = float(self.rate)
        if not (np.isfinite(rate) and rate > 0):
            raise ValueError(f"rate must be a positive number of Hz, not {self.rate!r}")
        n = pos.shape[0]
        frames = (np.arange(1, n + 1) if self.frames is None else np.array(self.frames)).astype(np.int64)
        if frames.shape != (n,):
            raise ValueError(f"frames must have shape ({n},), not {frames.shape}")
        times = ((frames - (frames[0] if n else 0)) / rate if self.times is None
                 else np.array(self.times, dtype=np.float64))
        if times.shape != (n,) or not np.isfinite(times).all():
            raise ValueError(f"times must be {n} finite numbers")
        object.__setattr__(self, "names", names)
        object.__setattr__(self, "positions", _readonly(pos))
        object.__setattr__(self, "rate", rate)
        object.__setattr__(self, "frames", _readonly(frames))
        object.__setattr__(self, "times", _readonly(times))
        shape = (n, len(names))
        if self.residuals is not None:
            res = np.array(self.residuals, dtype=np.float64)
            if res.shape != shape:
                raise ValueError(f"residuals must have shape {shape}, not {res.shape}")
            object.__setattr__(self, "residuals", _readonly(res))
        if self.filled is not None:
            fil = np.array(self.filled, dtype=bool)
            if fil.shape != shape:
                raise ValueError(f"filled must have shape {shape}, not {fil.shape}")
            object.__setattr__(self, "filled", _readonly(fil))

    @property
    def n_frames(self) -> int:
        return self.positions.shape[0]

    @property
    def n_markers(self) -> int:
        return len(self.names)

    def visible(self) -> np.ndarray:
        """(F, M) bool: the marker has a position in that frame."""
        return np.isfinite(self.positions).all(axis=-1)

    def __repr__(self) -> str:
        return f"Markers({self.n_markers} markers, {self.n_frames} frames at {self.rate:.6g} Hz)"

"""`Skeleton`: a joint hierarchy with rest offsets and a BVH-style channel layout.

Joints are in topological order (every parent before its children), parents[j] == -1 marks a root; a
skeleton may have several roots. Offsets are each joint's rest position in its parent's frame (for a
root: in the world), in ``units`` along the skeleton's own axes (``up`` names the vertical one). Inside the
library that is metres and Z-up; readers and writers convert at the edges.

Channel layout: per joint, the BVH channel names in file order (``Xposition`` ... ``Zrotation``). Rotation
channels are intrinsic Euler angles in the listed order; position channels replace the rest offset (as
Blender and bvhio read them). The layout is applied in the frame a file is written in.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import cached_property

import numpy as np

__all__ = [
    "POSITION_CHANNELS",
    "ROTATION_CHANNELS",
    "UNITS_TO_METRES",
    "Skeleton",
    "length_scale",
]

POSITION_CHANNELS = ("Xposition", "Yposition", "Zposition")
ROTATION_CHANNELS = ("Xrotation", "Yrotation", "Zrotation")
_CHANNEL_INDEX = {name: (i, kind) for kind, names in (("p", POSITION_CHANNELS), ("r", ROTATION_CHANNELS))
                  for i, name in enumerate(names)}

UNITS_TO_METRES = {"m": 1.0, "dm": 0.1, "cm": 0.01, "mm": 0.001, "in": 0.0254, "ft": 0.3048}


def length_scale(from_units: str, to_units: str) -> float:
    """Factor that converts lengths in ``from_units`` to ``to_units`` (keys of ``UNITS_TO_METRES``)."""
    for u in (from_units, to_units):
        if u not in UNITS_TO_METRES:
            raise ValueError(f"unknown length unit {u!r}; expected one of {', '.join(UNITS_TO_METRES)}")
    return UNITS_TO_METRES[from_units] / UNITS_TO_METRES[to_units]


def _readonly(a: np.ndarray) -> np.ndarray:
    a.setflags(write=False)
    return a


@dataclass(frozen=True, eq=False)
class Skeleton:
    """A joint hierarchy.

    names: (J,) unique joint names. parents: (J,) int, parents[j] < j, -1 for roots.
    offsets: (J, 3) rest offsets in ``units``. channels: per joint, its channel names in file order.
    end_parents: (E,) joint index of each end site; end_offsets: (E, 3) its offset from that joint.
    """

    names: tuple[str, ...]
    parents: np.ndarray
    offsets: np.ndarray
    channels: tuple[tuple[str, ...], ...]
    end_parents: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))
    end_offsets: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    units: str = "m"
    up: str = "z"

    def __post_init__(self):
        names = tuple(str(n) for n in self.names)
        parents = np.asarray(self.parents, dtype=np.int64).reshape(-1)
        offsets = np.array(self.offsets, dtype=np.float64).reshape(-1, 3)
        channels = tuple(tuple(str(c) for c in ch) for ch in self.channels)
        end_parents = np.asarray(self.end_parents, dtype=np.int64).reshape(-1)
        end_offsets = np.array(self.end_offsets, dtype=np.float64).reshape(-1, 3)
        n = len(names)
        if not (parents.shape == (n,) and offsets.shape == (n, 3) and len(channels) == n):
            raise ValueError(
                f"skeleton arrays disagree: {n} names, {parents.shape[0]} parents, "
                f"{offsets.shape[0]} offsets, {len(channels)} channel lists"
            )
        if len(set(names)) != n:
            dup = next(x for x in names if names.count(x) > 1)
            raise ValueError(f"duplicate joint name {dup!r}")
        bad = np.flatnonzero((parents >= np.arange(n)) | (parents < -1))
        if bad.size:
            j = int(bad[0])
            raise ValueError(f"joint {names[j]!r}: parent index {parents[j]} is not an earlier joint")
        for j, ch in enumerate(channels):
            for c in ch:
                if c not in _CHANNEL_INDEX:
                    raise ValueError(f"joint {names[j]!r}: unknown channel {c!r}")
            if len(set(ch)) != len(ch):
                raise ValueError(f"joint {names[j]!r}: repeated channel in {' '.join(ch)}")
        if end_parents.shape[0] != end_offsets.shape[0] or np.any((end_parents < 0) | (end_parents >= n)):
            raise ValueError("end sites must name existing joints")
        if self.up not in ("y", "z"):
            raise ValueError(f"up axis must be 'y' or 'z', not {self.up!r}")
        length_scale(self.units, "m")
        for name, value in (
            ("names", names),
            ("parents", _readonly(parents)),
            ("offsets", _readonly(offsets)),
            ("channels", channels),
            ("end_parents", _readonly(end_parents)),
            ("end_offsets", _readonly(end_offsets)),
        ):
            object.__setattr__(self, name, value)

    @property
    def n_joints(self) -> int:
        return len(self.names)

    @property
    def n_channels(self) -> int:
        """Total number of channels (the degrees of freedom a BVH file stores per frame)."""
        return sum(len(c) for c in self.channels)

    def index(self, name: str) -> int:
        """Index of the joint called ``name`` (KeyError naming it otherwise)."""
        try:
            return self._name_index[name]
        except KeyError:
            raise KeyError(f"no joint named {name!r}") from None

    @cached_property
    def _name_index(self) -> dict[str, int]:
        return {n: i for i, n in enumerate(self.names)}

    @cached_property
    def roots(self) -> np.ndarray:
        return _readonly(np.flatnonzero(self.parents < 0))

    @cached_property
    def depth(self) -> np.ndarray:
        """(J,) number of ancestors of each joint."""
        d = np.zeros(self.n_joints, np.int64)
        for j, p in enumerate(self.parents):
            if p >= 0:
                d[j] = d[p] + 1
        return _readonly(d)

    def children(self, j: int) -> np.ndarray:
        return np.flatnonzero(self.parents == j)

    def rotation_order(self, j: int) -> str:
        """Upper-case letters of joint j's rotation channels in file order, e.g. 'ZXY' (may be '')."""
        return "".join(c[0] for c in self.channels[j] if c in ROTATION_CHANNELS)

    def position_axes(self, j: int) -> tuple[int, ...]:
        """Axis indices (0=x, 1=y, 2=z) of joint j's position channels in file order."""
        return tuple(_CHANNEL_INDEX[c][0] for c in self.channels[j] if c in POSITION_CHANNELS)

    @cached_property
    def position_joints(self) -> np.ndarray:
        """(P,) indices of the joints that have at least one position channel."""
        return _readonly(np.array([j for j in range(self.n_joints) if self.position_axes(j)], np.int64))

    def with_channels(self, channels) -> Skeleton:
        return Skeleton(self.names, self.parents, self.offsets, channels, self.end_parents,
                        self.end_offsets, self.units, self.up)

    def same_hierarchy(self, other: Skeleton) -> bool:
        """Same joint names and parents (offsets and channels may differ)."""
        return self.names == other.names and np.array_equal(self.parents, other.parents)

    def __repr__(self) -> str:
        return (f"Skeleton({self.n_joints} joints, {len(self.roots)} root(s), {self.n_channels} channels, "
                f"{len(self.end_parents)} end sites, units={self.units!r}, up={self.up!r})")

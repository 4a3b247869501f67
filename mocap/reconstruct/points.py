"""Unlabelled 3D points of a whole capture: the output of triangulation, the input of tracking."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


def _ro(a: np.ndarray) -> np.ndarray:
    a.flags.writeable = False
    return a


@dataclass(frozen=True, eq=False)
class Points3D:
    """N points of many frames, sorted by frame.

    frame: (N,) int64, 0-based frame index; xyz: (N, 3) metres, world frame (Z-up);
    residual: (N,) RMS reprojection error in pixels over the cameras used; n_cameras: (N,) int, cameras
    used; n_frames: frames in the capture (frames without points included); label: (N,) int index into
    label_names, -1 where unlabelled, or None (unlabelled input)."""

    frame: np.ndarray
    xyz: np.ndarray
    residual: np.ndarray
    n_cameras: np.ndarray
    n_frames: int
    label: np.ndarray | None = field(default=None)
    label_names: tuple[str, ...] = ()

    def __post_init__(self):
        frame = np.asarray(self.frame, dtype=np.int64).ravel()
        n = frame.shape[0]
        xyz = np.asarray(self.xyz, dtype=np.float64).reshape(n, 3)
        res = np.asarray(self.residual, dtype=np.float64).reshape(n)
        ncam = np.asarray(self.n_cameras, dtype=np.int64).reshape(n)
        if n and (np.diff(frame) < 0).any():
            raise ValueError("points must be sorted by frame")
        nf = int(self.n_frames)
        if n and not (0 <= frame[0] and frame[-1] < nf):
            raise ValueError(f"frame indices must lie in [0, {nf})")
        object.__setattr__(self, "frame", _ro(frame))
        object.__setattr__(self, "xyz", _ro(xyz))
        object.__setattr__(self, "residual", _ro(res))
        object.__setattr__(self, "n_cameras", _ro(ncam))
        object.__setattr__(self, "n_frames", nf)
        if self.label is not None:
            lab = np.asarray(self.label, dtype=np.int64).reshape(n)
            object.__setattr__(self, "label", _ro(lab))
        object.__setattr__(self, "label_names", tuple(str(s) for s in self.label_names))

    def __len__(self) -> int:
        return self.frame.shape[0]

    def offsets(self) -> np.ndarray:
        """(n_frames + 1,) start of each frame's points: frame f is [offsets[f], offsets[f + 1])."""
        return np.searchsorted(self.frame, np.arange(self.n_frames + 1)).astype(np.int64)

    def __repr__(self) -> str:
        return f"Points3D({len(self)} points in {self.n_frames} frames)"

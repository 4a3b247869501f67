"""`Detections`: 2D marker detections (blob centroids) of a multi-camera capture, one row per detection.

Rows are sorted by (frame, camera) (stable: the order within a frame and camera is kept). Pixel coordinates
are raw (distorted), OpenCV's convention (origin at the centre of the top-left pixel).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["Detections"]


def _ro(a: np.ndarray) -> np.ndarray:
    a.setflags(write=False)
    return a


@dataclass(frozen=True, eq=False)
class Detections:
    """frame: (N,) int64 0-based frame index; camera: (N,) int64 index into ``camera_names``; xy: (N, 2)
    float64 pixels; label: (N,) int64 index into ``label_names`` or -1 (unlabelled), all -1 if omitted;
    confidence: (N,) float64 or None."""

    frame: np.ndarray
    camera: np.ndarray
    xy: np.ndarray
    camera_names: tuple[str, ...]
    label: np.ndarray | None = None
    label_names: tuple[str, ...] = ()
    confidence: np.ndarray | None = None

    def __post_init__(self):
        frame = np.asarray(self.frame, dtype=np.int64).reshape(-1)
        n = frame.shape[0]
        camera = np.asarray(self.camera, dtype=np.int64).reshape(-1)
        xy = np.asarray(self.xy, dtype=np.float64).reshape(-1, 2)
        names = tuple(str(c) for c in self.camera_names)
        label_names = tuple(str(c) for c in self.label_names)
        label = (np.full(n, -1, np.int64) if self.label is None
                 else np.asarray(self.label, dtype=np.int64).reshape(-1))
        conf = None if self.confidence is None else np.asarray(self.confidence, np.float64).reshape(-1)
        if camera.shape[0] != n or xy.shape[0] != n or label.shape[0] != n or (conf is not None
                                                                                and conf.shape[0] != n):
            raise ValueError("detection columns have different lengths")
        if len(set(names)) != len(names):
            raise ValueError("camera names must be unique")
        if len(set(label_names)) != len(label_names):
            raise ValueError("label names must be unique")
        if n and (frame.min() < 0):
            raise ValueError("frame indices must be >= 0")
        if n and (camera.min() < 0 or camera.max() >= len(names)):
            raise ValueError(f"camera indices must be in [0, {len(names)})")
        if n and (label.min() < -1 or label.max() >= len(label_names)):
            raise ValueError(f"labels must be -1 or in [0, {len(label_names)})")
        if not np.all(np.isfinite(xy)):
            raise ValueError("detection coordinates must be finite")
        if n > 1 and np.any((np.diff(frame) < 0) | ((np.diff(frame) == 0) & (np.diff(camera) < 0))):
            order = np.lexsort((camera, frame))  # stable
            frame, camera, xy, label = frame[order], camera[order], xy[order], label[order]
            conf = None if conf is None else conf[order]
        for name, value in (("frame", _ro(frame)), ("camera", _ro(camera)), ("xy", _ro(xy)),
                            ("camera_names", names), ("label", _ro(label)), ("label_names", label_names),
                            ("confidence", None if conf is None else _ro(conf))):
            object.__setattr__(self, name, value)

    def __len__(self) -> int:
        return self.frame.shape[0]

    @property
    def n_cameras(self) -> int:
        return len(self.camera_names)

    @property
    def n_frames(self) -> int:
        """Last frame with a detection + 1 (0 when empty)."""
        return int(self.frame[-1]) + 1 if len(self) else 0

    @property
    def labelled(self) -> bool:
        """True when at least one detection has a label."""
        return bool(np.any(self.label >= 0))

    def select(self, mask_or_index) -> Detections:
        """The detections picked by a boolean mask (N,) or an index array (order kept sorted)."""
        idx = np.asarray(mask_or_index)
        if idx.dtype == bool:
            idx = np.flatnonzero(idx)
        idx = np.sort(idx)
        return Detections(self.frame[idx], self.camera[idx], self.xy[idx], self.camera_names,
                          self.label[idx], self.label_names,
                          None if self.confidence is None else self.confidence[idx])

    def _range(self, start: int, stop: int) -> slice:
        lo, hi = np.searchsorted(self.frame, [start, stop], "left")
        return slice(int(lo), int(hi))

    def for_frame_range(self, start: int, stop: int, *, renumber: bool = False) -> Detections:
        """Detections with start <= frame < stop; ``renumber`` makes frames relative to ``start``."""
        s = self._range(start, stop)
        frame = self.frame[s] - (start if renumber else 0)
        return Detections(frame, self.camera[s], self.xy[s], self.camera_names, self.label[s],
                          self.label_names, None if self.confidence is None else self.confidence[s])

    def for_camera(self, camera) -> Detections:
        """Detections of one camera (index or name)."""
        c = self.camera_names.index(camera) if isinstance(camera, str) else int(camera)
        return self.select(self.camera == c)

    def counts_per_frame_camera(self, n_frames: int | None = None) -> np.ndarray:
        """(F, C) int64 number of detections per frame and camera (F = ``n_frames`` or `n_frames`)."""
        f = self.n_frames if n_frames is None else int(n_frames)
        keep = self.frame < f
        flat = self.frame[keep] * self.n_cameras + self.camera[keep]
        return np.bincount(flat, minlength=f * self.n_cameras).reshape(f, self.n_cameras)

    def offsets(self, n_frames: int | None = None) -> np.ndarray:
        """(F * C + 1,) int64 row offsets: the detections of frame f, camera c are the rows
        ``offsets[f * C + c] : offsets[f * C + c + 1]`` (rows are sorted by frame, then camera)."""
        counts = self.counts_per_frame_camera(n_frames).reshape(-1)
        return np.concatenate([[0], np.cumsum(counts)])

    def __repr__(self) -> str:
        lab = f", labelled ({len(self.label_names)} labels)" if self.labelled else ""
        return f"Detections({len(self)} detections, {self.n_frames} frames, {self.n_cameras} cameras{lab})"

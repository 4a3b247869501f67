"""2D blob detection on infrared-style frames: bright marker discs on a dark background become sub-pixel
centroids (OpenCV's connected components, then a background-subtracted intensity-weighted centroid over
each blob grown by one pixel, so the dim anti-aliased rim counts too). Pixels follow OpenCV's convention
(pixel (0, 0) is centred at (0, 0)); frames are read from ``DIR/CAMERA/frame_NNNNNN.png``.
"""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np

from mocap.detections import Detections
from mocap.errors import FormatError, MocapError
from mocap.io.images import read_image

__all__ = ["detect_blobs", "read_image_frames", "image_files"]

_FRAME_RE = re.compile(r"^frame_(\d+)\.(png|tif|tiff|bmp|jpg|jpeg)$", re.IGNORECASE)


def detect_blobs(image: np.ndarray, *, threshold: float | None = None, min_area: int = 2,
                 max_area: int = 5000) -> np.ndarray:
    """(K, 2) sub-pixel centroids (x, y), raster order, of the bright blobs of a grey ``image`` (H, W).

    ``threshold``: grey level a blob's pixels exceed (default: the median background plus 40, at least 8
    noise deviations (robust)); blobs of fewer than ``min_area`` or more than ``max_area`` pixels are
    ignored. The centroid weighs each pixel of the blob grown by one pixel by its level above the
    background."""
    import cv2

    img = np.asarray(image)
    if img.ndim == 3:
        img = img[..., 0]
    f = img.astype(np.float32)
    bg = float(np.median(f))
    if threshold is None:
        mad = float(np.median(np.abs(f[::4, ::4] - bg))) * 1.4826
        threshold = bg + max(40.0, 8.0 * mad)
    mask = (f > threshold).astype(np.uint8)
    n, lab, stats, _ = cv2.connectedComponentsWithStats(mask, connectivity=8)
    if n <= 1:
        return np.zeros((0, 2))
    keep = np.zeros(n, bool)
    area = stats[:, cv2.CC_STAT_AREA]
    keep[1:] = (area[1:] >= min_area) & (area[1:] <= max_area)
    # grow each kept blob by one pixel (a blob's own label wins over a neighbour's)
    lab = np.where(keep[lab], lab, 0).astype(np.int32)
    grown = cv2.dilate(lab.astype(np.float32), np.ones((3, 3), np.uint8)).astype(np.int32)
    lab = np.where(lab > 0, lab, grown)
    w = np.maximum(f - bg, 0.0).ravel()
    idx = lab.ravel()
    sel = idx > 0
    h, wd = img.shape
    ys, xs = np.divmod(np.flatnonzero(sel), wd)
    li, ww = idx[sel], w[sel]
    sw = np.bincount(li, ww, n)
    sx = np.bincount(li, ww * xs, n)
    sy = np.bincount(li, ww * ys, n)
    good = np.flatnonzero(keep & (sw > 0))
    xy = np.column_stack([sx[good] / sw[good], sy[good] / sw[good]])
    return xy[np.lexsort((xy[:, 0], xy[:, 1]))]


def image_files(folder) -> dict[str, dict[int, Path]]:
    """``{camera: {frame: path}}`` of the frames ``folder/CAMERA/frame_NNNNNN.png`` (any camera folder)."""
    folder = Path(folder)
    if not folder.is_dir():
        raise MocapError(f"{folder}: not a folder of camera image folders "
                         "(expected DIR/CAMERA/frame_NNNNNN.png)")
    out: dict[str, dict[int, Path]] = {}
    for cam in sorted(p for p in folder.iterdir() if p.is_dir()):
        frames = {}
        for p in sorted(cam.iterdir()):
            m = _FRAME_RE.match(p.name)
            if m:
                frames[int(m.group(1))] = p
        if frames:
            out[cam.name] = frames
    if not out:
        raise MocapError(f"{folder}: no frames found (expected DIR/CAMERA/frame_NNNNNN.png)")
    return out


def read_image_frames(folder, camera_names, *, threshold: float | None = None, first_frame: int | None = None,
                      min_area: int = 2, max_area: int = 5000) -> Detections:
    """Detections of the blobs in every frame image under ``folder`` (``CAMERA/frame_NNNNNN.png``): camera
    indices follow ``camera_names`` (a camera folder not among them is an error naming it), frame indices
    are the file numbers minus ``first_frame`` (default: the smallest number). One image at a time (a
    loop over images; each image is processed with vectorised OpenCV / numpy)."""
    import cv2

    files = image_files(folder)
    names = tuple(camera_names)
    for cam in files:
        if cam not in names:
            raise MocapError(f"{Path(folder) / cam}: camera {cam!r} is not in the calibration (its cameras: "
                             f"{', '.join(names)})")
    start = min(min(f) for f in files.values()) if first_frame is None else int(first_frame)
    fr, cm, xy = [], [], []
    for cam, frames in files.items():
        c = names.index(cam)
        for num, path in frames.items():
            img, reason = read_image(path, cv2.IMREAD_GRAYSCALE | cv2.IMREAD_ANYDEPTH)
            if img is None:
                raise FormatError(str(path), f"cannot read the image ({reason})")
            pts = detect_blobs(img, threshold=threshold, min_area=min_area, max_area=max_area)
            if num - start < 0:
                continue
            fr.append(np.full(len(pts), num - start, np.int64))
            cm.append(np.full(len(pts), c, np.int64))
            xy.append(pts)
    return Detections(np.concatenate(fr), np.concatenate(cm), np.concatenate(xy).reshape(-1, 2), names)

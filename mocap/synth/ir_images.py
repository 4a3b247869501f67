"""Infrared-style camera frames of a capture: a dark, slightly noisy background and a bright disc per visible
marker, sized by its distance (the marker's diameter projected, as `mocap.synth.capture.blob_radii`), with
a Gaussian blur. For testing 2D blob detection: an isolated disc's intensity-weighted centroid is its
projected centre (to ~0.05 px). Pixels follow OpenCV's convention (pixel (0, 0) is centred at (0, 0)).
"""

from __future__ import annotations

import math
import os
from pathlib import Path

import cv2
import numpy as np

from mocap.cameras import CameraRig
from mocap.io.atomic import write_bytes_atomic
from mocap.synth.capture import MARKER_DIAMETER, MIN_BLOB_RADIUS_PX, blob_radii, marker_visibility

__all__ = ["render_ir_image", "render_ir_frames", "write_ir_frames"]


def render_ir_image(size, uv, radius, *, peak: float = 250.0, background: float = 12.0,
                    blur_sigma: float = 0.7, read_noise: float = 1.5,
                    rng: np.random.Generator | None = None) -> np.ndarray:
    """(H, W) uint8 image of size (width, height) with discs at uv (M, 2) px of radius (M,) px.

    Each disc is anti-aliased (pixel coverage ~ clip(r + 0.5 - d, 0, 1)) at ``peak`` over ``background``,
    overlapping discs add up (then saturate at 255), the image is blurred by ``blur_sigma`` px and gets
    Gaussian read noise of ``read_noise`` (from ``rng``; none without one)."""
    w, h = int(size[0]), int(size[1])
    uv = np.asarray(uv, np.float64).reshape(-1, 2)
    radius = np.asarray(radius, np.float64).reshape(-1)
    img = np.zeros(h * w, np.float64)
    if uv.shape[0]:
        half = int(math.ceil(radius.max() + 1.5))
        off = np.arange(-half, half + 1)
        cu, cv = np.rint(uv[:, 0]).astype(np.int64), np.rint(uv[:, 1]).astype(np.int64)
        px = cu[:, None, None] + off[None, None, :]  # (M, 1, P)
        py = cv[:, None, None] + off[None, :, None]  # (M, P, 1)
        d = np.hypot(px - uv[:, 0, None, None], py - uv[:, 1, None, None])
        cov = np.clip(radius[:, None, None] + 0.5 - d, 0.0, 1.0)
        px, py = np.broadcast_to(px, cov.shape), np.broadcast_to(py, cov.shape)
        inside = (px >= 0) & (px < w) & (py >= 0) & (py < h) & (cov > 0)
        img += np.bincount((py * w + px)[inside], cov[inside], h * w)
    img = img.reshape(h, w) * peak
    if blur_sigma > 0:
        img = cv2.GaussianBlur(img, (0, 0), blur_sigma, borderType=cv2.BORDER_CONSTANT)
    img += background
    if rng is not None and read_noise > 0:
        img += rng.standard_normal(img.shape) * read_noise
    return np.clip(np.rint(img), 0, 255).astype(np.uint8)


def _views(rig: CameraRig, marker_world, visible):
    X = np.asarray(marker_world, np.float64)
    vis = marker_visibility(rig, X)
    mask = vis["visible"] if visible is None else np.asarray(visible, bool) & vis["visible"]
    return vis["uv"], vis["depth"], mask


def render_ir_frames(rig: CameraRig, marker_world, visible=None, *, seed: int = 0,
                     marker_diameter: float = MARKER_DIAMETER, min_radius_px: float = MIN_BLOB_RADIUS_PX,
                     **kw) -> np.ndarray:
    """(F, C, H, W) uint8 frames of markers (F, M, 3) metres; ``visible`` (F, M, C) bool (e.g. the
    ``visible_mask`` of `simulate_capture`; None: every marker in front and in the image). All cameras
    must share one resolution; use `write_ir_frames` for long clips (F * C * H * W bytes in memory).
    ``kw``: options of `render_ir_image`."""
    sizes = np.unique(rig.sizes, axis=0)
    if sizes.shape[0] != 1:
        raise ValueError("render_ir_frames needs one resolution for all cameras; use write_ir_frames")
    w, h = (int(v) for v in sizes[0])
    uv, depth, mask = _views(rig, marker_world, visible)
    F, C = uv.shape[0], rig.n_cameras
    rng = np.random.default_rng(seed)
    out = np.empty((F, C, h, w), np.uint8)
    for f in range(F):  # one image per step, each fully vectorised
        for c in range(C):
            m = mask[f, :, c]
            r = blob_radii(depth[f, m, c], rig.K[c, 0, 0], marker_diameter, min_radius_px)
            out[f, c] = render_ir_image((w, h), uv[f, m, c], r, rng=rng, **kw)
    return out


def write_ir_frames(folder: str | os.PathLike, rig: CameraRig, marker_world, visible=None, *,
                    first_frame: int = 0, seed: int = 0, marker_diameter: float = MARKER_DIAMETER,
                    min_radius_px: float = MIN_BLOB_RADIUS_PX, overwrite: bool = True, **kw) -> list[Path]:
    """Render like `render_ir_frames` and write ``folder/CAMERA/frame_000123.png`` (8-bit grey PNG; the
    number is ``first_frame`` + the frame's index, 6 digits), one image at a time, atomically. Camera
    folders are created. Returns the paths written (frame-major)."""
    folder = Path(folder)
    uv, depth, mask = _views(rig, marker_world, visible)
    rng = np.random.default_rng(seed)
    for name in rig.names:
        (folder / name).mkdir(parents=True, exist_ok=True)
    paths = []
    for f in range(uv.shape[0]):
        for c, name in enumerate(rig.names):
            m = mask[f, :, c]
            r = blob_radii(depth[f, m, c], rig.K[c, 0, 0], marker_diameter, min_radius_px)
            img = render_ir_image(rig.sizes[c], uv[f, m, c], r, rng=rng, **kw)
            ok, png = cv2.imencode(".png", img)
            if not ok:
                raise RuntimeError("PNG encoding failed")
            path = folder / name / f"frame_{first_frame + f:06d}.png"
            paths.append(write_bytes_atomic(path, png.tobytes(), overwrite=overwrite))
    return paths

"""A synthetic camera rig around a capture volume: one or two rings of cameras aimed at it.

World: metres, Z-up. Every camera sees the whole (padded) volume inside its image with a margin; its
distance from the volume centre follows from the volume size and its focal length.
"""

from __future__ import annotations

import numpy as np

from mocap.camera_model import distort, distortion_valid_radius
from mocap.cameras import CameraRig
from mocap.rotations import quat_from_matrix, quat_to_rotvec

__all__ = ["make_rig", "look_at", "camera_names"]

_MAX_CAMERAS = 32
_TWO_RINGS_ABOVE = 12  # more cameras than this: two rings (lower and upper)
_ROLL_DEG = 1.5  # |roll| about the optical axis, degrees
_AIM_JITTER = 0.05  # aim point jitter, fraction of the volume's half extents


def camera_names(n: int) -> tuple[str, ...]:
    """``cam01``, ``cam02``, ... (zero-padded so they sort in order)."""
    return tuple(f"cam{i + 1:02d}" for i in range(n))


def look_at(centers, targets, roll=0.0) -> np.ndarray:
    """(..., 3) world-to-camera Rodrigues vectors of cameras at ``centers`` (..., 3) looking at ``targets``
    (..., 3), image x to the right and y down relative to world Z-up, turned by ``roll`` (radians) about the
    optical axis. The view direction must not be vertical."""
    centers = np.asarray(centers, np.float64)
    fwd = np.asarray(targets, np.float64) - centers
    fwd = fwd / np.linalg.norm(fwd, axis=-1, keepdims=True)
    right = np.cross(fwd, [0.0, 0.0, 1.0])
    right = right / np.linalg.norm(right, axis=-1, keepdims=True)
    down = np.cross(fwd, right)
    roll = np.asarray(roll, np.float64)[..., None]
    c, s = np.cos(roll), np.sin(roll)
    right, down = c * right + s * down, -s * right + c * down
    R = np.stack([right, down, fwd], axis=-2)  # rows: camera axes in world coordinates
    return quat_to_rotvec(quat_from_matrix(R))


def _intrinsics(rng, n, width, height):
    fx = width * rng.uniform(0.58, 0.95, n)  # 1188-1946 px for 2048 wide: 56-82 degrees horizontal field
    fy = fx * (1.0 + rng.uniform(-0.004, 0.004, n))
    cx = (width - 1) / 2 + rng.uniform(-0.015, 0.015, n) * width
    cy = (height - 1) / 2 + rng.uniform(-0.015, 0.015, n) * height
    K = np.zeros((n, 3, 3))
    K[:, 0, 0], K[:, 1, 1], K[:, 0, 2], K[:, 1, 2], K[:, 2, 2] = fx, fy, cx, cy, 1.0
    k1 = rng.uniform(-0.3, 0.1, n)
    k2 = rng.uniform(-0.03, 0.03, n) + np.maximum(-k1, 0.0) * rng.uniform(0.1, 0.4, n)
    p = rng.choice([-1.0, 1.0], (n, 2)) * 10.0 ** rng.uniform(-4, -3, (n, 2))
    k3 = rng.uniform(-0.01, 0.01, n)
    dist = np.column_stack([k1, k2, p[:, 0], p[:, 1], k3])
    # the radial polynomial must stay monotonic well beyond the image corners: shrink it until it does
    corner = np.hypot(np.maximum(cx, width - 1 - cx) / fx, np.maximum(cy, height - 1 - cy) / fy)
    for _ in range(20):
        bad = distortion_valid_radius(dist) < 1.5 * corner
        if not bad.any():
            break
        dist[bad, 0:2] *= 0.7
        dist[bad, 4] *= 0.7
    return K, dist


def _fits(K, dist, sizes, rvec, tvec, corners, margin, r_valid):
    """(C, G) whether every corner projects inside the image with ``margin`` (fraction of the size)."""
    from mocap.rotations import quat_from_rotvec, quat_to_matrix

    R = quat_to_matrix(quat_from_rotvec(rvec))  # (C, G, 3, 3)
    xc = np.einsum("cgij,kj->cgki", R, corners) + tvec[:, :, None, :]
    z = xc[..., 2]
    xn = xc[..., :2] / np.where(z > 0, z, 1.0)[..., None]
    xd = distort(dist[:, None, None, :], xn)
    u = K[:, None, None, 0, 0] * xd[..., 0] + K[:, None, None, 0, 2]
    v = K[:, None, None, 1, 1] * xd[..., 1] + K[:, None, None, 1, 2]
    w, h = sizes[:, 0, None, None], sizes[:, 1, None, None]
    ok = (z > 0.1) & (np.hypot(xn[..., 0], xn[..., 1]) < r_valid[:, None, None])
    ok &= (u >= margin * w) & (u <= (1 - margin) * w) & (v >= margin * h) & (v <= (1 - margin) * h)
    return ok.all(-1)


def make_rig(volume_min, volume_max, n_cameras: int = 8, resolution=(2048, 1088), seed: int = 0, *,
             pad: float = 0.1, margin: float = 0.05, min_distance: float = 2.0) -> CameraRig:
    """A rig of ``n_cameras`` (1-32) cameras of ``resolution`` (width, height) px around the axis-aligned
    volume [volume_min, volume_max] (metres, Z-up; its bottom is taken as the floor).

    Cameras stand on one ring (two rings, lower and upper, alternating in azimuth, above 12 cameras), evenly
    spread in azimuth with jitter, 1.5-3 m above the floor (lower ring 1.5-2.1 m, upper 2.4-3.0 m), aimed at
    the volume centre (jittered by 5% of its half extents, roll within 1.5 degrees), so they look slightly
    down. Each camera's horizontal distance from the centre is the smallest (at least ``min_distance``, and
    outside the volume) at which the volume grown by ``pad`` metres projects inside the image with ``margin``
    (fraction of width and height) to spare. Intrinsics vary per camera: fx = width x U(0.58, 0.95), fy
    within 0.4% of fx, principal point within 1.5% of the size from the centre, k1 in [-0.3, 0.1], k2 small
    (positive when k1 < 0), |p1|, |p2| in [1e-4, 1e-3], |k3| < 0.01, shrunk where needed so the radial model
    stays monotonic to 1.5x the image corner. Deterministic in ``seed``.
    """
    n = int(n_cameras)
    if not 1 <= n <= _MAX_CAMERAS:
        raise ValueError(f"number of cameras must be 1 to {_MAX_CAMERAS}, not {n_cameras}")
    width, height = (int(v) for v in resolution)
    if width < 16 or height < 16:
        raise ValueError(f"resolution {width}x{height} is too small")
    lo = np.asarray(volume_min, np.float64).reshape(3)
    hi = np.asarray(volume_max, np.float64).reshape(3)
    if not (np.all(np.isfinite(lo)) and np.all(np.isfinite(hi)) and np.all(hi >= lo)):
        raise ValueError("volume_min and volume_max must be finite with volume_min <= volume_max")
    rng = np.random.default_rng(seed)
    lo_p, hi_p = lo - pad, hi + pad
    centre = (lo_p + hi_p) / 2
    half = (hi_p - lo_p) / 2
    corners = centre + half * np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)])

    K, dist = _intrinsics(rng, n, width, height)
    two_rings = n > _TWO_RINGS_ABOVE
    ring = np.arange(n) % 2 if two_rings else np.zeros(n, np.int64)
    spacing = 2 * np.pi / n
    azimuth = rng.uniform(0, 2 * np.pi) + spacing * np.arange(n) + rng.uniform(-0.2, 0.2, n) * spacing
    height_lo = np.where(ring == 0, 1.5, 2.4) if two_rings else np.full(n, 1.5)
    height_hi = np.where(ring == 0, 2.1, 3.0) if two_rings else np.full(n, 3.0)
    cam_z = lo[2] + rng.uniform(height_lo, height_hi)
    aim = centre + rng.uniform(-_AIM_JITTER, _AIM_JITTER, (n, 3)) * half
    roll = np.deg2rad(rng.uniform(-_ROLL_DEG, _ROLL_DEG, n))

    # smallest fitting distance on a geometric grid, per camera
    floor = max(min_distance, float(np.hypot(half[0], half[1])) + 0.3)
    grid = floor * 1.01 ** np.arange(400)  # up to ~54x the floor
    dirs = np.column_stack([np.cos(azimuth), np.sin(azimuth)])
    centers = np.empty((n, grid.size, 3))
    centers[..., :2] = aim[:, None, :2] + dirs[:, None, :] * grid[None, :, None]
    centers[..., 2] = cam_z[:, None]
    rvec = look_at(centers, np.broadcast_to(aim[:, None, :], centers.shape), roll[:, None])
    from mocap.rotations import quat_apply, quat_from_rotvec

    tvec = -quat_apply(quat_from_rotvec(rvec), centers)
    sizes = np.tile([width, height], (n, 1))
    fits = _fits(K, dist, sizes, rvec, tvec, corners, margin, distortion_valid_radius(dist))
    if not fits.any(-1).all():
        raise ValueError("no camera distance fits the volume in view; is the volume very flat or very tall?")
    g = fits.argmax(-1)
    idx = np.arange(n)
    return CameraRig(camera_names(n), sizes, K, dist, rvec[idx, g], tvec[idx, g])

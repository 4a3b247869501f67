"""Synthetic calibration data: a board waved through the capture volume, the board lying on the floor (it
sets the world frame), the grey images every camera takes of them, and a 3-marker wand wave as 2D detections.

World: metres, Z-up. Board poses are (rvec, tvec) board -> world: x_world = R(rvec) x_board + tvec, in the
board frame of `mocap.calibrate.boards` (origin at the outer corner of the square grid, x along a row, y down
the printed page, the printed face looking along -z).

Floor pose: the board lies face up on the floor (z = 0) with inner corner 0 (ChArUco id 0; a checkerboard's
first corner) at the world origin, world +X toward corner 1 (along the first row of corners), +Z up out of the
printed face and +Y = Z x X, toward the top edge of the page (row 0's side): every other corner has Y <= 0.
"""

from __future__ import annotations

import os
import zlib
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from mocap.calibrate.boards import BoardSpec
from mocap.cameras import CameraRig
from mocap.io.atomic import write_bytes_atomic
from mocap.io.wand_csv import WandDetections, format_wand_csv, read_wand_csv, write_wand_csv
from mocap.rotations import quat_from_matrix, quat_from_rotvec, quat_to_matrix, quat_to_rotvec
from mocap.synth.board_render import project_world, render_board_view, visible_corners

__all__ = ["board_wave_poses", "board_close_poses", "calibration_board_poses", "wand_volume", "floor_pose",
           "floor_poses", "render_calibration_images", "render_calibration_sets", "RenderJob", "encode_png",
           "wand_wave",
           "wand_detections", "WandDetections", "format_wand_csv", "write_wand_csv", "read_wand_csv",
           "DEFAULT_WAND_SPACING", "PNG_PARAMS"]

DEFAULT_WAND_SPACING = (0.0, 0.2, 0.5)  # metres along the wand: 0.2 m and 0.3 m gaps tell the ends apart
# zlib level 1, Huffman coding only, no PNG row filter: for noisy grey images this is both the fastest
# (~15 ms for 2048x1088) and the smallest of OpenCV's PNG settings
PNG_PARAMS = (cv2.IMWRITE_PNG_COMPRESSION, 1, cv2.IMWRITE_PNG_STRATEGY, cv2.IMWRITE_PNG_STRATEGY_HUFFMAN_ONLY,
              cv2.IMWRITE_PNG_FILTER, cv2.IMWRITE_PNG_FILTER_NONE)


def _volume(volume_min, volume_max):
    lo = np.asarray(volume_min, np.float64).reshape(3)
    hi = np.asarray(volume_max, np.float64).reshape(3)
    if not (np.all(np.isfinite(lo)) and np.all(np.isfinite(hi)) and np.all(hi > lo)):
        raise ValueError("volume_min and volume_max must be finite, volume_min < volume_max on every axis")
    return lo, hi


def _smooth_unit(rng, t: np.ndarray, cycles, n_terms: int = 3) -> np.ndarray:
    """(len(t),) a smooth signal in [-1, 1] reaching +-1: a main sinusoid of ``cycles`` periods over t in
    [0, 1] plus smaller harmonics of random frequency and phase, scaled by its largest magnitude."""
    f = np.concatenate([[cycles], cycles * rng.uniform(1.3, 2.6, n_terms - 1)])
    a = np.concatenate([[1.0], rng.uniform(0.15, 0.35, n_terms - 1)])
    phase = rng.uniform(0, 2 * np.pi, n_terms)
    s = np.sum(a[:, None] * np.sin(2 * np.pi * f[:, None] * t[None] + phase[:, None]), axis=0)
    return s / np.max(np.abs(s))


def _rotvec_to_matrix(v: np.ndarray) -> np.ndarray:
    return quat_to_matrix(quat_from_rotvec(v))


def board_wave_poses(volume_min, volume_max, n_poses: int = 60, max_tilt_deg: float = 60.0, seed: int = 0, *,
                     spec: BoardSpec | None = None, turns: float = 2.0, max_roll_deg: float = 20.0):
    """A board waved along a smooth path through the volume: ``n_poses`` (rvec, tvec) board -> world poses.

    The board stands upright (rows of squares horizontal, row 0 on top) facing horizontally, its facing
    direction turning ``turns`` times round the vertical over the wave so every camera of a ring around the
    volume sees its printed face in some poses; it is tilted about an in-plane axis by up to
    ``max_tilt_deg`` (the angle between its normal and the horizontal) and rolled about its normal by up to
    ``max_roll_deg``. Its centre (the board origin when ``spec`` is None) follows a Lissajous-like path
    reaching the volume's faces, inset by half the board's diagonal when ``spec`` is given."""
    lo, hi = _volume(volume_min, volume_max)
    n = int(n_poses)
    if n < 1:
        raise ValueError(f"n_poses must be at least 1, not {n_poses}")
    if not 0 <= max_tilt_deg < 90:
        raise ValueError(f"max_tilt_deg must be in [0, 90), not {max_tilt_deg}")
    rng = np.random.default_rng(seed)
    t = np.linspace(0.0, 1.0, n)
    inset = 0.0 if spec is None else 0.5 * float(np.hypot(*spec.size))
    half = np.maximum((hi - lo) / 2 - inset, 0.0)
    centre = (lo + hi) / 2 + half * np.stack([_smooth_unit(rng, t, c) for c in (1.0, 1.5, 2.5)], axis=1)
    yaw = rng.uniform(0, 2 * np.pi) + 2 * np.pi * turns * t
    face = np.stack([np.cos(yaw), np.sin(yaw), np.zeros(n)], axis=1)  # where the printed face looks
    z_b = -face
    y_b = np.tile([0.0, 0.0, -1.0], (n, 1))
    x_b = np.cross(y_b, z_b)
    R0 = np.stack([x_b, y_b, z_b], axis=2)  # columns: board axes in the world
    tilt = np.stack([_smooth_unit(rng, t, c) for c in (3.3, 2.7)], axis=1)
    tilt /= np.maximum(1.0, np.linalg.norm(tilt, axis=1))[:, None]
    tilt *= np.radians(max_tilt_deg)
    tilt_world = np.einsum("nij,nj->ni", R0[:, :, :2], tilt)  # an in-plane axis, scaled by the angle
    roll = np.radians(max_roll_deg) * _smooth_unit(rng, t, 1.7)
    R = _rotvec_to_matrix(tilt_world) @ R0 @ _rotvec_to_matrix(np.outer(roll, [0.0, 0.0, 1.0]))
    mid = np.zeros(3) if spec is None else np.array([spec.size[0] / 2, spec.size[1] / 2, 0.0])
    tvec = centre - R @ mid
    return [(rv, tv) for rv, tv in zip(quat_to_rotvec(quat_from_matrix(R)), tvec, strict=True)]


def board_close_poses(spec: BoardSpec, rig: CameraRig, cam: int, n_poses: int, seed: int = 0, *,
                      cover=(0.5, 0.8), tilt_deg=(20.0, 50.0), max_roll_deg: float = 15.0,
                      min_visible: float = 0.75):
    """``n_poses`` (rvec, tvec) board -> world poses of the board held close to camera ``cam``, as an
    operator waves it in front of each camera: its sheet covers ``cover`` (a uniform range) of the image
    width, its centre aimed over the set at the cells of a jittered grid across the image (the cells
    visited in a shuffled order), so its corners reach the image edges and corners; tilted by
    ``tilt_deg`` (uniform) about an in-plane axis whose direction turns over the set (so about both board
    axes, either sign) and rolled by up to ``max_roll_deg``; printed face toward the camera, row 0 up. A pose
    is moved back along its ray until at least ``min_visible`` of the inner corners are visible
    (`visible_corners`). Deterministic in (seed, cam)."""
    n = int(n_poses)
    if n < 1:
        return []
    rng = np.random.default_rng(np.random.SeedSequence([int(seed), int(cam), 0xB0A4D]))
    w, h = (float(v) for v in rig.sizes[cam])
    K, dist = rig.K[cam], rig.dist[cam]
    sheet_w, sheet_h = (float(v) for v in spec.size)
    b = rng.uniform(*cover, n)  # fraction of the width the sheet covers
    # aim points: a grid of cells across the image, as square as the count allows, visited shuffled
    gx = max(1, int(round(np.sqrt(n * w / h))))
    gy = max(1, int(np.ceil(n / gx)))
    cells = rng.permutation(gx * gy)[:n]
    fx_, fy_ = (cells % gx + rng.uniform(0.2, 0.8, n)) / gx, (cells // gx + rng.uniform(0.2, 0.8, n)) / gy
    half_w = 0.5 * b * w
    half_h = 0.5 * b * w * sheet_h / sheet_w
    u = half_w + fx_ * np.maximum(w - 2 * half_w, 0.0)  # the sheet's centre: its edge reaches the image's
    v = half_h + fy_ * np.maximum(h - 2 * half_h, 0.0)
    ray = cv2.undistortPoints(np.column_stack([u, v]).reshape(-1, 1, 2), K, dist).reshape(-1, 2)
    ray = np.column_stack([ray, np.ones(n)])
    depth = K[0, 0] * sheet_w / (b * w)  # along the optical axis: the frontal sheet's width is b * w
    # orientation in the camera frame: frontal (board x = image x, y = image y, z = view), then tilted
    phi = rng.uniform(0, 2 * np.pi) + 2 * np.pi * np.arange(n) / n * 1.618 + rng.uniform(-0.3, 0.3, n)
    ang = np.radians(rng.uniform(*tilt_deg, n))
    tilt = np.column_stack([np.cos(phi), np.sin(phi), np.zeros(n)]) * ang[:, None]
    roll = np.radians(max_roll_deg) * rng.uniform(-1, 1, n)
    # frontal to the line of sight (board z along the ray, x as near image x as it can be), so the tilt is
    # the angle between the sight line and the board normal (views beyond ~60 degrees detect poorly)
    z_c = ray / np.linalg.norm(ray, axis=1, keepdims=True)
    x_c = np.array([1.0, 0.0, 0.0]) - z_c[:, :1] * z_c
    x_c /= np.linalg.norm(x_c, axis=1, keepdims=True)
    frontal = np.stack([x_c, np.cross(z_c, x_c), z_c], axis=2)  # columns: board axes in the camera frame
    tilt = np.einsum("nij,nj->ni", frontal, tilt)  # the in-plane tilt axis, in the camera frame
    R_bc = _rotvec_to_matrix(tilt) @ frontal @ _rotvec_to_matrix(np.outer(roll, [0.0, 0.0, 1.0]))
    R_cw = _rotvec_to_matrix(rig.rvec[cam][None])[0]  # world -> camera
    R_bw = np.einsum("ji,njk->nik", R_cw, R_bc)
    mid = np.array([sheet_w / 2, sheet_h / 2, 0.0])
    scale = np.ones(n)
    for _ in range(12):  # back off along the ray until the corners are in view
        centre_c = ray * (depth * scale)[:, None]
        t_bc = centre_c - R_bc @ mid
        t_bw = (t_bc - rig.tvec[cam]) @ R_cw  # R_cw^T (t_bc - t_cw)
        poses = [(quat_to_rotvec(quat_from_matrix(R)), t) for R, t in zip(R_bw, t_bw, strict=True)]
        vis = np.array([visible_corners(spec, rig, cam, p)[1].mean() for p in poses])
        bad = vis < min_visible
        if not bad.any():
            break
        scale[bad] *= 1.1
    return poses


def calibration_board_poses(volume_min, volume_max, rig: CameraRig, spec: BoardSpec, n_poses: int = 60,
                            seed: int = 0, *, wave_fraction: float = 0.2, max_tilt_deg: float = 60.0):
    """The board poses of a calibration capture: ``n_poses`` in all, the first ``n_wave = max(1,
    round(wave_fraction * n_poses))`` waved through the volume (`board_wave_poses`: views shared by
    several cameras), then the rest held close to each camera in turn (`board_close_poses`: camera k gets
    ``(n_poses - n_wave) // C`` views, the first ``(n_poses - n_wave) % C`` cameras one more), cameras in
    order. Returns (poses, camera) with camera -1 for the wave poses."""
    n = int(n_poses)
    C = rig.n_cameras
    n_wave = min(n, max(1, int(round(wave_fraction * n))))
    poses = board_wave_poses(volume_min, volume_max, n_wave, max_tilt_deg, seed=seed, spec=spec)
    owner = [-1] * n_wave
    rest = n - n_wave
    for c in range(C):
        k = rest // C + (1 if c < rest % C else 0)
        poses += board_close_poses(spec, rig, c, k, seed=seed)
        owner += [c] * k
    return poses, owner


def floor_pose(spec: BoardSpec):
    """(rvec, tvec) board -> world of the board lying on the floor, corner 0 at the origin (module docstring):
    a half turn about X (board y -> world -Y, board z -> world -Z)."""
    x0, y0, _ = spec.object_points()[0]
    return np.array([np.pi, 0.0, 0.0]), np.array([-x0, y0, 0.0])


def floor_poses(spec: BoardSpec, volume_min, volume_max, n_positions: int = 1, seed: int = 0):
    """(poses, names): ``n_positions`` placements (rvec, tvec) board -> world of the board lying face up on
    the floor (z = 0) and their image stems. The first, ``floor``, is `floor_pose` (corner 0 at the world
    origin: it sets the origin and X); the others, ``floor_1``, ``floor_2``, ..., are spread round the
    volume's floor (centres at 0.75 of its half extents from its centre, evenly in angle from a random
    start, jittered), each turned about Z at random: together they give the floor plane over metres."""
    n = int(n_positions)
    if n < 1:
        raise ValueError(f"n_positions must be at least 1, not {n_positions}")
    lo, hi = _volume(volume_min, volume_max)
    rng = np.random.default_rng(np.random.SeedSequence([int(seed), 0xF1002]))
    poses, names = [floor_pose(spec)], ["floor"]
    R0 = _rotvec_to_matrix(poses[0][0][None])[0]
    mid = np.array([spec.size[0] / 2, spec.size[1] / 2, 0.0])  # the sheet's centre, board frame
    centre, half = (lo[:2] + hi[:2]) / 2, (hi[:2] - lo[:2]) / 2
    a0 = rng.uniform(0, 2 * np.pi)
    for k in range(1, n):
        a = a0 + 2 * np.pi * (k - 1) / (n - 1) + rng.uniform(-0.2, 0.2)
        c = centre + 0.75 * half * np.array([np.cos(a), np.sin(a)])
        yaw = rng.uniform(0, 2 * np.pi)
        Rz = np.array([[np.cos(yaw), -np.sin(yaw), 0.0], [np.sin(yaw), np.cos(yaw), 0.0], [0.0, 0.0, 1.0]])
        R = Rz @ R0
        poses.append((quat_to_rotvec(quat_from_matrix(R)), np.array([c[0], c[1], 0.0]) - R @ mid))
        names.append(f"floor_{k}")
    return poses, names


def encode_png(img: np.ndarray) -> bytes:
    """PNG bytes of a uint8 image with the fixed `PNG_PARAMS` (deterministic)."""
    ok, buf = cv2.imencode(".png", img, list(PNG_PARAMS))
    if not ok:
        raise RuntimeError("PNG encoding failed")
    return buf.tobytes()


def _image_rng(seed: int, cam: int, stem: str) -> np.random.Generator:
    return np.random.default_rng(np.random.SeedSequence([int(seed), int(cam), zlib.crc32(stem.encode())]))


def render_calibration_images(spec: BoardSpec, rig: CameraRig, poses, out_dir, seed: int = 0,
                              progress=None, *, names=None, min_visible: float = 0.3, blur_px=(0.5, 1.0),
                              noise_std=(1.0, 3.0), gain=(0.75, 1.25), offset=(-8.0, 8.0)):
    """Render every camera's view of every pose and write ``out_dir/CAM/STEM.png`` (STEM: ``names[i]`` or the
    pose index as ``NNNN``; CAM: the camera's name) atomically; deterministic in ``seed`` (each image's
    randomness comes from (seed, camera index, STEM) alone). A view is skipped when fewer than
    ``min_visible`` of the inner corners are visible (in front, inside the image, printed face toward the
    camera). Per image, uniform in the (low, high) ranges: blur sigma (px), read noise (DN), exposure gain
    and offset (DN). progress(done, total) is called after each view. Returns [(camera name, pose index,
    path)] of the files written."""
    job = RenderJob(spec, poses, out_dir, seed, names, min_visible)
    return render_calibration_sets(rig, [job], progress, blur_px=blur_px, noise_std=noise_std, gain=gain,
                                   offset=offset)[0]


@dataclass(frozen=True, eq=False)
class RenderJob:
    """One set of board images for `render_calibration_sets`: its board, poses (rvec, tvec) board -> world,
    folder, seed, file stems (None: ``NNNN``) and the visible fraction of corners a view needs."""

    spec: BoardSpec
    poses: list
    out_dir: os.PathLike | str
    seed: int = 0
    names: list | None = None
    min_visible: float = 0.3


def render_calibration_sets(rig: CameraRig, jobs, progress=None, *, blur_px=(0.5, 1.0), noise_std=(1.0, 3.0),
                            gain=(0.75, 1.25), offset=(-8.0, 8.0)):
    """`render_calibration_images` of several sets (`RenderJob`: the board waved, the board on the floor)
    in one camera-major pass, so each camera's ray map is built once (1-2 s each); the same files as
    rendering each set alone. Returns one list [(camera name, pose index, path)] per job."""
    jobs = list(jobs)
    stems = []
    for j in jobs:
        st = [f"{i:04d}" for i in range(len(j.poses))] if j.names is None else [str(x) for x in j.names]
        if len(st) != len(j.poses) or len(set(st)) != len(st):
            raise ValueError("names must give one distinct file stem per pose")
        stems.append(st)
    total, done = rig.n_cameras * sum(len(j.poses) for j in jobs), 0
    written = [[] for _ in jobs]
    for c in range(rig.n_cameras):  # camera-major: one camera's ray map is cached at a time
        for k, j in enumerate(jobs):
            cam_dir = Path(j.out_dir) / rig.names[c]
            for i, pose in enumerate(j.poses):
                _, ok = visible_corners(j.spec, rig, c, pose)
                img = None
                if ok.mean() >= j.min_visible:
                    rng = _image_rng(j.seed, c, stems[k][i])
                    img = render_board_view(j.spec, rig, c, pose, blur_sigma_px=rng.uniform(*blur_px),
                                            noise_std=rng.uniform(*noise_std),
                                            exposure=(rng.uniform(*gain), rng.uniform(*offset)), rng=rng)
                if img is not None:
                    buf = encode_png(img)
                    cam_dir.mkdir(parents=True, exist_ok=True)
                    path = cam_dir / f"{stems[k][i]}.png"
                    write_bytes_atomic(path, buf)
                    written[k].append((rig.names[c], i, path))
                done += 1
                if progress is not None:
                    progress(done, total)
    # each job's list in its own order (camera-major), as render_calibration_images gives it
    return written


# -------------------------------------------------------------------------------------------------- wand
def wand_wave(volume_min, volume_max, duration_s: float = 20.0, fps: float = 120.0,
              spacing=DEFAULT_WAND_SPACING, seed: int = 0) -> np.ndarray:
    """(F, M, 3) world positions (metres) of the M collinear markers of a rigid wand waved through the whole
    volume for ``duration_s`` at ``fps`` (F = round(duration_s * fps)); ``spacing``: (M,) increasing marker
    positions along the wand (metres, uneven so the ends differ). The wand's midpoint follows a smooth
    Lissajous-like path reaching every face of the volume inset by half the wand's length (so every marker
    stays inside); its direction turns about the vertical and pitches up to 70 degrees."""
    lo, hi = _volume(volume_min, volume_max)
    s = np.asarray(spacing, np.float64).reshape(-1)
    if s.size < 2 or not np.all(np.diff(s) > 0) or not np.all(np.isfinite(s)):
        raise ValueError(f"wand spacing must be increasing positions in metres, not {spacing!r}")
    half_len = (s[-1] - s[0]) / 2
    half = (hi - lo) / 2 - half_len
    if np.any(half <= 0):
        raise ValueError(f"the volume must be larger than the wand ({2 * half_len:g} m) on every axis")
    n = int(round(duration_s * fps))
    if n < 2:
        raise ValueError("the wave needs at least 2 frames")
    rng = np.random.default_rng(seed)
    t = np.arange(n) / (n - 1)
    cycles = duration_s / 20.0 * np.array([2.0, 3.0, 7.0])  # per 20 s: 2 and 3 sweeps across, 7 up and down
    mid = (lo + hi) / 2 + half * np.stack([_smooth_unit(rng, t, c) for c in cycles], axis=1)
    az = rng.uniform(0, 2 * np.pi) + 2 * np.pi * (duration_s / 10.0) * t + 0.6 * _smooth_unit(rng, t, 3.0)
    el = np.radians(70.0) * _smooth_unit(rng, t, duration_s / 20.0 * 5.0)
    d = np.stack([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)], axis=1)
    offs = s - (s[0] + s[-1]) / 2
    return mid[:, None, :] + offs[None, :, None] * d[:, None, :]


def wand_volume(rig: CameraRig, volume_min, volume_max, *, reach: float = 0.8, top: float = 2.4):
    """(lo, hi) the box a wand wave sweeps (metres, world): an operator waves the wand through the whole
    space the cameras look into, not only the capture volume, so every camera sees it across its image.
    Horizontally the box is centred on the volume and grows to ``reach`` of the nearest camera's
    horizontal distance over sqrt(2) (its corners stay that fraction of the way to the nearest camera);
    vertically from the volume's floor to ``top`` metres above it (a wand held up), and never smaller
    than the volume."""
    lo, hi = _volume(volume_min, volume_max)
    centre = (lo + hi) / 2
    R = _rotvec_to_matrix(np.asarray(rig.rvec, np.float64))
    cam = -np.einsum("nji,nj->ni", R, np.asarray(rig.tvec, np.float64))  # camera centres: -R^T t
    d = float(np.min(np.linalg.norm(cam[:, :2] - centre[:2], axis=1)))
    half = np.maximum((hi - lo)[:2] / 2, reach * d / np.sqrt(2))
    wlo = np.array([centre[0] - half[0], centre[1] - half[1], lo[2]])
    whi = np.array([centre[0] + half[0], centre[1] + half[1], max(hi[2], lo[2] + top)])
    return wlo, whi


def wand_detections(rig: CameraRig, wand_world: np.ndarray, noise_px: float = 0.2, seed: int = 0, *,
                    min_separation_px: float = 2.0) -> WandDetections:
    """Every camera's 2D detections of the wand markers (F, M, 3) world metres: projected through the full
    OpenCV model, plus Gaussian noise of ``noise_px`` per axis; dropped where behind the camera, outside its
    field of view or outside the image, and both of a pair closer than ``min_separation_px`` (their blobs
    would merge)."""
    W = np.asarray(wand_world, np.float64)
    if W.ndim != 3 or W.shape[2] != 3:
        raise ValueError(f"wand positions must be (frames, markers, 3), not {W.shape}")
    F, M, _ = W.shape
    rng = np.random.default_rng(seed)
    parts = []
    for c in range(rig.n_cameras):  # a loop over cameras; each projects all frames at once
        uv, ok = project_world(rig, c, W.reshape(-1, 3))
        uv = uv.reshape(F, M, 2) + rng.normal(0.0, noise_px, (F, M, 2))
        ok = ok.reshape(F, M)
        w, h = rig.sizes[c]
        ok &= (uv[..., 0] >= -0.5) & (uv[..., 0] <= w - 0.5) & (uv[..., 1] >= -0.5) & (uv[..., 1] <= h - 0.5)
        if min_separation_px > 0 and M > 1:
            d = np.linalg.norm(uv[:, :, None] - uv[:, None, :], axis=-1)
            d[:, np.arange(M), np.arange(M)] = np.inf
            close = (d < min_separation_px) & ok[:, :, None] & ok[:, None, :]
            ok &= ~close.any(axis=2)
        f, m = np.nonzero(ok)
        parts.append((f, np.full(f.size, c), uv[f, m], m))
    frame, cam, xy, marker = (np.concatenate([p[k] for p in parts]) for k in range(4))
    order = np.lexsort((xy[:, 0], cam, frame))
    return WandDetections(frame[order].astype(np.int64), cam[order].astype(np.int64), xy[order],
                          marker[order].astype(np.int64))

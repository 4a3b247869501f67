"""Calibration data: board wave poses, the floor pose, calibration images on disk, the wand wave and its
2D detections (their CSV: test_wand_csv.py)."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
from camera_helpers import look_at_pose

from mocap.calibrate.boards import parse_board
from mocap.cameras import CameraRig
from mocap.synth.board_render import BACKGROUND, render_board_view, visible_corners
from mocap.synth.calibration_data import (
    DEFAULT_WAND_SPACING,
    RenderJob,
    board_close_poses,
    board_wave_poses,
    calibration_board_poses,
    floor_pose,
    floor_poses,
    render_calibration_images,
    render_calibration_sets,
    wand_detections,
    wand_volume,
    wand_wave,
)

LO, HI = np.array([-2.0, -1.5, 0.0]), np.array([2.0, 1.5, 2.0])
SPEC = parse_board("charuco:7x5:0.1:0.075:DICT_4X4_50")


def ring_rig(n=4, size=(640, 360), f=330.0, radius=5.0):
    """``n`` cameras on a ring 2.5 m high around the volume, aimed at its centre."""
    az = 2 * np.pi * np.arange(n) / n + 0.3
    poses = [look_at_pose((radius * np.cos(a), radius * np.sin(a), 2.5), (0, 0, 0.9)) for a in az]
    K = [[[f, 0, (size[0] - 1) / 2], [0, f, (size[1] - 1) / 2], [0, 0, 1]]] * n
    dist = [(-0.1 * (i % 2), 0.01, 0, 0, 0) for i in range(n)]
    return CameraRig(tuple(f"cam{i + 1}" for i in range(n)), [size] * n, K, dist, [p[0] for p in poses],
                     [p[1] for p in poses])


def rotation(pose):
    return cv2.Rodrigues(np.asarray(pose[0], float))[0]


# ------------------------------------------------------------------------------------------------ poses
def test_board_wave_poses():
    poses = board_wave_poses(LO, HI, 60, 60.0, seed=3, spec=SPEC)
    assert len(poses) == 60
    R = np.stack([rotation(p) for p in poses])
    tvec = np.stack([p[1] for p in poses])
    centre = R @ [SPEC.size[0] / 2, SPEC.size[1] / 2, 0] + tvec
    normal = -R[:, :, 2]  # where the printed face looks
    tilt = np.degrees(np.arcsin(np.abs(normal[:, 2])))
    assert tilt.max() <= 60.0 + 1e-9 and tilt.max() > 45.0  # tilted, up to 60 degrees
    half_diag = 0.5 * np.hypot(*SPEC.size)
    assert np.all(centre >= LO + half_diag - 1e-9) and np.all(centre <= HI - half_diag + 1e-9)
    extent = np.ptp(centre, axis=0) / (HI - LO - 2 * half_diag)
    assert np.all(extent > 0.7)  # through the volume
    assert np.linalg.norm(np.diff(centre, axis=0), axis=1).max() < 0.6  # a smooth path, not jumps
    yaw = np.degrees(np.arctan2(normal[:, 1], normal[:, 0]))
    assert np.all(np.histogram(yaw, bins=8, range=(-180, 180))[0] > 0)  # faces every side in turn
    again = board_wave_poses(LO, HI, 60, 60.0, seed=3, spec=SPEC)
    assert np.array_equal(np.stack(poses), np.stack(again))
    other = board_wave_poses(LO, HI, 60, 60.0, seed=4, spec=SPEC)
    assert not np.array_equal(poses[0][1], other[0][1])
    with pytest.raises(ValueError):
        board_wave_poses(HI, LO)


def image_cells(uv, size, nx=8, ny=4):
    """Fraction of an nx x ny grid of image cells that the pixels ``uv`` (N, 2) hit."""
    ix = np.clip((uv[:, 0] / size[0] * nx).astype(int), 0, nx - 1)
    iy = np.clip((uv[:, 1] / size[1] * ny).astype(int), 0, ny - 1)
    return len(set(zip(ix.tolist(), iy.tolist(), strict=True))) / (nx * ny)


def test_board_close_poses_fill_each_cameras_image():
    rig = ring_rig()
    for c in range(rig.n_cameras):
        poses = board_close_poses(SPEC, rig, c, 9, seed=2)
        assert len(poses) == 9
        uvs = []
        centre_cam = -rotation((rig.rvec[c], None)).T @ rig.tvec[c]
        for p in poses:
            uv, ok = visible_corners(SPEC, rig, c, p)
            assert ok.mean() >= 0.75  # fully or mostly in this camera's view
            uvs.append(uv[ok])
            R = rotation(p)
            mid = R @ [SPEC.size[0] / 2, SPEC.size[1] / 2, 0] + p[1]
            sight = (mid - centre_cam) / np.linalg.norm(mid - centre_cam)
            angle = np.degrees(np.arccos(sight @ R[:, 2]))  # board z: away from the printed face
            assert 20.0 - 1e-6 <= angle <= 50.0 + 1e-6  # tilted, printed face toward the camera
            assert np.linalg.norm(mid - centre_cam) < 1.5  # close: the 0.7 m board fills the image
        uv = np.concatenate(uvs)
        pp = rig.K[c, :2, 2]
        assert image_cells(uv, rig.sizes[c]) >= 0.75  # the corners spread over the whole image ...
        assert np.linalg.norm(uv - pp, axis=1).max() / np.linalg.norm(pp) > 0.7  # ... toward its corners
    again = board_close_poses(SPEC, rig, 1, 9, seed=2)
    same = board_close_poses(SPEC, rig, 1, 9, seed=2)
    assert np.array_equal(np.stack(again), np.stack(same))
    assert not np.array_equal(np.stack(again), np.stack(board_close_poses(SPEC, rig, 1, 9, seed=3)))
    assert board_close_poses(SPEC, rig, 0, 0) == []


def test_calibration_board_poses_split():
    rig = ring_rig()
    poses, owner = calibration_board_poses(LO, HI, rig, SPEC, 30, seed=1)
    assert len(poses) == len(owner) == 30
    assert owner == [-1] * 6 + [0] * 6 + [1] * 6 + [2] * 6 + [3] * 6  # a fifth waved, the rest per camera
    wave = board_wave_poses(LO, HI, 6, 60.0, seed=1, spec=SPEC)
    assert np.array_equal(np.stack(poses[:6]), np.stack(wave))
    assert np.array_equal(np.stack(poses[6:12]), np.stack(board_close_poses(SPEC, rig, 0, 6, seed=1)))
    _, owner = calibration_board_poses(LO, HI, rig, SPEC, 7, seed=1)
    assert owner == [-1, 0, 0, 1, 1, 2, 3]


def test_wand_volume_lets_every_camera_see_the_wand_across_its_image():
    rig = ring_rig()
    lo, hi = wand_volume(rig, LO, HI)
    assert np.all(lo <= LO) and np.all(hi >= HI) and lo[2] == LO[2] and hi[2] == pytest.approx(2.4)
    corner = np.hypot(*(hi - lo)[:2]) / 2
    assert corner == pytest.approx(0.8 * 5.0)  # its corners 0.8 of the way to the (nearest) camera
    old = wand_detections(rig, wand_wave(LO, HI, 20.0, 60.0, seed=1), noise_px=0.0)
    new = wand_detections(rig, wand_wave(lo, hi, 20.0, 60.0, seed=1), noise_px=0.0)
    for c in range(rig.n_cameras):
        before = image_cells(old.xy[old.camera == c], rig.sizes[c])
        after = image_cells(new.xy[new.camera == c], rig.sizes[c])
        assert after >= 0.35 and after > 1.4 * before, (c, before, after)
    assert len(new) > 0.5 * new.frame.max() * 3 * rig.n_cameras  # most markers seen by most cameras
    big = wand_volume(rig, (-9, -9, 0), (9, 9, 3))
    assert np.array_equal(big[0], [-9, -9, 0]) and np.array_equal(big[1], [9, 9, 3])  # never smaller


def test_floor_pose_sets_the_world_frame():
    for spec in (SPEC, parse_board("checkerboard:9x6:0.04")):
        pose = floor_pose(spec)
        X = spec.object_points() @ rotation(pose).T + pose[1]
        nx = spec.corner_grid[0]
        assert np.abs(X[:, 2]).max() < 1e-12  # on the floor
        np.testing.assert_allclose(X[0], 0, atol=1e-12)  # corner 0 at the origin
        np.testing.assert_allclose(X[1], [spec.square, 0, 0], atol=1e-12)  # +X toward corner 1
        np.testing.assert_allclose(X[nx], [0, -spec.square, 0], atol=1e-12)  # the next row at -Y
        np.testing.assert_allclose(-rotation(pose)[:, 2], [0, 0, 1], atol=1e-12)  # face up


def test_floor_poses_spread_over_the_floor():
    big = parse_board("charuco:10x7:0.24:0.18:DICT_4X4_50")
    poses, names = floor_poses(big, LO, HI, 5, seed=3)
    assert names == ["floor", "floor_1", "floor_2", "floor_3", "floor_4"] and sorted(names) == names
    np.testing.assert_allclose(np.concatenate(poses[0]), np.concatenate(floor_pose(big)))  # the origin's
    P = big.object_points()
    centres = []
    for pose in poses:
        X = P @ rotation(pose).T + pose[1]
        assert np.abs(X[:, 2]).max() < 1e-12  # on the floor, face up
        np.testing.assert_allclose(-rotation(pose)[:, 2], [0, 0, 1], atol=1e-12)
        centres.append(X.mean(axis=0))
    c = np.array(centres[1:])[:, :2]
    # around the volume's floor, 0.75 of its half extents out: the plane is fixed over metres
    np.testing.assert_allclose(np.linalg.norm((c - (LO + HI)[:2] / 2) / ((HI - LO)[:2] / 2), axis=1), 0.75)
    assert np.ptp(c[:, 0]) > 2.0 and np.ptp(c[:, 1]) > 1.5
    again, _ = floor_poses(big, LO, HI, 5, seed=3)
    other, _ = floor_poses(big, LO, HI, 5, seed=4)
    assert all(np.array_equal(a[1], b[1]) for a, b in zip(poses, again, strict=True))
    assert not np.allclose(poses[1][1], other[1][1])
    assert floor_poses(big, LO, HI, 1)[1] == ["floor"]
    with pytest.raises(ValueError):
        floor_poses(big, LO, HI, 0)


# ------------------------------------------------------------------------------------------------ images
def test_render_calibration_sets_same_files_as_one_set_at_a_time(tmp_path):
    """Both sets in one camera-major pass (each camera's ray map built once): the same bytes."""
    rig = ring_rig(n=2)
    big = parse_board("charuco:6x4:0.3:0.22:DICT_4X4_50")
    wave = board_wave_poses(LO, HI, 3, seed=1, spec=SPEC)
    fposes, fnames = floor_poses(big, LO, HI, 2, seed=1)
    jobs = [RenderJob(SPEC, wave, tmp_path / "both" / "images", 5),
            RenderJob(big, fposes, tmp_path / "both" / "floor", 6, fnames, 0.1)]
    calls = []
    both = render_calibration_sets(rig, jobs, progress=lambda d, t: calls.append((d, t)))
    assert calls[-1] == (2 * 5, 2 * 5)
    one = render_calibration_images(SPEC, rig, wave, tmp_path / "one" / "images", seed=5)
    two = render_calibration_images(big, rig, fposes, tmp_path / "one" / "floor", seed=6, names=fnames,
                                    min_visible=0.1)
    assert len(both[1]) > 0
    for got, want in zip(both, (one, two), strict=True):
        assert [(c, i) for c, i, _ in got] == [(c, i) for c, i, _ in want]
        for (_, _, p), (_, _, q) in zip(got, want, strict=True):
            assert p.read_bytes() == q.read_bytes()


def test_render_calibration_images(tmp_path):
    rig = ring_rig()
    poses = board_wave_poses(LO, HI, 6, seed=1, spec=SPEC) + [floor_pose(SPEC)]
    names = [f"{i:04d}" for i in range(6)] + ["floor"]
    calls = []
    out = render_calibration_images(SPEC, rig, poses, tmp_path / "a", seed=5, names=names,
                                    progress=lambda d, t: calls.append((d, t)))
    assert calls[-1] == (rig.n_cameras * len(poses), rig.n_cameras * len(poses))
    assert 0 < len(out) < rig.n_cameras * len(poses)  # views of the back of the board are skipped
    files = sorted(p.relative_to(tmp_path / "a").as_posix() for p in (tmp_path / "a").rglob("*.png"))
    assert files == sorted(f"{cam}/{names[i]}.png" for cam, i, _ in out)
    assert {cam for cam, i, _ in out if names[i] == "floor"} == set(rig.names)  # every camera sees the floor
    cam, i, path = out[0]
    img = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    assert img.shape == (360, 640) and img.dtype == np.uint8
    plain = render_board_view(SPEC, rig, rig.index(cam), poses[i], blur_sigma_px=0.75, rng=None)
    board = plain != BACKGROUND  # the same scene, with other blur, exposure and noise
    assert board.sum() > 500 and np.corrcoef(img[board], plain[board])[0, 1] > 0.95
    again = render_calibration_images(SPEC, rig, poses, tmp_path / "b", seed=5, names=names)
    other = render_calibration_images(SPEC, rig, poses, tmp_path / "c", seed=6, names=names)
    for (_, _, p), (_, _, q), (_, _, r) in zip(out, again, other, strict=True):
        assert p.read_bytes() == q.read_bytes()  # same seed: byte-identical PNG files
        assert p.read_bytes() != r.read_bytes()
    assert not list(tmp_path.rglob("*.part"))


# -------------------------------------------------------------------------------------------------- wand
def test_wand_wave_rigid_and_inside():
    w = wand_wave(LO, HI, 20.0, 120.0, seed=2)
    assert w.shape == (2400, 3, 3)
    s = np.asarray(DEFAULT_WAND_SPACING)
    d01, d12 = (np.linalg.norm(w[:, k + 1] - w[:, k], axis=1) for k in (0, 1))
    np.testing.assert_allclose(d01, s[1] - s[0], atol=1e-12)
    np.testing.assert_allclose(d12, s[2] - s[1], atol=1e-12)
    assert abs((s[1] - s[0]) - (s[2] - s[1])) > 0.05  # uneven: the ends differ
    cross = np.cross(w[:, 1] - w[:, 0], w[:, 2] - w[:, 0])
    assert np.abs(cross).max() < 1e-12  # collinear
    assert np.all(w >= LO) and np.all(w <= HI)
    coverage = np.ptp(w.reshape(-1, 3), axis=0) / (HI - LO)
    assert np.all(coverage > 0.85)  # through the whole volume
    octants = np.unique((w[:, 1] > (LO + HI) / 2) @ [1, 2, 4])
    assert len(octants) == 8
    speed = np.linalg.norm(np.diff(w[:, 1], axis=0), axis=1) * 120
    assert speed.max() < 5.0 and speed.mean() > 0.5  # smooth, moving
    direction = (w[:, 2] - w[:, 0]) / 0.5
    assert np.degrees(np.arccos(np.clip(direction @ direction[0], -1, 1))).max() > 120  # orientation changes
    assert np.array_equal(w, wand_wave(LO, HI, 20.0, 120.0, seed=2))
    with pytest.raises(ValueError, match="increasing"):
        wand_wave(LO, HI, spacing=(0.0, 0.3, 0.2))
    with pytest.raises(ValueError, match="larger than the wand"):
        wand_wave((0, 0, 0), (0.4, 3, 3))


def test_wand_detections():
    rig = ring_rig()
    w = wand_wave(LO, HI, 5.0, 60.0, seed=1)
    det = wand_detections(rig, w, noise_px=0.0, seed=0)
    assert len(det) > 0.9 * w.shape[0] * w.shape[1] * rig.n_cameras
    for c in range(rig.n_cameras):
        m = det.camera == c
        X = w[det.frame[m], det.marker[m]]
        uv, _ = cv2.projectPoints(X, rig.rvec[c], rig.tvec[c], rig.K[c], rig.dist[c])
        np.testing.assert_allclose(det.xy[m], uv.reshape(-1, 2), atol=1e-9)  # the full OpenCV model
    assert np.all(det.xy >= -0.5) and np.all(det.xy[:, 0] <= 639.5) and np.all(det.xy[:, 1] <= 359.5)
    order = np.lexsort((det.xy[:, 0], det.camera, det.frame))
    assert np.array_equal(order, np.arange(len(det)))
    noisy = wand_detections(rig, w, noise_px=0.2, seed=0)
    same = wand_detections(rig, w, noise_px=0.2, seed=0)
    assert np.array_equal(noisy.xy, same.xy)
    key = lambda d: d.frame * 100 + d.camera * 10 + d.marker  # noqa: E731
    common, i, j = np.intersect1d(key(det), key(noisy), return_indices=True)
    err = det.xy[i] - noisy.xy[j]
    assert 0.15 < err.std() < 0.25

    # a camera looking away sees nothing; a wand behind another camera is dropped, not mirrored
    away = look_at_pose((0, 0, 1), (0, 20, 1))
    rig2 = CameraRig(("out",), [(640, 360)], [rig.K[0]], [rig.dist[0]], [away[0]], [away[1]])
    behind = w + np.array([0.0, -30.0, 0.0])
    assert len(wand_detections(rig2, behind)) == 0

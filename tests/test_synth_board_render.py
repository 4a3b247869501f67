"""Board rendering: the camera model inverse, detection of the rendered board at its true projections."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
from camera_helpers import look_at_pose

from mocap.calibrate.boards import parse_board
from mocap.camera_model import distort
from mocap.cameras import CameraRig
from mocap.synth.board_render import (
    BACK,
    BACKGROUND,
    camera_rays,
    fov_radius,
    project_world,
    render_board_view,
    undistort_pixels,
    visible_corners,
)

W, H = 2048, 1088
DIST_NONE = (0.0, 0.0, 0.0, 0.0, 0.0)
DIST_BARREL = (-0.25, 0.05, 4e-4, -3e-4, 0.0)


def make_rig(dists, eye=(0.0, -1.0, 1.2), f=1400.0, size=(W, H)):
    poses = [look_at_pose(eye) for _ in dists]
    K = [[[f, 0, (size[0] - 1) / 2 + 7], [0, f * 1.001, (size[1] - 1) / 2 - 5], [0, 0, 1]]] * len(dists)
    return CameraRig(tuple(f"c{i}" for i in range(len(dists))), [size] * len(dists), K, dists,
                     [p[0] for p in poses], [p[1] for p in poses])


def upright_pose(spec, centre, tilt_deg=0.0, axis=(0, 0, 1), roll_deg=0.0):
    """Board standing upright facing -Y (its printed face toward a camera on -Y), tilted about a world
    axis, rolled about its normal, its centre at ``centre``."""
    R0 = np.column_stack([[1, 0, 0], [0, 0, -1], [0, 1, 0]]).astype(float)
    Rt = cv2.Rodrigues(np.asarray(axis, float) / np.linalg.norm(axis) * np.radians(tilt_deg))[0]
    Rr = cv2.Rodrigues(np.array([0, 0, 1.0]) * np.radians(roll_deg))[0]
    R = Rt @ R0 @ Rr
    t = np.asarray(centre, float) - R @ [spec.size[0] / 2, spec.size[1] / 2, 0]
    return cv2.Rodrigues(R)[0].ravel(), t


def true_corners(spec, rig, c, pose):
    R = cv2.Rodrigues(np.asarray(pose[0]))[0]
    Xw = spec.object_points() @ R.T + pose[1]
    uv, _ = cv2.projectPoints(Xw, rig.rvec[c], rig.tvec[c], rig.K[c], rig.dist[c])
    return uv.reshape(-1, 2)


def charuco_detector(spec):
    params = cv2.aruco.DetectorParameters()
    params.cornerRefinementMinAccuracy = 1e-3  # the default 0.1 px stops the refinement early
    params.cornerRefinementMaxIterations = 100
    return cv2.aruco.CharucoDetector(spec.cv_board(), cv2.aruco.CharucoParameters(), params)


@pytest.fixture(scope="module")
def rig():
    return make_rig([DIST_NONE, DIST_BARREL])


def test_undistort_inverts_opencv_projection():
    K = np.array([[1400.0, 0, 1030], [0, 1401.0, 538], [0, 0, 1]])
    dist = np.array(DIST_BARREL)
    xy = np.random.default_rng(0).uniform(-0.7, 0.7, (2000, 2))
    uv, _ = cv2.projectPoints(np.column_stack([xy, np.ones(len(xy))]), np.zeros(3), np.zeros(3), K, dist)
    back, ok = undistort_pixels(uv.reshape(-1, 2), K, dist)
    assert ok.all()
    assert np.abs(back - xy).max() * 1400 < 1e-6
    pixels = distort(dist, xy) @ K[:2, :2].T + K[:2, 2]
    np.testing.assert_allclose(pixels, uv.reshape(-1, 2), atol=1e-9)


def test_ray_map_is_exact(rig):
    rng = np.random.default_rng(1)
    for c in range(rig.n_cameras):
        rays = camera_rays(rig, c)
        assert rays.shape == (H, W, 2) and rays.dtype == np.float32
        px = np.column_stack([rng.integers(0, W, 3000), rng.integers(0, H, 3000)])
        r = rays[px[:, 1], px[:, 0]].astype(np.float64)
        uv, _ = cv2.projectPoints(np.column_stack([r, np.ones(len(r))]), np.zeros(3), np.zeros(3), rig.K[c],
                                  rig.dist[c])
        assert np.abs(uv.reshape(-1, 2) - px).max() < 1e-3  # px
        assert camera_rays(rig, c) is rays  # cached
        assert fov_radius(rig, c) > 0.75


def test_project_world_drops_points_behind_and_outside_the_field(rig):
    X = np.array([[0.0, 0.0, 1.0], [0.0, -2.0, 1.0], [50.0, 0.0, 1.0]])  # ahead, behind, far to the side
    uv, ok = project_world(rig, 1, X)
    assert ok.tolist() == [True, False, False]
    np.testing.assert_allclose(uv[0], cv2.projectPoints(X[:1], rig.rvec[1], rig.tvec[1], rig.K[1],
                                                        rig.dist[1])[0].ravel())


SPEC = parse_board("charuco:6x5:0.06:0.036:DICT_4X4_50")
POSES = {  # board about 1 m from the cameras: squares ~85 px
    "frontal": upright_pose(SPEC, (0.05, 0.0, 1.15), roll_deg=10),
    "tilt45": upright_pose(SPEC, (0.0, 0.0, 1.0), 45, (0, 0, 1), roll_deg=-5),
    "tilt40": upright_pose(SPEC, (-0.1, 0.0, 1.1), 40, (1, 0.5, 0), roll_deg=20),
}


@pytest.mark.parametrize("cam", [0, 1], ids=["pinhole", "k1=-0.25"])
@pytest.mark.parametrize("pose", list(POSES))
def test_detected_corners_at_true_projections(rig, cam, pose):
    board_pose = POSES[pose]
    img = render_board_view(SPEC, rig, cam, board_pose, blur_sigma_px=0.8, noise_std=2.0,
                            exposure=(1.1, -5.0), rng=np.random.default_rng(7))
    assert img.shape == (H, W) and img.dtype == np.uint8
    truth = true_corners(SPEC, rig, cam, board_pose)
    uv, ok = visible_corners(SPEC, rig, cam, board_pose)
    np.testing.assert_allclose(uv, truth, atol=1e-9)
    assert ok.all()
    corners, ids, _, _ = charuco_detector(SPEC).detectBoard(img)
    assert ids is not None and len(ids) == SPEC.n_corners
    err = np.linalg.norm(corners.reshape(-1, 2) - truth[ids.ravel()], axis=1)
    assert err.max() < 0.1, err.max()
    assert err.mean() < 0.05, err.mean()


def test_checkerboard_detected_in_object_point_order(rig):
    spec = parse_board("checkerboard:7x5:0.05")
    pose = upright_pose(spec, (0.0, 0.0, 1.1), 20, (1, 0, 0), roll_deg=3)
    img = render_board_view(spec, rig, 0, pose, blur_sigma_px=0.8, noise_std=1.5,
                            rng=np.random.default_rng(0))
    found, corners = cv2.findChessboardCorners(img, spec.corner_grid)
    assert found
    corners = cv2.cornerSubPix(img, corners, (11, 11), (-1, -1), (3, 100, 1e-4))  # squares ~70 px
    corners = corners.reshape(-1, 2)
    truth = true_corners(spec, rig, 0, pose)
    if np.linalg.norm(corners[0] - truth[0]) > np.linalg.norm(corners[-1] - truth[0]):
        corners = corners[::-1]  # OpenCV may start at either end
    assert np.linalg.norm(corners - truth, axis=1).max() < 0.1


def test_legacy_board_needs_the_legacy_pattern(rig):
    spec = parse_board("charuco:6x4:0.06:0.036:DICT_4X4_50:legacy")  # even rows: the patterns differ
    pose = upright_pose(spec, (0.0, 0.0, 1.1))
    img = render_board_view(spec, rig, 0, pose, rng=np.random.default_rng(0))
    corners, ids, _, _ = charuco_detector(spec).detectBoard(img)
    assert ids is not None and len(ids) == spec.n_corners
    truth = true_corners(spec, rig, 0, pose)[ids.ravel()]
    assert np.linalg.norm(corners.reshape(-1, 2) - truth, axis=1).max() < 0.1
    modern = parse_board("charuco:6x4:0.06:0.036:DICT_4X4_50")
    _, ids2, _, _ = charuco_detector(modern).detectBoard(img)
    assert ids2 is None or len(ids2) < spec.n_corners // 2


def test_back_of_board_and_behind_camera(rig):
    front = upright_pose(SPEC, (0.0, 0.0, 1.1))
    R = cv2.Rodrigues(front[0])[0] @ cv2.Rodrigues(np.array([0.0, np.pi, 0.0]))[0]  # turned round
    centre = R @ [SPEC.size[0] / 2, SPEC.size[1] / 2, 0]
    back = (cv2.Rodrigues(R)[0].ravel(), np.array([0.0, 0.0, 1.1]) - centre)
    img = render_board_view(SPEC, rig, 0, back, blur_sigma_px=0, rng=None)
    _, ok = visible_corners(SPEC, rig, 0, back)
    assert not ok.any()
    assert (img == BACK).sum() > 100_000  # the plain back of the sheet, no pattern
    assert img.min() == BACKGROUND and img.max() == BACK
    behind = upright_pose(SPEC, (0.0, -3.0, 1.1))
    assert render_board_view(SPEC, rig, 0, behind, rng=np.random.default_rng(0)) is None


def test_partly_outside_and_exposure(rig):
    pose = upright_pose(SPEC, (0.72, 0.0, 1.1))  # right half beyond the image's right edge
    uv, ok = visible_corners(SPEC, rig, 0, pose)
    assert 0 < ok.sum() < SPEC.n_corners
    assert np.all(uv[ok, 0] < W - 5) and np.all(uv[~ok, 0] > W - 6)
    dark = render_board_view(SPEC, rig, 0, pose, exposure=0.7, rng=None)
    bright = render_board_view(SPEC, rig, 0, pose, exposure=(1.2, 10.0), rng=None)
    assert bright.mean() > dark.mean() + 30


def test_deterministic(rig):
    pose = POSES["tilt45"]
    a = render_board_view(SPEC, rig, 1, pose, rng=np.random.default_rng(3))
    b = render_board_view(SPEC, rig, 1, pose, rng=np.random.default_rng(3))
    c = render_board_view(SPEC, rig, 1, pose, rng=np.random.default_rng(4))
    assert np.array_equal(a, b)
    assert not np.array_equal(a, c)
    noise = a.astype(float) - render_board_view(SPEC, rig, 1, pose, rng=None)
    assert 1.5 < noise[:100, :100].std() < 4.0  # read + shot noise on the background

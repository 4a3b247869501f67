"""Infrared-style frames: blob detection recovers the projected marker centres; PNG files per camera."""

from __future__ import annotations

import cv2
import numpy as np

from mocap.camera_model import points_in_camera, project_points
from mocap.synth.capture import blob_radii, simulate_capture
from mocap.synth.ir_images import render_ir_frames, render_ir_image, write_ir_frames
from mocap.synth.rig import make_rig

BACKGROUND = 12


def markers(n_frames=2, n=40, seed=0):
    """A cloud of markers moving slowly inside a 2 x 2 x 2 m volume."""
    rng = np.random.default_rng(seed)
    X0 = rng.uniform([-0.8, -0.8, 0.1], [0.8, 0.8, 1.9], (n, 3))
    return X0[None] + np.arange(n_frames)[:, None, None] * 0.01 * rng.normal(size=(1, n, 3))


def weighted_centroids(img, threshold=40):
    """Intensity-weighted (background-subtracted) centroids of the connected components above threshold."""
    n, lab, _, _ = cv2.connectedComponentsWithStats((img > threshold).astype(np.uint8), connectivity=8)
    dil = cv2.dilate(lab.astype(np.float32), np.ones((3, 3), np.uint8)).astype(np.int64)  # include the skirt
    lab = np.where(lab > 0, lab, np.where(img > BACKGROUND + 6, dil, 0))
    w = np.maximum(img.astype(np.float64) - BACKGROUND, 0) * (lab > 0)
    yy, xx = np.indices(img.shape)
    sw = np.bincount(lab.ravel(), w.ravel(), n)
    return np.column_stack([np.bincount(lab.ravel(), (w * xx).ravel(), n),
                            np.bincount(lab.ravel(), (w * yy).ravel(), n)])[1:] / sw[1:, None]


def isolated(uv, radius, size, gap=4.0):
    """Markers whose disc is at least ``gap`` px from every other disc and from the image border."""
    d = np.linalg.norm(uv[:, None] - uv[None], axis=-1) - radius[:, None] - radius[None]
    np.fill_diagonal(d, np.inf)
    r = radius[:, None]
    inside = np.all((uv > r + gap) & (uv < np.asarray(size) - 1 - r - gap), axis=1)
    return inside & (d.min(1) > gap)


def test_blob_centroids_recover_projected_centres():
    X = markers(1)
    rig = make_rig([-1, -1, 0], [1, 1, 2], n_cameras=3, seed=7)
    frames = render_ir_frames(rig, X, seed=1)
    assert frames.shape == (1, 3, 1088, 2048) and frames.dtype == np.uint8
    uv = project_points(rig, X[0])  # (M, C, 2)
    depth = points_in_camera(rig, X[0])  # (C, M)
    params = cv2.SimpleBlobDetector_Params()
    params.filterByColor, params.blobColor = True, 255
    params.filterByCircularity = params.filterByConvexity = params.filterByInertia = False
    params.minArea, params.minThreshold, params.maxThreshold, params.thresholdStep = 2, 30, 200, 10
    params.minDistBetweenBlobs = 1
    detector = cv2.SimpleBlobDetector_create(params)
    worst_cc, worst_sbd, n_checked = 0.0, 0.0, 0
    for c in range(3):
        img = frames[0, c]
        assert np.median(img) < 20 and img.max() > 150  # dark background, bright markers
        r = blob_radii(depth[c], rig.K[c, 0, 0])
        ok = isolated(uv[:, c], r, rig.sizes[c])
        truth = uv[ok, c]
        cc = weighted_centroids(img)
        d = np.linalg.norm(cc[:, None] - truth[None], axis=-1).min(0)
        worst_cc = max(worst_cc, d.max())
        kp = np.array([k.pt for k in detector.detect(img)])
        d2 = np.linalg.norm(kp[:, None] - truth[None], axis=-1).min(0)
        worst_sbd = max(worst_sbd, d2.max())
        n_checked += ok.sum()
    assert n_checked > 60
    print(f"\nisolated markers: {n_checked}, worst centroid error: connected components {worst_cc:.3f} px, "
          f"SimpleBlobDetector {worst_sbd:.3f} px")
    assert worst_cc < 0.3 and worst_sbd < 0.3, (worst_cc, worst_sbd)


def test_disc_size_grows_when_near_and_overlaps_add():
    img = render_ir_image((64, 32), [[15.0, 15.0], [45.3, 15.7]], [1.5, 4.0], rng=None)
    assert (img[:, 30:] > 100).sum() > 3 * (img[:, :30] > 100).sum()
    assert render_ir_image((64, 32), np.zeros((0, 2)), np.zeros(0)).max() == BACKGROUND
    rng = np.random.default_rng(0)
    noisy = render_ir_image((64, 32), np.zeros((0, 2)), np.zeros(0), rng=rng)
    assert 0.5 < noisy.std() < 3


def test_visible_mask_hides_markers_and_writer(tmp_path):
    X = markers(2, n=10)
    rig = make_rig([-1, -1, 0], [1, 1, 2], n_cameras=2, resolution=(640, 360), seed=3)
    _, info = simulate_capture(rig, X, seed=0)
    vis = info["visible_mask"].copy()
    vis[:, 0, :] = False  # hide marker 0
    frames = render_ir_frames(rig, X, vis, seed=5)
    full = render_ir_frames(rig, X, seed=5)
    u, v = np.rint(project_points(rig, X[0, 0])).astype(int)[0]
    assert full[0, 0, v, u] > 100 and frames[0, 0, v, u] < 60
    paths = write_ir_frames(tmp_path / "ir", rig, X, vis, first_frame=120, seed=5)
    names = [p.relative_to(tmp_path / "ir").as_posix() for p in paths]
    assert names == ["cam01/frame_000120.png", "cam02/frame_000120.png",
                     "cam01/frame_000121.png", "cam02/frame_000121.png"]
    back = cv2.imread(str(paths[3]), cv2.IMREAD_UNCHANGED)
    np.testing.assert_array_equal(back, frames[1, 1])
    first = [p.read_bytes() for p in paths]
    write_ir_frames(tmp_path / "ir", rig, X, vis, first_frame=120, seed=5)
    assert [p.read_bytes() for p in paths] == first

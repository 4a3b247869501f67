"""Blob detection on infrared-style frames: sub-pixel centroids against the projected marker centres."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from mocap.errors import MocapError
from mocap.reconstruct.blobs import detect_blobs, read_image_frames
from mocap.synth.capture import marker_visibility
from mocap.synth.ir_images import render_ir_frames, render_ir_image, write_ir_frames
from mocap.synth.rig import make_rig


@pytest.fixture(scope="module")
def scene():
    rng = np.random.default_rng(1)
    X = rng.uniform([-1, -1, 0], [1, 1, 2], (3, 30, 3))
    rig = make_rig([-1, -1, 0], [1, 1, 2], 3, resolution=(640, 480), seed=2)
    return rig, X


def test_isolated_blobs_sub_pixel(scene):
    rig, X = scene
    imgs = render_ir_frames(rig, X, seed=0)
    vis = marker_visibility(rig, X)
    errs, n_iso = [], 0
    for f in range(X.shape[0]):
        for c in range(rig.n_cameras):
            uv = vis["uv"][f, vis["visible"][f, :, c], c]
            b = detect_blobs(imgs[f, c])
            assert (np.diff(b[:, 1]) >= 0).all()  # raster order
            near = np.linalg.norm(uv[:, None] - uv[None], axis=2) + 1e9 * np.eye(len(uv))
            border = (uv > 4).all(1) & (uv < rig.sizes[c] - 5).all(1)
            iso = (near.min(1) > 10) & border
            n_iso += iso.sum()
            errs.extend(np.linalg.norm(uv[iso, None] - b[None], axis=2).min(1))
    assert n_iso > 100
    assert max(errs) < 0.15 and np.mean(errs) < 0.05


def test_threshold_and_sizes():
    img = render_ir_image((200, 100), [[50.3, 40.7], [150.0, 60.0]], [3.0, 1.5], rng=np.random.default_rng(0))
    b = detect_blobs(img)
    np.testing.assert_allclose(b, [[50.3, 40.7], [150.0, 60.0]], atol=0.1)
    assert len(detect_blobs(img, max_area=20)) == 1  # the big disc is too big
    assert len(detect_blobs(np.full((50, 50), 12, np.uint8))) == 0


def test_read_image_frames(scene, tmp_path):
    rig, X = scene
    write_ir_frames(tmp_path / "img", rig, X, first_frame=100, seed=0)
    det = read_image_frames(tmp_path / "img", rig.names)
    assert det.n_frames == 3 and det.camera_names == rig.names
    vis = marker_visibility(rig, X)
    assert abs(len(det) - vis["visible"].sum()) <= 0.1 * vis["visible"].sum()  # touching discs merge
    (tmp_path / "img" / "cam99").mkdir()
    cv2.imwrite(str(tmp_path / "img" / "cam99" / "frame_000100.png"), np.zeros((4, 4), np.uint8))
    with pytest.raises(MocapError, match="cam99"):
        read_image_frames(tmp_path / "img", rig.names)
    (tmp_path / "empty").mkdir()
    with pytest.raises(MocapError, match="no frames"):
        read_image_frames(tmp_path / "empty", rig.names)


def test_points_from_images(tmp_path):
    from mocap.reconstruct import reconstruct_points
    from mocap.synth.capture import simulate_capture

    rng = np.random.default_rng(5)
    rig = make_rig([-1, -1, 0], [1, 1, 2], 5, resolution=(800, 600), seed=4)
    X = rng.uniform([-0.8, -0.8, 0.2], [0.8, 0.8, 1.8], (2, 15, 3))
    _, info = simulate_capture(rig, X, noise_px=0.0, ghost_rate=0.0, dropout=0.0)
    write_ir_frames(tmp_path, rig, X, info["visible_mask"], seed=1)
    pr = reconstruct_points(read_image_frames(tmp_path, rig.names), rig)
    d = np.linalg.norm(X[pr.points.frame] - pr.points.xyz[:, None], axis=2).min(axis=1)
    assert len(d) >= 0.9 * X.shape[0] * X.shape[1]
    assert np.median(d) < 3e-4 and np.all(d < 0.01)  # (touching discs merge into biased blobs)

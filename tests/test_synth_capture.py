"""simulate_capture: visibility, occlusion by body capsules, merging, dropouts, noise, ghosts; speed."""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np
import pytest

from mocap.camera_model import project_points
from mocap.cameras import CameraRig
from mocap.io.bvh import read_bvh
from mocap.io.detections import format_detections_csv
from mocap.kinematics import end_site_positions
from mocap.rotations import quat_apply
from mocap.skeleton import Skeleton
from mocap.synth.capture import blob_radii, body_capsules, capsule_radius, occluded, simulate_capture
from mocap.synth.rig import make_rig

WALK = Path(__file__).resolve().parents[1] / "sample_data" / "walk.bvh"


def walk_markers(n_frames=1200, n_markers=40, seed=0):
    """(markers (F, M, 3), capsules): markers on the capsules' surfaces (7 mm out: a 14 mm ball on the
    skin), rigid with each bone, over the sample walk repeated to ``n_frames``."""
    m = read_bvh(WALK)
    sk = m.skeleton
    wr, wp = m.forward_kinematics()
    idx = np.arange(n_frames) % m.n_frames
    wr, wp = wr[idx], wp[idx]
    caps = body_capsules(sk, wp, end_site_positions(sk, wr, wp))
    a, b, rad = caps
    par = sk.parents
    owners = np.concatenate([par[par >= 0], sk.end_parents])
    off = np.concatenate([sk.offsets[par >= 0], sk.end_offsets])
    keep = np.linalg.norm(off, axis=1) >= 1e-3
    owners, off = owners[keep], off[keep]
    rng = np.random.default_rng(seed)
    seg = np.arange(n_markers) % len(owners)
    d = off[seg] / np.linalg.norm(off[seg], axis=1, keepdims=True)
    u = np.cross(d, rng.normal(size=(n_markers, 3)))
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    t = rng.uniform(0.2, 0.8, n_markers)
    X = (a[:, seg] + t[:, None] * (b[:, seg] - a[:, seg])
         + (rad[seg] + 0.007)[:, None] * quat_apply(wr[:, owners[seg]], u))
    return X, caps


@pytest.fixture(scope="module")
def walk_capture():
    X, caps = walk_markers()
    lo, hi = X.reshape(-1, 3).min(0), X.reshape(-1, 3).max(0)
    rig = make_rig(lo, hi, 8, seed=2)
    t0 = time.perf_counter()
    det, info = simulate_capture(rig, X, caps, noise_px=0.3, dropout=0.05, ghost_rate=0.5, labelled=True,
                                 seed=11)
    elapsed = time.perf_counter() - t0
    return rig, X, caps, det, info, elapsed


def one_camera_rig(center=(0.0, -5.0, 1.0), target=(0.0, 0.0, 1.0), size=(2048, 1088), f=1500.0):
    from mocap.synth.rig import look_at

    rv = look_at(np.array([center]), np.array([target]))
    from mocap.rotations import quat_apply as qa
    from mocap.rotations import quat_from_rotvec

    t = -qa(quat_from_rotvec(rv), np.array([center]))
    K = np.array([[[f, 0, (size[0] - 1) / 2], [0, f, (size[1] - 1) / 2], [0, 0, 1]]])
    return CameraRig(("cam01",), [size], K, np.zeros((1, 5)), rv, t)


# ------------------------------------------------------------------------------------------- capsules


def test_body_capsules_of_the_walk():
    m = read_bvh(WALK)
    sk = m.skeleton
    wr, wp = m.forward_kinematics()
    a, b, rad = body_capsules(sk, wp[:5])
    n_bones = int((sk.parents >= 0).sum())
    assert a.shape == b.shape == (5, n_bones, 3) and rad.shape == (n_bones,)
    a2, b2, rad2 = body_capsules(sk, wp[:5], end_site_positions(sk, wr[:5], wp[:5]))
    assert rad2.shape == (n_bones + len(sk.end_parents),)
    # bone (parent -> child) radius from the parent's name
    by_child = dict(zip([sk.names[j] for j in np.flatnonzero(sk.parents >= 0)], rad, strict=True))
    assert by_child["LeftLeg"] == 0.07  # LeftUpLeg -> LeftLeg: thigh
    assert by_child["LeftFoot"] == 0.05  # shin
    assert by_child["LeftForeArm"] == 0.045  # upper arm
    assert by_child["LeftHand"] == 0.035  # forearm
    assert by_child["Jaw"] == 0.10 and by_child["Spine"] == 0.14 and by_child["Chest"] == 0.13
    assert capsule_radius("mixamorig:LeftUpLeg", 0.4) == 0.07
    assert capsule_radius("Prop", 0.1) == 0.025 and capsule_radius("Prop", 1.0) == 0.08


def test_zero_length_bones_are_skipped():
    sk = Skeleton(("root", "a", "b"), [-1, 0, 1], [[0, 0, 1], [0, 0, 0], [0, 0.3, 0]], [(), (), ()])
    wp = np.array([[[0, 0, 1], [0, 0, 1], [0, 0.3, 1]]], float)
    a, b, rad = body_capsules(sk, wp)
    assert a.shape == (1, 1, 3)
    np.testing.assert_array_equal(b[0, 0], [0, 0.3, 1])


def test_occlusion_hand_made():
    cam = np.array([[0.0, -5.0, 1.0]])
    marker = np.array([[[0.0, 1.0, 1.0]]])
    cap = lambda a, b, r: (np.array([[a]], float), np.array([[b]], float), np.array([r]))  # noqa: E731
    assert occluded(cam, marker, cap([-0.5, 0, 1], [0.5, 0, 1], 0.1))[0, 0, 0]  # in between: hidden
    assert not occluded(cam, marker, cap([0.5, 0, 1], [1.5, 0, 1], 0.1))[0, 0, 0]  # moved aside: visible
    assert not occluded(cam, marker, cap([-0.5, 2, 1], [0.5, 2, 1], 0.1))[0, 0, 0]  # behind the marker
    assert occluded(cam, marker, cap([0, 0, 0], [0, 0, 2], 0.05))[0, 0, 0]  # vertical, crossing the ray
    # a marker on the skin of a capsule: seen from its side, hidden from the other
    skin = np.array([[[0.0, -0.107, 1.0]]])  # 7 mm outside a 10 cm capsule, facing the camera
    torso = cap([0, 0, 0.5], [0, 0, 1.5], 0.1)
    assert not occluded(cam, skin, torso)[0, 0, 0]
    assert occluded(np.array([[0.0, 5.0, 1.0]]), skin, torso)[0, 0, 0]
    # a marker inside a too-fat capsule is still seen from its side (the capsule shrinks for it)
    fat = cap([0, 0, 0.5], [0, 0, 1.5], 0.12)
    assert not occluded(cam, skin, fat)[0, 0, 0] and occluded(np.array([[0.0, 5.0, 1.0]]), skin, fat)[0, 0, 0]
    # NaN markers are never hidden; chunking does not matter
    nan = np.full((1, 1, 3), np.nan)
    assert not occluded(cam, nan, torso)[0, 0, 0]


def test_occlusion_chunking_invariant(walk_capture):
    rig, X, caps, *_ = walk_capture
    sl = slice(0, 50)
    a = occluded(rig.centers, X[sl], tuple(c[sl] if c.ndim == 3 else c for c in caps))
    b = occluded(rig.centers, X[sl], tuple(c[sl] if c.ndim == 3 else c for c in caps), chunk_frames=7)
    np.testing.assert_array_equal(a, b)
    assert 0.2 < a.mean() < 0.7  # a body hides a good part of its markers from each camera


# ------------------------------------------------------------------------------------------- capture


def test_perfect_capture_is_the_projection():
    rig = make_rig([-1, -1, 0], [1, 1, 2], 4, seed=1)
    rng = np.random.default_rng(0)
    X = rng.uniform([-1, -1, 0], [1, 1, 2], (30, 6, 3))
    X[:, 1:] = X[:, :1] + np.arange(1, 6)[None, :, None] * 0.15 * np.array([1, 0.5, 0.3])  # well apart
    det, info = simulate_capture(rig, X, noise_px=0, dropout=0, ghost_rate=0, labelled=True)
    uv = project_points(rig, X)
    n_merged_blobs = int(np.sum(info["n_merged"] > 1))
    assert info["visible"] == 30 * 6 * 4
    assert info["detections"] == len(det) == info["blobs"]
    assert info["blobs"] == info["visible"] - info["merged"] + n_merged_blobs
    m = info["marker"]
    assert np.all(det.label == m) and det.label_names == tuple(f"M{i:02d}" for i in range(6))
    single = info["n_merged"] == 1
    np.testing.assert_array_equal(det.xy[single], uv[det.frame, m, det.camera][single])
    unl, _ = simulate_capture(rig, X, noise_px=0, dropout=0, ghost_rate=0)
    assert not unl.labelled and unl.label_names == ()
    np.testing.assert_array_equal(unl.xy, det.xy)
    # raster order within a frame and camera
    same = (np.diff(det.frame) == 0) & (np.diff(det.camera) == 0)
    assert np.all(np.diff(det.xy[:, 1])[same] >= 0)


def test_missing_markers():
    rig = one_camera_rig()
    X = np.array([[[0, 0, 1.0],  # seen
                   [0, -6, 1.0],  # behind the camera
                   [10, 0, 1.0],  # outside the image
                   [np.nan, np.nan, np.nan],  # absent
                   [0.5, 0, 1.2]]])  # seen
    det, info = simulate_capture(rig, X, noise_px=0, dropout=0, ghost_rate=0, labelled=True)
    np.testing.assert_array_equal(np.sort(det.label), [0, 4])
    assert (info["present"], info["behind"], info["outside"], info["visible"]) == (4, 1, 1, 2)
    np.testing.assert_array_equal(info["visible_mask"][0, :, 0], [1, 0, 0, 0, 1])


def test_merging_touching_blobs():
    rig = one_camera_rig()
    f = rig.K[0, 0, 0]
    r_near, r_far = blob_radii(4.0, f), blob_radii(5.0, f)  # ~2.6 px, 2.1 px
    # two markers 4 mm apart across the view at different depths: discs overlap
    X = np.array([[[0.0, -1.0, 1.0], [0.004, 0.0, 1.0], [0.3, 0.0, 1.0]]])
    det, info = simulate_capture(rig, X, noise_px=0, dropout=0, ghost_rate=0, labelled=True)
    uv = project_points(rig, X)[0, :, 0]
    assert np.linalg.norm(uv[0] - uv[1]) < r_near + r_far
    assert len(det) == 2 and info["merged"] == 2 and info["blobs"] == 2
    k = np.flatnonzero(info["n_merged"] == 2)[0]
    w = np.array([r_near**2, r_far**2])
    np.testing.assert_allclose(det.xy[k], (w[0] * uv[0] + w[1] * uv[1]) / w.sum(), atol=1e-9)
    assert det.label[k] == 0  # the bigger (nearer) marker's label
    # a fixed blob radius: 0.5 px keeps them (1.2 px apart) apart
    det2, info2 = simulate_capture(rig, X, noise_px=0, dropout=0, ghost_rate=0, blob_radius_px=0.5)
    assert len(det2) == 3 and info2["merged"] == 0
    # chains merge transitively
    chain = np.array([[[0.0, 0, 1.0], [0.006, 0, 1.0], [0.012, 0, 1.0], [0.5, 0, 1.0]]])
    det3, info3 = simulate_capture(rig, chain, noise_px=0, dropout=0, ghost_rate=0)
    assert len(det3) == 2 and info3["merged"] == 3


def test_defect_rates_match_parameters(walk_capture):
    rig, X, caps, det, info, _ = walk_capture
    F, C = X.shape[0], rig.n_cameras
    # ghosts: Poisson(0.5) per camera and frame
    assert abs(info["ghosts"] - 0.5 * F * C) < 5 * np.sqrt(0.5 * F * C)
    assert np.sum(info["marker"] == -1) == info["ghosts"]
    # dropouts: 5% of blobs
    p = info["dropped"] / info["blobs"]
    assert abs(p - 0.05) < 5 * np.sqrt(0.05 * 0.95 / info["blobs"])
    # noise: 0.3 px per axis on single-marker blobs
    single = info["n_merged"] == 1
    m = info["marker"][single]
    truth = project_points(rig, X[det.frame[single], m])[np.arange(m.size), det.camera[single]]
    res = det.xy[single] - truth
    assert np.all(np.abs(res.std(0) / 0.3 - 1) < 0.02) and np.all(np.abs(res.mean(0)) < 0.01)
    # merged blobs: counted, and their members really touch
    assert info["merged"] > 0 and np.all(info["n_merged"][info["marker"] >= 0] >= 1)
    # bookkeeping
    assert info["present"] == info["behind"] + info["outside"] + info["occluded"] + info["visible"]
    assert len(det) == info["blobs"] - info["dropped"] - info["noise_outside"] + info["ghosts"]
    # every detection inside the image
    size = rig.sizes[det.camera] - 1
    assert np.all((det.xy >= 0) & (det.xy <= size))
    # a marker is seen by some cameras and hidden from others
    vis = info["visible_mask"]
    assert 0.3 < vis.mean() < 0.8


def test_merges_agree_with_brute_force(walk_capture):
    rig, X, caps, *_ = walk_capture
    sl = slice(100, 140)
    det, info = simulate_capture(rig, X[sl], tuple(c[sl] if c.ndim == 3 else c for c in caps), noise_px=0,
                                 dropout=0, ghost_rate=0, labelled=True, chunk_frames=9)
    uv = project_points(rig, X[sl])
    vis = info["visible_mask"]
    from mocap.camera_model import points_in_camera

    depth = points_in_camera(rig, X[sl]).transpose(1, 2, 0)
    r = blob_radii(depth, rig.K[:, 0, 0])
    isolated = 0
    for f, c in [(0, 0), (5, 3), (17, 7), (39, 2)]:
        idx = np.flatnonzero(vis[f, :, c])
        p = uv[f, idx, c]
        d = np.linalg.norm(p[:, None] - p[None], axis=-1)
        touch = (d < r[f, idx, c][:, None] + r[f, idx, c][None]) & ~np.eye(idx.size, dtype=bool)
        alone = idx[~touch.any(1)]
        rows = (det.frame == f) & (det.camera == c)
        singles = set(det.label[rows & (info["n_merged"] == 1)].tolist())
        assert singles == set(alone.tolist())
        isolated += alone.size
    assert isolated > 20


def test_deterministic_and_chunking_invariant(walk_capture):
    rig, X, caps, *_ = walk_capture
    sl = slice(0, 100)
    caps = tuple(c[sl] if c.ndim == 3 else c for c in caps)
    a, _ = simulate_capture(rig, X[sl], caps, seed=3)
    b, _ = simulate_capture(rig, X[sl], caps, seed=3, chunk_frames=13)
    c, _ = simulate_capture(rig, X[sl], caps, seed=4)
    assert format_detections_csv(a) == format_detections_csv(b)
    assert format_detections_csv(a) != format_detections_csv(c)


def test_bad_arguments():
    rig = one_camera_rig()
    with pytest.raises(ValueError, match="shape"):
        simulate_capture(rig, np.zeros((3, 3)))
    with pytest.raises(ValueError, match="dropout"):
        simulate_capture(rig, np.zeros((1, 1, 3)), dropout=2)
    with pytest.raises(ValueError, match="marker names"):
        simulate_capture(rig, np.zeros((1, 2, 3)), marker_names=["a"])


def test_speed_10s_120hz_8cams_40markers(walk_capture):
    rig, X, *_, det, info, elapsed = walk_capture
    assert X.shape == (1200, 40, 3) and rig.n_cameras == 8
    print(f"\nsimulate_capture 1200 frames x 40 markers x 8 cameras: {elapsed:.2f} s, {len(det)} detections")
    assert elapsed < 8.0

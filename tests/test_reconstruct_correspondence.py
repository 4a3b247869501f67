"""Correspondence of unlabelled blobs: the sorted epipolar join against brute force, and the points of a
synthetic walk (8 cameras, 0.2 px noise, occlusion, merging, dropouts and ghosts) against the truth."""

from __future__ import annotations

import numpy as np
import pytest

from mocap.kinematics import end_site_positions
from mocap.reconstruct.correspondence import _relative, correspond, epipolar_pairs
from mocap.reconstruct.triangulation import undistort_detections
from mocap.synth.capture import body_capsules, simulate_capture
from mocap.synth.markers import marker_positions
from mocap.synth.motions import make_motion
from mocap.synth.rig import make_rig
from mocap.synth.subject import load_markerset


def walk_capture(duration=1.0, cameras=8, seed=0, **kw):
    motion = make_motion("walk", duration=duration)
    X = marker_positions(motion, load_markerset())
    wq, wp = motion.forward_kinematics()
    ends = end_site_positions(motion.skeleton, wq, wp)
    pts = np.concatenate([X.reshape(-1, 3), wp.reshape(-1, 3)])
    vmin, vmax = pts.min(0), pts.max(0)
    vmin[2] = min(vmin[2], 0.0)
    rig = make_rig(vmin, vmax, cameras, seed=seed)
    det, info = simulate_capture(rig, X, body_capsules(motion.skeleton, wp, ends), seed=seed, **kw)
    return rig, X, det, info


def evaluate(r, X, det, info, tol=0.01):
    """(recall of marker-frames seen by >= 3 and >= 2 cameras, ghost fraction, RMS error m)."""
    F, M = X.shape[:2]
    mk = info["marker"]
    real = mk >= 0
    pairs = np.unique(np.column_stack([det.frame[real] * M + mk[real], det.camera[real]]), axis=0)
    ncam = np.bincount(pairs[:, 0], minlength=F * M)
    d = np.linalg.norm(X[r.frame] - r.xyz[:, None], axis=2)
    near = np.nanargmin(d, axis=1)
    dn = d[np.arange(near.size), near]
    good = dn < tol
    rec = np.zeros(F * M, bool)
    rec[r.frame[good] * M + near[good]] = True
    return (rec[ncam >= 3].mean(), rec[ncam >= 2].mean(), float((~good).mean()),
            float(np.sqrt(np.mean(dn[good] ** 2))))


@pytest.fixture(scope="module")
def walk():
    return walk_capture(1.0)


def brute_pairs(rig, i, j, fa, xa, fb, xb, tol):
    _, _, E = _relative(rig, i, j)
    fi, fj = (0.5 * (rig.K[c, 0, 0] + rig.K[c, 1, 1]) for c in (i, j))
    ha = np.column_stack([xa, np.ones(len(xa))])
    hb = np.column_stack([xb, np.ones(len(xb))])
    la = ha @ E.T  # (A, 3) lines in j
    lb = hb @ E  # (B, 3) lines in i
    dj = np.abs(hb @ la.T).T / np.hypot(la[:, 0], la[:, 1])[:, None] * fj  # (A, B)
    di = np.abs(ha @ lb.T) / np.hypot(lb[:, 0], lb[:, 1])[None] * fi
    ok = (dj < tol) & (di < tol) & (fa[:, None] == fb[None])
    return set(zip(*np.nonzero(ok), strict=True))


def test_epipolar_join_equals_brute_force():
    rng = np.random.default_rng(0)
    rig = make_rig([-1, -1, 0], [1, 1, 2], 6, seed=1)
    F = 30
    X = rng.uniform([-1, -1, 0], [1, 1, 2], (F, 25, 3))
    det, _ = simulate_capture(rig, X, noise_px=0.3, ghost_rate=3.0, dropout=0.05, seed=2)
    xn = undistort_detections(rig, det.camera, det.xy)
    for i, j in [(0, 1), (0, 3), (2, 5), (1, 4)]:  # opposite cameras too: epipoles inside the image
        A, B = np.flatnonzero(det.camera == i), np.flatnonzero(det.camera == j)
        ia, ib = epipolar_pairs(rig, i, j, det.frame[A], xn[A], det.frame[B], xn[B], 3.0)
        got = set(zip(ia.tolist(), ib.tolist(), strict=True))
        assert len(got) == ia.size  # no pair twice
        assert got == brute_pairs(rig, i, j, det.frame[A], xn[A], det.frame[B], xn[B], 3.0)


def test_walk_points_against_truth(walk):
    rig, X, det, info = walk
    xn = undistort_detections(rig, det.camera, det.xy)
    r = correspond(rig, det.frame, det.camera, det.xy, xn, X.shape[0])
    rec3, rec2, ghosts, rms = evaluate(r, X, det, info)
    assert rec3 >= 0.995 and rec2 >= 0.99
    assert ghosts < 0.001
    assert rms < 1e-3  # noise-limited: ~0.7 mm at 0.2 px (the Cramer-Rao bound of these views)
    assert r.stats["conflicts"] > 0  # the splitting of joined components was exercised
    # each detection in at most one point, and views agree with the assignment
    V = r.views
    used = V[V >= 0]
    assert np.unique(used).size == used.size
    pr, pc = np.nonzero(V >= 0)
    np.testing.assert_array_equal(r.assignment[V[pr, pc]], pr)
    assert (det.camera[V[pr, pc]] == pc).all() and (det.frame[V[pr, pc]] == r.frame[pr]).all()
    two = r.n_cameras == 2  # 2-camera points only where they bridge a one-frame hole of a 3-camera point
    assert (r.n_cameras[~two] >= 3).all() and two.sum() == r.stats["two_camera_points"] < 0.01 * two.size
    assert (np.diff(r.frame) >= 0).all()
    assert (r.residual <= 1.5).all()
    # ghost detections are not used
    assert (r.assignment[info["marker"] < 0] < 0).mean() > 0.99


def test_noise_free_points_are_exact(walk):
    rig, X, _, _ = walk
    det, info = simulate_capture(rig, X[:20], noise_px=0.0, ghost_rate=0.0, dropout=0.0, seed=1)
    xn = undistort_detections(rig, det.camera, det.xy)
    r = correspond(rig, det.frame, det.camera, det.xy, xn, 20)
    merged = np.zeros(len(r.frame), bool)
    for c in range(rig.n_cameras):
        v = r.views[:, c]
        merged[v >= 0] |= info["n_merged"][v[v >= 0]] > 1
    d = np.linalg.norm(X[r.frame] - r.xyz[:, None], axis=2).min(axis=1)
    assert np.all(d[~merged] < 1e-9)


def test_two_camera_points_only_with_min_cameras_2(walk):
    rig, X, _, _ = walk
    det, _ = simulate_capture(rig, X[:10, :5], noise_px=0.1, ghost_rate=0.0, dropout=0.0, seed=3)
    two = det.select(det.camera < 2)
    xn = undistort_detections(rig, two.camera, two.xy)
    r3 = correspond(rig, two.frame, two.camera, two.xy, xn, 10)
    assert len(r3.frame) == 0
    r2 = correspond(rig, two.frame, two.camera, two.xy, xn, 10, min_cameras=2)
    assert len(r2.frame) >= 40 and r2.stats["two_camera_points"] == len(r2.frame)
    d = np.linalg.norm(X[r2.frame, :5] - r2.xyz[:, None], axis=2).min(axis=1)
    assert np.all(d < 0.005)


def test_ghosts_alone_make_no_points(walk):
    rig = walk[0]
    det, _ = simulate_capture(rig, np.full((50, 1, 3), np.nan), ghost_rate=20.0, seed=4)
    xn = undistort_detections(rig, det.camera, det.xy)
    r = correspond(rig, det.frame, det.camera, det.xy, xn, 50)
    # 8000 random blobs: a chance triple agreement within 2 px is rare, and never more than a handful
    assert len(r.frame) <= 0.001 * len(det)
    empty = correspond(rig, det.frame[:0], det.camera[:0], det.xy[:0], xn[:0], 0)
    assert len(empty.frame) == 0 and empty.views.shape == (0, rig.n_cameras)


def test_blocks_of_frames_give_the_same_points(walk):
    rig, X, det, info = walk
    xn = undistort_detections(rig, det.camera, det.xy)
    whole = correspond(rig, det.frame, det.camera, det.xy, xn, X.shape[0], chunk=10 ** 9)
    blocks = correspond(rig, det.frame, det.camera, det.xy, xn, X.shape[0], chunk=3000)
    assert abs(len(blocks.frame) - len(whole.frame)) <= 0.001 * len(whole.frame)
    a = {tuple(v) for v in whole.views.tolist()}
    b = {tuple(v) for v in blocks.views.tolist()}
    assert len(a & b) >= 0.998 * len(a)
    assert (np.diff(blocks.frame) >= 0).all()
    pr, pc = np.nonzero(blocks.views >= 0)
    np.testing.assert_array_equal(blocks.assignment[blocks.views[pr, pc]], pr)


def test_two_camera_points_bridge_holes(walk):
    rig, X, det, info = walk
    xn = undistort_detections(rig, det.camera, det.xy)
    r = correspond(rig, det.frame, det.camera, det.xy, xn, X.shape[0])
    off = correspond(rig, det.frame, det.camera, det.xy, xn, X.shape[0], two_camera_gate=0.0)
    assert (off.n_cameras >= 3).all() and "two_camera_points" not in off.stats
    two = r.n_cameras == 2
    assert two.any()
    d = np.linalg.norm(X[r.frame[two]] - r.xyz[two][:, None], axis=2).min(axis=1)
    assert np.all(d < 0.01)  # each one a real marker
    assert evaluate(r, X, det, info)[1] > evaluate(off, X, det, info)[1]


def jumping_capture(duration, seed=0):
    motion = make_motion("jumping-jacks", duration=duration)
    X = marker_positions(motion, load_markerset())
    wq, wp = motion.forward_kinematics()
    ends = end_site_positions(motion.skeleton, wq, wp)
    pts = np.concatenate([X.reshape(-1, 3), wp.reshape(-1, 3)])
    vmin, vmax = pts.min(0), pts.max(0)
    vmin[2] = min(vmin[2], 0.0)
    rig = make_rig(vmin, vmax, 8, seed=seed)
    det, info = simulate_capture(rig, X, body_capsules(motion.skeleton, wp, ends), seed=seed)
    return rig, X, det, info


@pytest.mark.slow
@pytest.mark.parametrize("motion", ["walk", "jumping-jacks"])
def test_bars_on_longer_takes(motion):
    rig, X, det, info = walk_capture(10.0) if motion == "walk" else jumping_capture(8.0)
    xn = undistort_detections(rig, det.camera, det.xy)
    r = correspond(rig, det.frame, det.camera, det.xy, xn, X.shape[0])
    rec3, rec2, ghosts, rms = evaluate(r, X, det, info)
    assert rec2 >= 0.995 and rec3 >= 0.997
    assert ghosts < 0.001
    assert rms < 1.2e-3  # the noise's Cramer-Rao level (0.9 mm on walk); the 0.5 mm is below it


def test_two_camera_marker_beside_a_stray_blob_on_its_epipolar_line(walk):
    # A marker seen by two cameras only for 40 frames, and in a third camera a stray blob exactly on the
    # epipolar line of its first view (the projection of a point 30 cm farther along that ray): the
    # stray pair has a smaller residual than the marker's own, noisy pair, so by mutual best pairs the
    # marker was lost for all 40 frames (jumping-jacks 1 s: RUPA, 17 frames). Only the marker's own pair
    # continues its trajectory.
    from mocap.camera_model import project_points
    from mocap.detections import Detections

    rig, X, det, info = walk
    mk, f0, f1 = 0, 40, 80
    span = (det.frame >= f0) & (det.frame < f1) & (info["marker"] == mk)
    cams = np.unique(det.camera[span])
    c0, c1, c2 = (int(c) for c in cams[:3])
    drop = span & ~np.isin(det.camera, [c0, c1])
    fr = np.arange(f0, f1)
    centre = rig.centers[c0]
    ray = X[fr, mk] - centre
    far = X[fr, mk] + 0.3 * ray / np.linalg.norm(ray, axis=1, keepdims=True)
    stray = project_points(rig, far, camera=c2)
    keep = ~drop

    def found(with_stray):
        n = fr.size if with_stray else 0
        d2 = Detections(np.concatenate([det.frame[keep], fr[:n]]),
                        np.concatenate([det.camera[keep], np.full(n, c2)]),
                        np.concatenate([det.xy[keep], stray[:n]]), det.camera_names)
        xn = undistort_detections(rig, d2.camera, d2.xy)
        r = correspond(rig, d2.frame, d2.camera, d2.xy, xn, X.shape[0])
        d = np.linalg.norm(r.xyz[:, None] - X[r.frame], axis=2)
        assert (d.min(axis=1) < 0.01).all()  # no ghost: the stray pair continues nothing
        out = np.zeros(X.shape[0], bool)
        out[r.frame[d[:, mk] < 0.01]] = True
        return out[f0:f1]

    alone = found(False)
    assert alone.sum() >= 20  # the stretch is reachable (the views' own holes cut it)
    assert (found(True) == alone).all()

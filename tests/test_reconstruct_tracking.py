"""Tracking (mocap.reconstruct.tracking) against the synthetic subject's true marker trajectories."""

from __future__ import annotations

import numpy as np
import pytest

from mocap.markerset import Markers
from mocap.reconstruct._track_synth import synthetic_points
from mocap.reconstruct.points import Points3D
from mocap.reconstruct.tracking import TrackOptions, link_points, track, track_names
from mocap.synth.markers import marker_trajectories
from mocap.synth.motions import make_motion
from mocap.synth.subject import subject_markerset


@pytest.fixture(scope="module")
def walk():
    return marker_trajectories(make_motion("walk", 4.0), subject_markerset())


@pytest.fixture(scope="module")
def jacks():
    return marker_trajectories(make_motion("jumping-jacks", 4.0), subject_markerset())


def _points(xyz_per_frame: list[np.ndarray]) -> Points3D:
    frames = np.concatenate([np.full(len(p), f) for f, p in enumerate(xyz_per_frame)])
    xyz = np.concatenate([np.asarray(p, float).reshape(-1, 3) for p in xyz_per_frame])
    return Points3D(frames, xyz, np.zeros(len(frames)), np.full(len(frames), 3), len(xyz_per_frame))


def _purity(points: Points3D, owner: np.ndarray) -> tuple[int, int]:
    """(samples in a track not from its majority source (a marker, or ghosts), samples in tracks)."""
    lab = points.label
    wrong = 0
    for k in range(owner.max() + 1):
        sel = lab[owner == k]
        _, cnt = np.unique(sel, return_counts=True)
        wrong += sel.size - cnt.max()
    return wrong, int((owner >= 0).sum())


def test_clean_markers_give_one_track_each(walk):
    pts, _ = synthetic_points(walk, seed=0, noise=0.0, dropout=0.0, gaps_per_marker=0.0,
                              ghosts_per_frame=0.0, near_ghosts_per_frame=0.0)
    tr = track(pts, walk.rate)
    assert tr.n_markers == walk.n_markers
    assert tr.names[:3] == ("M001", "M002", "M003")
    # each track is exactly one true marker, whole
    for k in range(tr.n_markers):
        err = np.linalg.norm(tr.positions[:, k][:, None] - walk.positions, axis=-1).max(axis=0)
        assert err.min() < 1e-12
    assert np.isfinite(tr.positions).all()
    assert tr.residuals.shape == (walk.n_frames, tr.n_markers) and np.isnan(tr.residuals).all()
    assert tr.rate == walk.rate


@pytest.mark.parametrize("which", ["walk", "jacks"])
def test_noisy_capture_with_ghosts_gives_pure_tracks(which, walk, jacks):
    mk = walk if which == "walk" else jacks
    pts, keep = synthetic_points(mk, seed=3)
    owner = link_points(pts, mk.rate)
    wrong, total = _purity(pts, owner)
    real = pts.label >= 0
    assert wrong <= 1e-4 * total + 1, (wrong, total)
    assert (owner[real] >= 0).mean() > 0.995  # real points almost all tracked
    # random ghosts in the volume do not make tracks (near-marker ghosts that last >= 3 frames may)
    assert (owner[~real] >= 0).mean() < 0.5
    # tracks are contiguous enough: far fewer tracks than gaps plus markers would allow
    assert owner.max() + 1 < 10 * mk.n_markers


def test_ambiguous_link_ends_the_track():
    # A marker moving along x at 1 m/s (120 Hz); at frame 10 two points about equally near the prediction.
    frames = []
    for f in range(20):
        p = np.array([[f / 120.0, 0.0, 1.0]])
        if f == 10:
            p = np.array([[f / 120.0, 0.0005, 1.0], [f / 120.0, -0.0005, 1.0]])
        frames.append(p)
    owner = link_points(_points(frames), 120.0, options=TrackOptions(min_length=1))
    assert owner[:10].tolist() == [0] * 10  # frames 0-9: one track
    assert 0 not in owner[10:].tolist()  # it was not continued by either candidate


def test_marker_split_in_two_points_is_tracked_again():
    # One marker reconstructed twice (two camera pairs, 1 mm apart) in one frame, as LBHD at frame 63 of
    # the 1 s jumping-jacks regression take: the track ends there, and from the next frame on the marker
    # must be one track again (the two newborn duplicates used to contest the point's new track in every
    # frame, so it never lived three frames and the marker was lost for the rest of the take).
    frames = []
    for f in range(40):
        p = np.array([[f / 120.0, 0.0, 1.0]])
        if f == 10:
            p = np.array([[f / 120.0, 0.0005, 1.0], [f / 120.0, -0.0005, 1.0]])
        frames.append(p)
    pts = _points(frames)
    owner = link_points(pts, 120.0)
    assert (owner[:10] == 0).all()
    after = owner[pts.frame >= 12]
    assert (after >= 0).all() and np.unique(after).size == 1  # one track from frame 12 to the end
    assert owner.max() == 1


def test_clear_link_beside_a_ghost_is_kept():
    frames = []
    for f in range(20):
        p = [[f / 120.0, 0.0, 1.0]]
        if f == 10:
            p.append([f / 120.0, 0.015, 1.0])  # a ghost 15 mm away: inside the gate, not comparable
        frames.append(np.array(p))
    pts = _points(frames)
    owner = link_points(pts, 120.0, options=TrackOptions(min_length=1))
    on_line = np.abs(pts.xyz[:, 1]) < 1e-9
    assert (owner[on_line] == 0).all()
    assert owner[~on_line][0] != 0


def test_gate_and_misses():
    line = [np.array([[f / 120.0, 0.0, 1.0]]) for f in range(30)]
    # a jump of 10 cm in one frame for a track at 1 m/s is outside the gate: a new track
    jump = [p + (0.1 if f >= 15 else 0.0) for f, p in enumerate(line)]
    owner = link_points(_points(jump), 120.0)
    assert len(set(owner[:15].tolist())) == 1 and len(set(owner[15:].tolist())) == 1
    assert owner[0] != owner[15]
    # missing 2 frames: bridged (max_misses 3); missing 6 frames: two tracks
    for missing, n_tracks in ((2, 1), (6, 2)):
        gap = [p if not (10 <= f < 10 + missing) else np.zeros((0, 3)) for f, p in enumerate(line)]
        owner = link_points(_points(gap), 120.0)
        assert owner.max() + 1 == n_tracks
        tr = track(_points(gap), 120.0)
        assert np.isnan(tr.positions[10:10 + missing]).all()


def test_short_tracks_are_dropped():
    frames = [np.array([[0.0, 0.0, 1.0]]), np.array([[0.0, 0.0, 1.0]]), np.zeros((0, 3)),
              np.zeros((0, 3)), np.zeros((0, 3)), np.zeros((0, 3)), np.array([[1.0, 1.0, 1.0]])]
    frames += [np.array([[1.0 + f * 0.001, 1.0, 1.0]]) for f in range(5)]
    owner = link_points(_points(frames), 120.0, options=TrackOptions(min_length=3))
    assert owner[:3].tolist() == [-1, -1, 0]
    assert (owner[2:] == 0).all()


def test_empty_and_bad_input():
    empty = Points3D(np.zeros(0, int), np.zeros((0, 3)), np.zeros(0), np.zeros(0, int), 5)
    tr = track(empty, 100.0)
    assert isinstance(tr, Markers) and tr.positions.shape == (5, 0, 3)
    with pytest.raises(ValueError, match="rate"):
        track(empty, 0.0)
    assert track_names(2) == ("M001", "M002")
    assert track_names(1500)[-1] == "M1500"


def test_deterministic(walk):
    pts, _ = synthetic_points(walk, seed=5)
    a, b = link_points(pts, walk.rate), link_points(pts, walk.rate)
    assert np.array_equal(a, b)

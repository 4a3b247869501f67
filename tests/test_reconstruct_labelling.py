"""Labelling (mocap.reconstruct.labelling) on tracked synthetic captures, checked against the truth."""

from __future__ import annotations

import numpy as np
import pytest

from mocap.errors import MocapError
from mocap.markerset import Markers, MarkerSet
from mocap.reconstruct._label_template import make_template
from mocap.reconstruct._track_synth import synthetic_points
from mocap.reconstruct.labelling import LabelOptions, label_trajectories
from mocap.reconstruct.tracking import track
from mocap.synth.markers import marker_trajectories
from mocap.synth.motions import make_motion
from mocap.synth.subject import subject_markerset, subject_skeleton

MS = subject_markerset()
SK = subject_skeleton()


def _truth(name: str, duration: float) -> Markers:
    return marker_trajectories(make_motion(name, duration), MS)


def _score(out: Markers, truth: Markers, tol: float = 0.003) -> dict:
    vis = out.visible()
    err = np.linalg.norm(out.positions - truth.positions, axis=-1)
    right = vis & (err < tol)
    wrong = vis & ~right
    # a wrong sample that is no marker at all is a ghost
    f, m = np.nonzero(wrong)
    dmin = np.linalg.norm(out.positions[f, m][:, None] - truth.positions[f], axis=-1).min(axis=1)
    return {"n": int(vis.sum()), "accuracy": right.sum() / max(vis.sum(), 1),
            "ghosts": int((dmin > tol).sum()), "right": int(right.sum())}


def _rotated(truth: Markers, deg: float, shift) -> Markers:
    a = np.radians(deg)
    r = np.array([[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1]])
    return Markers(truth.names, truth.positions @ r.T + np.asarray(shift), truth.rate)


@pytest.mark.parametrize("motion, seed, heading", [("walk", 1, 0.0), ("jumping-jacks", 2, 0.0),
                                                   ("jumping-jacks", 4, 137.0)])
def test_labels_right_on_synthetic_sessions(motion, seed, heading):
    truth = _truth(motion, 4.0)
    if heading:
        truth = _rotated(truth, heading, (0.7, -1.2, 0.0))
    pts, keep = synthetic_points(truth, seed=seed)
    out, info = label_trajectories(track(pts, truth.rate), MS, SK)
    assert out.names == MS.names and out.n_frames == truth.n_frames
    s = _score(out, truth)
    assert s["accuracy"] >= 0.999, s
    assert s["ghosts"] <= 0.001 * s["n"], s
    assert s["right"] >= 0.95 * keep.sum(), (s, int(keep.sum()))
    assert info["seed_frame"] >= 0
    assert info["used"] + info["unlabelled"] == info["trajectories"]
    assert set(info["confidence"]) == set(MS.names)
    assert all(0.0 <= c <= 1.0 for c in info["confidence"].values())
    assert 0.9 < info["labelled_fraction"] <= 1.0


def test_noisier_points():
    # 1 mm per axis, twice the triangulation's bar: the tracker's gate follows the noise
    truth = _truth("jumping-jacks", 3.0)
    pts, keep = synthetic_points(truth, seed=5, noise=0.001)
    out, _ = label_trajectories(track(pts, truth.rate), MS, SK)
    s = _score(out, truth, tol=0.007)
    assert s["accuracy"] >= 0.999, s
    assert s["right"] >= 0.95 * keep.sum(), (s, int(keep.sum()))


def test_subject_seen_late_and_every_label_kept_across_gaps():
    truth = _truth("walk", 3.0)
    pos = np.array(truth.positions)
    pos[:60] = np.nan  # the subject comes into view at frame 60
    truth = Markers(truth.names, pos, truth.rate)
    pts, keep = synthetic_points(truth, seed=7, gaps_per_marker=6.0, max_gap=60)
    out, info = label_trajectories(track(pts, truth.rate), MS, SK)
    assert info["seed_frame"] >= 60
    assert np.isnan(out.positions[:60]).all()
    s = _score(out, truth)
    # harsher than the bar's sessions (a third of the samples missing): a near-marker ghost the tracker
    # carried onto its marker as it came back from occlusion costs a few samples here
    assert s["accuracy"] >= 0.998, s
    # most markers are found (a third of each marker's samples are missing here: the right arm, never
    # seen whole, stays unlabelled rather than guessed)
    assert (out.visible()[60:].sum(axis=0) > 0).sum() >= 30
    assert s["right"] >= 0.7 * keep.sum()


def test_swaps_in_the_trajectories_are_repaired():
    truth = _truth("walk", 3.0)
    rng = np.random.default_rng(0)
    pos = truth.positions + rng.normal(0, 0.0003, truth.positions.shape)
    order = rng.permutation(truth.n_markers)
    tracks = np.array(pos[:, order])
    # two trajectories exchange their markers at frame 200 (a tracker swap): head markers LFHD and LBHD,
    # and pelvis markers LASI and RPSI
    for a, b in (("LFHD", "LBHD"), ("LASI", "RPSI")):
        ia, ib = (int(np.flatnonzero(order == MS.index(n))[0]) for n in (a, b))
        tracks[200:, [ia, ib]] = tracks[200:, [ib, ia]]
    names = tuple(f"M{k + 1:03d}" for k in range(truth.n_markers))
    out, info = label_trajectories(Markers(names, tracks, truth.rate), MS, SK)
    s = _score(out, truth)
    assert s["accuracy"] >= 0.999, s
    assert s["right"] >= 0.99 * truth.n_frames * truth.n_markers
    assert info["swaps_repaired"] >= 2


def test_template_distances():
    tpl = make_template(MS, SK)
    truth = _truth("walk", 2.0).positions
    d = np.linalg.norm(truth[:, :, None] - truth[:, None], axis=-1)
    # exact distances on one joint (offsets rounded to 0.1 mm), bounds everywhere
    ex = tpl.exact
    assert np.abs(d[:, ex] - tpl.lo[ex][None]).max() < 2e-4
    assert (d >= tpl.lo[None] - 2e-4).all() and (d <= tpl.hi[None] + 2e-4).all()
    assert tpl.upright[MS.index("LFHD")] and tpl.upright[MS.index("LASI")]
    assert not tpl.upright[MS.index("LWRA")]


def test_errors_and_empty_input():
    bad = MarkerSet(("A",), ("Nope",), np.zeros((1, 3)))
    empty = Markers((), np.zeros((10, 0, 3)), 120.0)
    with pytest.raises(MocapError, match="Nope"):
        label_trajectories(empty, bad, SK)
    out, info = label_trajectories(empty, MS, SK, options=LabelOptions())
    assert out.positions.shape == (10, MS.__len__(), 3) and np.isnan(out.positions).all()
    assert info["used"] == 0 and info["seed_frame"] == -1


@pytest.mark.slow
@pytest.mark.parametrize("motion, duration", [("walk", 60.0), ("jumping-jacks", 8.0), ("rom", 40.0)])
def test_bars_on_whole_sessions(motion, duration):
    from mocap.reconstruct.gapfill import fill_gaps

    truth = _truth(motion, duration)
    pts, keep = synthetic_points(truth, seed=11)
    out, info = label_trajectories(track(pts, truth.rate), MS, SK)
    s = _score(out, truth)
    assert s["accuracy"] >= 0.999, s
    assert s["ghosts"] <= 0.001 * s["n"], s
    assert s["right"] >= 0.98 * keep.sum(), (s, int(keep.sum()))
    filled = fill_gaps(out, markerset=MS)
    new = filled.filled & ~out.visible()
    err = np.linalg.norm(filled.positions - truth.positions, axis=-1)[new]
    assert np.median(err) < 2e-3

"""Labelling with marker sets placed by `place_markers` (three markers on every segment), on the built-in
skeleton and on the professional BVH takes, checked against the truth."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from mocap.markerset import Markers
from mocap.reconstruct._label_template import make_template
from mocap.reconstruct._track_synth import synthetic_points
from mocap.reconstruct.labelling import LabelOptions, _for_rate, label_trajectories
from mocap.reconstruct.tracking import track
from mocap.synth.markers import marker_trajectories, place_markers
from mocap.synth.motions import make_motion
from mocap.synth.subject import subject_skeleton

SK = subject_skeleton()
BVH = Path(__file__).resolve().parents[2] / "shared" / "data" / "bvh"


def _score(out: Markers, truth: Markers, tol: float = 0.003) -> dict:
    vis = out.visible()
    err = np.linalg.norm(out.positions - truth.positions, axis=-1)
    right = vis & (err < tol)
    f, m = np.nonzero(vis & ~right)
    d = np.linalg.norm(out.positions[f, m][:, None] - truth.positions[f], axis=-1)
    dmin = np.nanmin(np.where(np.isnan(d), np.inf, d), axis=1) if f.size else np.zeros(0)
    return {"n": int(vis.sum()), "accuracy": right.sum() / max(vis.sum(), 1),
            "ghosts": int((dmin > tol).sum()), "right": int(right.sum())}


def _take(name: str, duration: float):
    from mocap.io.bvh import read_bvh

    path = BVH / name
    if not path.exists():
        pytest.skip(f"{path} not found (the professional takes are in ../shared/data/bvh/)")
    motion = read_bvh(path)
    n = min(motion.n_frames, int(round(duration * motion.fps)) + 1)
    return motion.replace(rotations=motion.rotations[:n], positions=motion.positions[:n])


def _run(motion, skeleton, seed: int, gaps_per_marker: float):
    ms = place_markers(skeleton, seed=seed)
    truth = marker_trajectories(motion, ms)
    # occlusion gaps of up to a third of a second at any rate
    pts, keep = synthetic_points(truth, seed=seed, gaps_per_marker=gaps_per_marker,
                                 max_gap=max(5, int(40 * truth.rate / 120)))
    out, info = label_trajectories(track(pts, truth.rate), ms, skeleton)
    assert out.names == ms.names and out.n_frames == truth.n_frames
    return _score(out, truth), int(keep.sum()), info


@pytest.mark.parametrize("motion, seed", [("jumping-jacks", 2), ("walk", 3)])
def test_place_markers_on_the_built_in_skeleton(motion, seed):
    # 66 markers, three per segment: segments whose markers form alike triangles (and the clavicles'
    # small ones) are told apart by the joints their neighbours' fits place
    s, kept, info = _run(make_motion(motion, 2.0), SK, seed, gaps_per_marker=2.0)
    assert s["accuracy"] >= 0.999, s
    assert s["ghosts"] <= 0.001 * s["n"], s
    assert s["right"] >= 0.99 * kept, (s, kept)
    assert info["seed_frame"] == 0


def test_template_of_a_skeleton_lying_flat_at_rest():
    # The Bandai-Namco takes: a fixed joint_Root above the hips, every joint with position channels, and
    # local frames turned from segment to segment, so the zero pose is no standing pose
    sk = _take("dataset-1_walk_normal_001.bvh", 0.1).skeleton
    ms = place_markers(sk, seed=1)
    tpl = make_template(ms, sk)
    assert not tpl.standing
    trunk = {ms.joints[i] for i in np.flatnonzero(tpl.upright)}
    assert trunk == {"Hips", "Spine", "Chest", "Neck", "Head"}
    names = list(sk.names)
    assert tpl.side_joint[ms.index("UpperLeg_L_1")] == names.index("Hips")
    assert tpl.side_joint[ms.index("Hand_R_2")] == names.index("Chest")
    assert tpl.side_joint[ms.index("Spine_1")] == -1
    # the left and right attachments' axes point apart
    assert tpl.side_axis[ms.index("UpperLeg_L_1")] @ tpl.side_axis[ms.index("UpperLeg_R_1")] < -0.99
    # the built-in subject stands at rest
    assert make_template(place_markers(SK, seed=1), SK).standing


def test_frame_counts_follow_the_rate():
    opt = LabelOptions()
    assert _for_rate(opt, 120.0) == opt and _for_rate(opt, 240.0) == opt
    low = _for_rate(opt, 30.0)
    assert low.seed_frames == 8 and low.seed_min_length == 6 and low.short_length == 5
    assert low.pred_growth == pytest.approx(4 * opt.pred_growth)


@pytest.mark.slow
@pytest.mark.parametrize("name, duration, seed, gaps", [
    ("dataset-1_punch_normal_001.bvh", 3.0, 2, 2.0),
    ("dataset-2_wave-both-hands_normal_001.bvh", 6.0, 1, 3.0)])
def test_place_markers_on_professional_takes(name, duration, seed, gaps):
    # 30 Hz, 63 markers; with denser occlusion (one gap per marker per second) these takes are not yet at
    # the bar (docs/reconstruction.md)
    motion = _take(name, duration)
    s, kept, _info = _run(motion, motion.skeleton, seed, gaps_per_marker=gaps)
    assert s["accuracy"] >= 0.999, s
    assert s["ghosts"] <= 0.001 * s["n"], s
    assert s["right"] >= 0.95 * kept, (s, kept)


@pytest.mark.slow
@pytest.mark.parametrize("motion, seed", [("walk", 1), ("jumping-jacks", 2)])
def test_place_markers_on_longer_clips(motion, seed):
    s, kept, _info = _run(make_motion(motion, 4.0), SK, seed, gaps_per_marker=4.0)
    assert s["accuracy"] >= 0.999, s
    assert s["ghosts"] <= 0.001 * s["n"], s
    assert s["right"] >= 0.9 * kept, (s, kept)

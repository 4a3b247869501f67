"""Gap filling (mocap.reconstruct.gapfill) against the synthetic subject's true marker trajectories."""

from __future__ import annotations

import numpy as np
import pytest

from mocap.markerset import Markers
from mocap.reconstruct.gapfill import GapFillOptions, fill_gaps, interior_gaps
from mocap.synth.markers import marker_trajectories
from mocap.synth.motions import make_motion
from mocap.synth.subject import subject_markerset

MS = subject_markerset()


@pytest.fixture(scope="module")
def walk():
    return marker_trajectories(make_motion("walk", 6.0), MS)


def _holes(truth: Markers, length: int, per_marker: int, seed: int, noise: float = 0.0003,
           markers=None) -> tuple[Markers, np.ndarray]:
    rng = np.random.default_rng(seed)
    pos = truth.positions + rng.normal(0, noise, truth.positions.shape)
    n_f = truth.n_frames
    idx = range(truth.n_markers) if markers is None else [MS.index(n) for n in markers]
    for m in idx:
        starts = np.sort(rng.choice(np.arange(30, n_f - 30 - length, length + 5), per_marker, replace=False))
        for s in starts:
            pos[s:s + length, m] = np.nan
    return Markers(truth.names, pos, truth.rate), np.isnan(pos[..., 0])


def test_spline_fills_short_gaps_close_to_the_truth(walk):
    data, hole = _holes(walk, 10, 6, seed=0)
    out = fill_gaps(data)
    err = np.linalg.norm(out.positions - walk.positions, axis=-1)[hole]
    assert np.isfinite(err).all()
    # 0.3 mm noise per axis on the samples; 10 frames is 83 ms of walking
    assert np.median(err) < 1.2e-3
    assert np.sqrt(np.mean(err ** 2)) < 3e-3
    assert np.percentile(err, 90) < 3e-3
    # filled flags are exactly the filled samples; measured samples are untouched
    assert np.array_equal(out.filled, hole)
    keep = ~hole
    assert np.array_equal(out.positions[keep], data.positions[keep])


def test_spline_is_exact_on_a_quadratic_path():
    t = np.arange(100) / 100.0
    path = np.stack([0.3 * t ** 2 - t, 2 * t, 1.0 + 0.5 * t ** 2], axis=1)
    pos = path[:, None].copy()
    pos[40:50] = np.nan
    out = fill_gaps(Markers(("A",), pos, 100.0))
    assert np.abs(out.positions[40:50, 0] - path[40:50]).max() < 1e-9


def test_nothing_is_extrapolated_or_invented(walk):
    pos = np.array(walk.positions[:200])
    pos[:15, 0] = np.nan  # leading gap
    pos[-7:, 1] = np.nan  # trailing gap
    pos[50:80, 2] = np.nan  # 30 frames: too long for the spline, LFHD... C7 (index 4) has no 3 donors
    pos[50:80, 10] = np.nan  # LUPA: 1 other marker on its joint
    pos[100:103, 3] = np.nan
    pos[99, 3] = np.nan  # context too short on one side? (samples before 99 are fine: fillable)
    data = Markers(walk.names, pos, walk.rate)
    out = fill_gaps(data, max_spline_gap=10)
    assert np.isnan(out.positions[:15, 0]).all() and np.isnan(out.positions[-7:, 1]).all()
    assert np.isnan(out.positions[50:80, 2]).all()
    assert np.isnan(out.positions[50:80, 10]).all()
    assert np.isfinite(out.positions[99:103, 3]).all()
    assert not out.filled[:15, 0].any() and not out.filled[-7:, 1].any()
    assert np.array_equal(out.filled, np.isnan(pos[..., 0]) & np.isfinite(out.positions[..., 0]))
    # with the marker set, a long gap is filled only where the joint has three other markers
    out2 = fill_gaps(data, markerset=MS, max_spline_gap=10)
    assert np.isnan(out2.positions[50:80, 10]).all()  # LUPA: only LELB on LeftArm
    assert np.isnan(out2.positions[:15, 0]).all()  # a leading gap stays, rigid or not
    # a gap with a single measured sample near it on one side is not filled
    pos3 = np.array(walk.positions[:100, :1])
    pos3[20:30] = np.nan
    pos3[31:60] = np.nan
    out3 = fill_gaps(Markers(("LFHD",), pos3, walk.rate))
    assert np.isnan(out3.positions[20:30]).all() and np.isnan(out3.positions[31:60]).all()


def test_rigid_fill_of_long_gaps(walk):
    rng = np.random.default_rng(1)
    pos = walk.positions + rng.normal(0, 0.0003, walk.positions.shape)
    for k, name in enumerate(["LFHD", "RBHD", "LASI", "RPSI"]):  # 100-frame gaps, one marker at a time
        pos[40 + 150 * k:140 + 150 * k, MS.index(name)] = np.nan
    hole = np.isnan(pos[..., 0])
    data = Markers(walk.names, pos, walk.rate)
    out = fill_gaps(data, markerset=MS)
    err = np.linalg.norm(out.positions - walk.positions, axis=-1)[hole]
    assert np.isfinite(err).all()
    assert err.max() < 4e-3 and np.sqrt(np.mean(err ** 2)) < 1.5e-3
    assert np.array_equal(out.filled, hole)
    # the limit holds: no fill beyond max_rigid_gap
    out2 = fill_gaps(data, markerset=MS, max_rigid_gap=50)
    assert not out2.filled.any() and np.isnan(out2.positions[hole]).all()


def test_rigid_fill_needs_consistent_donors(walk):
    pos = np.array(walk.positions[:300])
    pos[100:150, MS.index("LFHD")] = np.nan
    pos[100:150, MS.index("RFHD")] = np.nan  # two of the four head markers gone: one donor short
    out = fill_gaps(Markers(walk.names, pos, walk.rate), markerset=MS)
    assert np.isnan(out.positions[100:150, MS.index("LFHD")]).all()
    # a donor that does not move rigidly with the others (a mislabelled marker) is refused
    pos = np.array(walk.positions[:300])
    pos[100:150, MS.index("LFHD")] = np.nan
    pos[110:120, MS.index("RBHD")] += 0.05
    out = fill_gaps(Markers(walk.names, pos, walk.rate), markerset=MS)
    got = out.filled[100:150, MS.index("LFHD")]
    assert not got[10:20].any() and got[:10].all() and got[20:].all()


def test_flags_and_residuals_kept(walk):
    pos = np.array(walk.positions[:120])
    pos[50:55, 0] = np.nan
    filled = np.zeros(pos.shape[:2], bool)
    filled[10, 1] = True  # filled before
    res = np.full(pos.shape[:2], 0.5e-3)
    out = fill_gaps(Markers(walk.names, pos, walk.rate, residuals=res, filled=filled))
    assert out.filled[10, 1] and out.filled[50:55, 0].all() and out.filled.sum() == 6
    assert np.isnan(out.residuals[50:55, 0]).all() and out.residuals[10, 1] == 0.5e-3
    with pytest.raises(ValueError, match="max_spline_gap"):
        fill_gaps(out, max_spline_gap=-1)


def test_interior_gaps_and_options():
    present = np.array([[0, 1], [1, 1], [0, 0], [1, 1], [1, 0]], bool)
    assert interior_gaps(present) == [(0, 2, 3), (1, 2, 3)]
    opt = GapFillOptions(context=3, min_context=3)
    pos = np.zeros((20, 1, 3))
    pos[:, 0, 0] = np.arange(20)
    pos[[2, 8, 9], 0] = np.nan  # the 8-9 gap has 5 samples after a gap at 2: 5 before (3..7), fine
    out = fill_gaps(Markers(("A",), pos, 10.0), options=opt)
    assert np.allclose(out.positions[[8, 9], 0, 0], [8, 9])
    assert np.isnan(out.positions[2, 0]).all()  # only 2 samples before: below min_context

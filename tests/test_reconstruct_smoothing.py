"""Temporal smoothing of the labelled trajectories (`mocap.reconstruct.smoothing`): the hat matrix's trace
against a dense inverse, smooth paths kept, noise removed against the truth, gaps never bridged, short runs
and filled samples left alone, determinism, and the option's plumbing (session key, command line)."""

from __future__ import annotations

import numpy as np
import pytest

from mocap.errors import UsageError
from mocap.markerset import Markers
from mocap.reconstruct import ReconstructOptions
from mocap.reconstruct.smoothing import (
    _coeffs,
    cutoff_lambda,
    lambda_cutoff,
    runs_of,
    smooth_markers,
    smooth_runs,
    trace_hat,
)

RATE = 120.0


def _dense_hat(n, lam, order):
    D = np.zeros((n - order, n))
    c = _coeffs(order)
    for r in range(n - order):
        D[r, r:r + order + 1] = c
    return np.linalg.inv(np.eye(n) + lam * D.T @ D)


@pytest.mark.parametrize("order", [2, 3, 4])
@pytest.mark.parametrize("n", [6, 40, 128, 129, 200, 700])
def test_trace_matches_a_dense_inverse(n, order):
    lams = cutoff_lambda(np.array([1.0, 2.0, 8.0, 30.0]), RATE, order)
    want = [np.trace(_dense_hat(n, lam, order)) for lam in lams]
    # exact up to 128 samples; the asymptote beyond is off by < 0.01 samples of freedom from 1 Hz up
    # (measured: 0.006 at worst, order 3; 0.045 with order 4) ...
    np.testing.assert_allclose(trace_hat(np.full(4, n), lams, order), want, rtol=0,
                               atol=0.02 if order < 4 else 0.1)
    # ... and by < 0.6 at the grid's lowest cutoff, 0.5 Hz (a 0.3 % change of a 200-sample run's score)
    lam = cutoff_lambda(0.5, RATE, order)
    assert abs(trace_hat(n, lam, order) - np.trace(_dense_hat(n, lam, order))) < 0.003 * n


def test_cutoff_is_the_half_gain_frequency():
    for order in (2, 3, 4):
        lam = cutoff_lambda(6.0, RATE, order)
        assert lambda_cutoff(lam, RATE, order) == pytest.approx(6.0, rel=1e-12)
        # the gain of a long run's interior at 6 Hz, from the smoother itself
        n = 2400
        t = np.arange(n) / RATE
        y = np.sin(2 * np.pi * 6.0 * t)[:, None]
        z, _ = smooth_runs(y, np.array([n]), RATE, method="cutoff", cutoff_hz=6.0, order=order)
        mid = slice(600, 1800)
        assert np.abs(z[mid, 0]).max() == pytest.approx(0.5, abs=2e-3)


def _markers(pos, filled=None):
    return Markers(tuple(f"M{i:03d}" for i in range(pos.shape[1])), pos, RATE, filled=filled)


def _paths(F, M, seed=0):
    """Smooth marker-like paths (metres): a few slow sines per axis, up to 4 Hz, amplitude up to 0.4 m."""
    rng = np.random.default_rng(seed)
    t = np.arange(F)[:, None, None] / RATE
    f = rng.uniform(0.3, 4.0, (3, 1, M, 3))
    a = rng.uniform(0.02, 0.4, (3, 1, M, 3)) / (1 + f)
    ph = rng.uniform(0, 2 * np.pi, (3, 1, M, 3))
    return (a * np.sin(2 * np.pi * f * t + ph)).sum(0) + rng.uniform(-1, 1, (1, M, 3))


def test_smooth_noise_free_paths_are_kept():
    truth = _paths(600, 5)
    out, info = smooth_markers(_markers(truth.copy()))
    assert info["runs"] == 5 and info["samples"] == 3000
    # GCV picks the grid's highest cutoff (0.45 rate); what changes is the runs' ends, where the penalty
    # bends the path towards a cubic: measured 1.5 micrometres at most, 0.07 RMS, on paths of decimetres
    # (order 3: 29 and 1.4)
    d = np.linalg.norm(out.positions - truth, axis=-1)
    assert d.max() < 5e-6 and np.sqrt(np.mean(d * d)) < 5e-7
    out3, _ = smooth_markers(_markers(truth.copy()), order=3)
    assert np.abs(out3.positions - truth).max() < 5e-5
    # a polynomial of degree < order is in the penalty's null space: kept exactly whatever the level
    t = np.arange(300) / RATE
    quad = np.stack([0.3 + 1.2 * t - 0.8 * t * t, 0.1 * t, 1.0 + 0 * t], axis=1)[:, None]
    for method in ("gcv", "cutoff"):
        out, _ = smooth_markers(_markers(quad.copy()), method=method, cutoff_hz=1.0)
        np.testing.assert_allclose(out.positions, quad, rtol=0, atol=1e-9)


def test_noise_is_removed():
    """0.5 mm of white noise per axis on smooth paths (sums of sines up to 4 Hz): measured 0.863 mm ->
    0.311 mm (a factor of 2.8; cutoffs 5.9-10 Hz); a fixed cutoff does worse (10 Hz: 0.341 mm, 15 Hz:
    0.414 mm)."""
    rng = np.random.default_rng(1)
    truth = _paths(1200, 20, seed=1)
    noisy = truth + rng.normal(0, 0.0005, truth.shape)
    rms = lambda p: float(np.sqrt(np.mean(np.sum((p - truth) ** 2, axis=-1))))  # noqa: E731
    out, info = smooth_markers(_markers(noisy))
    assert rms(out.positions) < rms(noisy) / 2.6
    for hz in (10.0, 15.0):
        fixed, _ = smooth_markers(_markers(noisy), method="cutoff", cutoff_hz=hz)
        assert rms(out.positions) < 0.95 * rms(fixed.positions)
    assert 5.0 <= info["cutoff_hz"]["median"] < 15.0
    assert info["rms_change_mm"] == pytest.approx(1000 * rms(noisy), rel=0.15)


def test_gaps_are_never_bridged_and_filled_samples_never_used():
    rng = np.random.default_rng(2)
    truth = _paths(400, 3, seed=2)
    noisy = truth + rng.normal(0, 0.0005, truth.shape)
    noisy[150:170, 0] = np.nan  # a gap in marker 0
    filled = np.zeros(noisy.shape[:2], bool)
    filled[250:260, 1] = True  # gap-filled samples in marker 1 (flagged)
    noisy[250:260, 1] += 0.05  # ... wildly off: they must influence nothing
    out, info = smooth_markers(_markers(noisy.copy(), filled))
    assert np.isnan(out.positions[150:170, 0]).all()
    np.testing.assert_array_equal(out.positions[250:260, 1], noisy[250:260, 1])  # filled: untouched
    assert info["runs"] == 3 + 2  # marker 0 and marker 1 in two runs each
    # each side depends on its own run only: change the other side, the first is unchanged
    other = noisy.copy()
    other[170:, 0] += rng.normal(0, 0.01, other[170:, 0].shape) + 0.3
    other[260:, 1] = other[260:, 1][::-1]
    out2, _ = smooth_markers(_markers(other, filled))
    np.testing.assert_allclose(out2.positions[:150, 0], out.positions[:150, 0], rtol=0, atol=1e-12)
    np.testing.assert_allclose(out2.positions[:250, 1], out.positions[:250, 1], rtol=0, atol=1e-12)
    # and it equals the run smoothed on its own
    alone, _ = smooth_markers(_markers(noisy[:150, :1].copy()))
    np.testing.assert_allclose(out.positions[:150, 0], alone.positions[:, 0], rtol=0, atol=1e-12)


def test_short_runs_are_left_alone_and_it_is_deterministic():
    rng = np.random.default_rng(3)
    pos = _paths(200, 2, seed=3) + rng.normal(0, 0.0005, (200, 2, 3))
    pos[:95, 1] = np.nan
    pos[104:, 1] = np.nan  # marker 1: one run of 9 frames
    out, info = smooth_markers(_markers(pos.copy()), min_run=10)
    np.testing.assert_array_equal(out.positions[:, 1], pos[:, 1])
    assert info["runs"] == 1 and info["samples_left"] == 9
    again, _ = smooth_markers(_markers(pos.copy()), min_run=10)
    assert again.positions.tobytes() == out.positions.tobytes()
    out3, info3 = smooth_markers(_markers(pos.copy()), min_run=9)
    assert info3["runs"] == 2 and not np.array_equal(out3.positions[95:104, 1], pos[95:104, 1])


def test_any_rate():
    rng = np.random.default_rng(4)
    for rate in (1.0, 30.0, 1000.0):
        y = np.cumsum(rng.normal(0, 1e-3, (300, 3)), axis=0)
        z, lam = smooth_runs(y, np.array([100, 200]), rate)
        assert z.shape == y.shape and np.isfinite(z).all() and (lam > 0).all()


def test_runs_of():
    p = np.array([[1, 0], [1, 1], [0, 1], [1, 1]], bool)
    m, a, b = runs_of(p)
    assert m.tolist() == [0, 0, 1] and a.tolist() == [0, 3, 1] and b.tolist() == [2, 4, 4]


def test_options_are_checked():
    for bad in ({"smoothing": "woltring"}, {"smoothing_cutoff_hz": 0.0}, {"smoothing_order": 0},
                {"smoothing_min_run": 2}):
        with pytest.raises(UsageError):
            ReconstructOptions(**bad).validate()
    ReconstructOptions(smoothing="none").validate()


def test_command_line_smoothing_flag():
    import argparse

    from cli.reconstruct_commands import _options, register

    ap = argparse.ArgumentParser()
    register(ap.add_subparsers())
    opt = _options(ap.parse_args(["reconstruct", "d.csv", "--smoothing", "12"]))
    assert opt.smoothing == "cutoff" and opt.smoothing_cutoff_hz == 12.0
    assert _options(ap.parse_args(["reconstruct", "d.csv", "--smoothing", "none"])).smoothing == "none"
    assert _options(ap.parse_args(["reconstruct", "d.csv"])).smoothing == "gcv"
    with pytest.raises(UsageError, match="--smoothing"):
        _options(ap.parse_args(["reconstruct", "d.csv", "--smoothing", "fast"]))


@pytest.fixture(scope="module", params=[("walk", 0), ("jumping-jacks", 1)], ids=["walk", "jumping-jacks"])
def session(request, tmp_path_factory):
    from mocap.synth.session import SynthOptions, make_session

    motion, seed = request.param
    root = tmp_path_factory.mktemp("smooth") / motion
    make_session(root, SynthOptions(motion=motion, duration=2.0, calibration=False, seed=seed))
    return root


def test_synthetic_capture_error_drops(session):
    """The whole pipeline on 2 s `mocap synth` sessions (8 cameras, 0.2 px noise, occlusion, merging,
    ghosts): measured RMS 3D error of the measured samples, per-frame -> smoothed, walk 0.699 -> 0.274 mm,
    jumping-jacks 0.626 -> 0.303 mm; residuals kept, gaps filled after smoothing; "none" turns it off."""
    from mocap.io.trc import read_trc
    from mocap.reconstruct import reconstruct_session

    res = reconstruct_session(session, calibration=session / "truth" / "calibration.toml")
    tr = read_trc(session / "truth" / "markers.trc")
    raw, sm = res.unsmoothed, res.markers
    assert raw is not None and raw.names == sm.names
    truth = tr.positions[:, [tr.names.index(n) for n in sm.names]]
    measured = raw.visible()
    filled = sm.filled if sm.filled is not None else np.zeros(measured.shape, bool)
    assert (sm.visible() & ~filled == measured).all()  # smoothing moves samples, gap filling adds
    err = lambda p: float(np.sqrt(np.mean(np.sum((p[measured] - truth[measured]) ** 2, -1))))  # noqa: E731
    e_raw, e_sm = err(raw.positions), err(sm.positions)
    assert e_sm < 0.6 * e_raw and e_sm < 0.4e-3, (e_raw, e_sm)
    np.testing.assert_array_equal(np.isfinite(sm.residuals), np.isfinite(raw.residuals) & measured)
    rep = res.report["smoothing"]
    assert rep["method"] == "gcv" and rep["samples"] + rep["samples_left"] == measured.sum()
    assert "smoothing" in res.timings
    off = reconstruct_session(session, calibration=session / "truth" / "calibration.toml",
                              options=ReconstructOptions(smoothing="none"))
    assert off.unsmoothed is None and "smoothing" not in off.report
    np.testing.assert_array_equal(off.markers.positions[measured], raw.positions[measured])


def test_session_keys():
    from mocap.errors import FormatError
    from mocap.reconstruct.pipeline import session_options

    opt = session_options({"options": {"smoothing": "cutoff", "smoothing_cutoff_hz": 12}, "path": "s.toml"})
    assert opt.smoothing == "cutoff" and opt.smoothing_cutoff_hz == 12
    assert session_options({"options": {"smoothing": "none"}, "path": "s.toml"}).smoothing == "none"
    with pytest.raises(FormatError, match="smoothing: expected str"):
        session_options({"options": {"smoothing": 5}, "path": "s.toml"})
    with pytest.raises(UsageError, match="smoothing must be one of"):
        session_options({"options": {"smoothing": "woltring"}, "path": "s.toml"})

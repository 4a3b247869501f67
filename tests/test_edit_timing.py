"""speed, resample, timewarp, reverse, and the interpolation under them."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from test_edit_support import max_angle_deg, random_motion, real_takes

from mocap.edit import resample, reverse, speed, timewarp
from mocap.edit.interpolate import sample_positions, sample_rotations
from mocap.errors import UsageError
from mocap.rotations import quat_normalize, quat_slerp

SETTINGS = settings(max_examples=20, deadline=None)


def _common(a, b):
    n = min(a.n_frames, b.n_frames)
    dist = float(np.abs(a.positions[:n] - b.positions[:n]).max())
    return max_angle_deg(a.rotations[:n], b.rotations[:n]), dist


@SETTINGS
@given(seed=st.integers(0, 10_000), n=st.integers(60, 300), fps=st.sampled_from([30.0, 60.0, 120.0]),
       method=st.sampled_from(["cubic", "slerp"]))
def test_speed_2_then_half_returns_the_motion(seed, n, fps, method):
    # content well below the halved rate's Nyquist frequency (fps / 4); slerp (piecewise geodesic) is
    # second-order accurate only, so it gets slower content
    m = random_motion(seed, n, fps=fps, max_hz=fps / (30 if method == "cubic" else 45))
    back = speed(speed(m, 2, method), 0.5, method)
    assert back.n_frames in (n, n - 1)
    deg, _ = _common(back, m)
    assert deg < 0.5


@SETTINGS
@given(seed=st.integers(0, 10_000), n=st.integers(20, 300), fps=st.sampled_from([24.0, 30.0, 60.0]),
       up=st.sampled_from([2.0, 2.5, 4.0, 5.0]), method=st.sampled_from(["cubic", "slerp"]))
def test_resample_up_then_down_returns_the_motion(seed, n, fps, up, method):
    m = random_motion(seed, n, fps=fps, max_hz=fps / (8 if method == "cubic" else 20))
    back = resample(resample(m, up * fps, method), fps, method)
    deg, dist = _common(back, m)
    assert deg < 0.5 and dist < 1e-3
    assert back.frame_time == 1 / fps


def test_round_trips_on_real_takes():
    for name, m in real_takes():
        # Without the anti-alias filter, up then down gives back the frames (interpolation passes through
        # them); with it, the takes' content right at their Nyquist frequency is filtered: bounded, reported.
        deg, _ = _common(resample(resample(m, 120, lowpass=False), m.fps, lowpass=False), m)
        assert deg < 1e-4, name  # 30.00003 fps: the way back reads between the 120 Hz frames
        deg, _ = _common(resample(resample(m, 120), m.fps), m)
        assert deg < 3.0, name
        deg, _ = _common(speed(speed(m, 0.5), 2, lowpass=False), m)
        assert deg < 1e-6, name


def test_speed_and_resample_frame_counts_and_rates():
    m = random_motion(1, 121, fps=60)
    assert speed(m, 2).n_frames == 61 and speed(m, 0.5).n_frames == 241
    assert speed(m, 3).frame_time == m.frame_time
    r = resample(m, 24)
    assert r.n_frames == 49 and r.fps == pytest.approx(24)
    assert r.duration == pytest.approx(m.duration)
    same = speed(m, 1)
    assert max_angle_deg(same.rotations, m.rotations) < 1e-6


def test_reverse_is_exact():
    m = random_motion(2, 50)
    r = reverse(m)
    assert np.array_equal(r.rotations, m.rotations[::-1])
    assert np.array_equal(reverse(r).positions, m.positions)


def test_timewarp_hits_its_keys_and_is_monotone():
    m = random_motion(3, 200)
    out = timewarp(m, [(50, 80), (120, 130)])
    assert out.n_frames == 130 + (199 - 120) + 1
    assert max_angle_deg(out.rotations[80], m.rotations[50]) < 1e-9
    assert max_angle_deg(out.rotations[130], m.rotations[120]) < 1e-9
    assert max_angle_deg(out.rotations[-1], m.rotations[-1]) < 1e-9
    # the identity map gives the motion back
    same = timewarp(m, [(100, 100)])
    assert max_angle_deg(same.rotations, m.rotations) < 1e-6


def test_interpolation_passes_through_frames_and_matches_slerp():
    m = random_motion(4, 40)
    src = np.arange(40, dtype=float)
    for method in ("cubic", "slerp"):
        assert max_angle_deg(sample_rotations(m.rotations, src, method), m.rotations) < 1e-6
    assert np.allclose(sample_positions(m.positions, src), m.positions, atol=1e-12)
    half = np.arange(39) + 0.3
    ours = sample_rotations(m.rotations, half, "slerp")
    ref = quat_normalize(quat_slerp(m.rotations[:-1], m.rotations[1:], np.full((39, 12), 0.3)))
    assert max_angle_deg(ours, ref) < 1e-9
    # a linear trend is reproduced past the ends' neighbourhood, without bending
    lin = np.arange(30, dtype=float)[:, None, None] * np.ones((1, 1, 3))
    assert np.allclose(sample_positions(lin, np.linspace(0, 29, 77)), np.linspace(0, 29, 77)[:, None, None])


@pytest.mark.parametrize("call,needle", [
    (lambda m: speed(m, 0), "--factor must be a positive number"),
    (lambda m: speed(m, -2), "--factor must be a positive number"),
    (lambda m: resample(m, 0), "--fps must be a positive frame rate"),
    (lambda m: speed(m, 2, "linear"), "--method must be one of cubic, slerp"),
    (lambda m: timewarp(m, [(50, 40), (60, 30)]), "source and target times must both increase"),
    (lambda m: timewarp(m, [(500, 40)]), "the source time must be a frame in 0..99"),
    (lambda m: timewarp(m, []), "--key is needed"),
])
def test_bad_values_are_usage_errors(call, needle):
    with pytest.raises(UsageError) as e:
        call(random_motion(5, 100))
    assert needle in str(e.value) and "\n" not in str(e.value)

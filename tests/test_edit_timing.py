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
@given(seed=st.integers(0, 10_000), n=st.integers(2, 300), factor=st.floats(0.1, 10.0))
def test_speed_keeps_every_frame_and_round_trips_exactly(seed, n, factor):
    m = random_motion(seed, n)
    fast = speed(m, factor)
    assert fast.n_frames == n and fast.fps == pytest.approx(m.fps * factor, rel=1e-12)
    assert np.array_equal(fast.rotations, m.rotations) and np.array_equal(fast.positions, m.positions)
    back = speed(fast, 1.0 / factor)
    assert back.frame_time == pytest.approx(m.frame_time, rel=1e-12)
    assert np.array_equal(back.rotations, m.rotations)
    assert speed(speed(m, 2), 0.5).frame_time == m.frame_time  # powers of two: bit for bit


@SETTINGS
@given(seed=st.integers(0, 10_000), n=st.integers(60, 300), fps=st.sampled_from([30.0, 60.0, 120.0]),
       method=st.sampled_from(["cubic", "slerp"]))
def test_speed_2_then_half_at_the_same_rate_returns_a_smooth_motion(seed, n, fps, method):
    # --fps same: one sample in two is kept, so content must be well below the halved rate's Nyquist
    # frequency (fps / 4); slerp (piecewise geodesic) is second-order accurate only: slower content
    m = random_motion(seed, n, fps=fps, max_hz=fps / (30 if method == "cubic" else 45))
    back = speed(speed(m, 2, method, fps="same"), 0.5, method, fps="same")
    assert back.n_frames in (n, n - 1) and back.frame_time == m.frame_time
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


@SETTINGS
@given(seed=st.integers(0, 10_000), n=st.integers(40, 300), fps=st.sampled_from([24.0, 30.0, 60.0]),
       up=st.sampled_from([2, 3, 4, 8]), method=st.sampled_from(["cubic", "slerp"]))
def test_resample_up_by_a_whole_factor_and_down_gives_the_frames_back(seed, n, fps, up, method):
    # content right up to the Nyquist frequency: the way down finds the up-sampled take to be the
    # interpolant of its samples at the lower rate and skips the low-pass, which would remove that content
    m = random_motion(seed, n, fps=fps, max_hz=fps / 2.2)
    back = resample(resample(m, up * fps, method), fps, method)
    deg, dist = _common(back, m)
    assert deg < 1e-6 and dist < 1e-9
    back = speed(speed(m, 1 / up, method, fps="same"), up, method, fps="same")
    assert _common(back, m)[0] < 1e-6


def test_round_trips_on_real_takes():
    for name, m in real_takes():
        back = speed(speed(m, 2), 0.5)
        assert np.array_equal(back.rotations, m.rotations) and back.frame_time == m.frame_time, name
        for up in (60, 120, 240):
            # the takes hold content up to their Nyquist frequency (15 Hz): the low-pass is skipped on the
            # way down, since the samples hold all the up-sampled take has (30.00003 fps: the way back
            # reads a little between the frames)
            deg, dist = _common(resample(resample(m, up), m.fps), m)
            assert deg < 1e-4 and dist < 1e-7, (name, up)
            deg, _ = _common(resample(resample(m, up, lowpass=False), m.fps, lowpass=False), m)
            assert deg < 1e-4, name
        deg, _ = _common(speed(speed(m, 0.5, fps="same"), 2, fps="same"), m)
        assert deg < 1e-6, name
        # up by a non-whole factor (2.5, 3.33): the way down reads between the up-sampled frames and misses
        # by up to 0.16 degrees, inside the check's 0.25: no low-pass (it would take 2.3 degrees away)
        for up in (75, 100):
            deg, _ = _common(resample(resample(m, up), m.fps), m)
            assert deg < 0.2, (name, up)


def test_the_low_pass_is_kept_where_the_samples_miss_content():
    from mocap.edit.timing import _plain_if_faithful

    for name, m in real_takes():  # 30 to 15 fps: everything above 7.5 Hz must go
        assert _plain_if_faithful(m, 2.0, (m.n_frames + 1) // 2, 2 * m.frame_time, "cubic") is None, name
    # a 120 Hz take with a 40 Hz tremor, taken to 30 fps: the tremor would alias to 10 Hz; it is removed.
    # Longer than the check's first chunk, and the tremor only after it: the whole take is checked.
    m = random_motion(11, 6000, fps=120, max_hz=1.0)
    t = np.arange(m.n_frames) / m.fps
    pos = m.positions.copy()
    pos[:, 0, 0] += np.where(t > 40, 0.01 * np.sin(2 * np.pi * 40 * t), 0.0)
    m = m.replace(positions=pos)
    assert _plain_if_faithful(m, 4.0, 1500, 1 / 30, "cubic") is None
    low = resample(m, 30)
    plain = resample(m, 30, lowpass=False)
    ref = resample(m.replace(positions=m.positions.copy()), 30)
    wobble = np.abs(plain.positions[1300:1450, 0, 0] - low.positions[1300:1450, 0, 0]).max()
    assert wobble > 5e-3  # without the low-pass the tremor aliases (0.01 amplitude)
    assert np.array_equal(low.positions, ref.positions)


def test_speed_and_resample_frame_counts_and_rates():
    m = random_motion(1, 121, fps=60)
    assert speed(m, 2).n_frames == 121 and speed(m, 2).fps == pytest.approx(120)
    assert speed(m, 2, fps="same").n_frames == 61 and speed(m, 0.5, fps="same").n_frames == 241
    assert speed(m, 3, fps="same").frame_time == m.frame_time
    at = speed(m, 2, fps=30)  # twice as fast, sampled at 30 fps: one frame in four
    assert at.n_frames == 31 and at.fps == pytest.approx(30)
    assert max_angle_deg(at.rotations, speed(m, 2, fps="same").rotations[::2]) < 1.0
    r = resample(m, 24)
    assert r.n_frames == 49 and r.fps == pytest.approx(24)
    assert r.duration == pytest.approx(m.duration)
    same = speed(m, 1, fps="same")
    assert max_angle_deg(same.rotations, m.rotations) < 1e-6


def test_reverse_is_exact():
    m = random_motion(2, 50)
    r = reverse(m)
    assert np.array_equal(r.rotations, m.rotations[::-1])
    assert np.array_equal(reverse(r).positions, m.positions)


def test_timewarp_hits_its_keys_and_is_monotone():
    m = random_motion(3, 200)
    out = timewarp(m, [(50, 80), (120, 130)], lowpass=True)
    assert out.n_frames == 130 + (199 - 120) + 1
    assert max_angle_deg(out.rotations[80], m.rotations[50]) < 1e-9
    # (source frames 50 to 120 play 1.4 times as fast: low-passed there, the key's pose by 5e-9 degrees)
    assert max_angle_deg(out.rotations[130], m.rotations[120]) < 1e-7
    exact = timewarp(m, [(50, 80), (120, 130)], lowpass=False)
    assert max_angle_deg(exact.rotations[130], m.rotations[120]) < 1e-9
    assert max_angle_deg(out.rotations[-1], m.rotations[-1]) < 1e-9
    # the identity map gives the motion back
    same = timewarp(m, [(100, 100)])
    assert max_angle_deg(same.rotations, m.rotations) < 1e-6


def test_timewarp_with_lowpass_filters_where_it_runs_faster():
    m = random_motion(3, 3000, fps=120)
    t = np.arange(m.n_frames) / m.fps
    pos = m.positions.copy()
    pos[:, 0, 0] += 0.01 * np.sin(2 * np.pi * 50 * t)  # a 50 Hz tremor: read 4 times as fast, it aliases
    shaky = m.replace(positions=pos)
    keys = [(500, 500), (2500, 1000)]  # rate 1, then 4 (PCHIP: a smooth ramp between), then 1 again
    out, plain = timewarp(shaky, keys, lowpass=True), timewarp(shaky, keys)
    clean = timewarp(m, keys, lowpass=True)
    fast = slice(600, 900)
    assert np.abs(plain.positions[fast, 0, 0] - clean.positions[fast, 0, 0]).max() > 5e-3
    assert np.abs(out.positions[fast, 0, 0] - clean.positions[fast, 0, 0]).max() < 1e-6
    # where the map runs at normal speed nothing is filtered
    assert max_angle_deg(out.rotations[:400], plain.rotations[:400]) < 1e-9
    # the filter fades in and out with the rate: no frame steps further than the unfiltered output's do
    assert np.abs(np.diff(out.positions, axis=0)).max() <= np.abs(np.diff(plain.positions, axis=0)).max()
    # a smooth motion comes through untouched
    smooth = random_motion(5, 3000, fps=120, max_hz=1.0)
    untouched = timewarp(smooth, keys, lowpass=False).rotations
    assert max_angle_deg(timewarp(smooth, keys, lowpass=True).rotations, untouched) < 1e-6
    # a straight map at rate 2 is speed 2 at the same frame rate (away from the ends' filter transients)
    # (PCHIP is straight up to the key at 1000; the end's slope of 1 bends it after)
    line = timewarp(m, [(1000, 500), (2000, 1000), (2998, 1499)], lowpass=True)
    ref = speed(m, 2, fps="same")
    assert max_angle_deg(line.rotations[100:900], ref.rotations[100:900]) < 1e-6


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
    (lambda m: speed(m, 2, fps=0), "--fps must be a positive frame rate in frames per second, or same"),
    (lambda m: speed(m, 2, fps="fast"), "--fps must be a positive frame rate in frames per second, or same"),
    (lambda m: timewarp(m, [(50, 40), (60, 30)]), "source and target times must both increase"),
    (lambda m: timewarp(m, [(500, 40)]), "the source time must be a frame in 0..99"),
    (lambda m: timewarp(m, []), "--key is needed"),
    (lambda m: speed(m, 1e-6, fps="same"), "would have 99,000,001 frames"),
    (lambda m: resample(m, 1e300), "at most 10,000,000 frames and 2 GiB"),
    (lambda m: timewarp(m, [(50, 1e12)]), "timewarp to 1e+12 frames would have"),
])
def test_bad_values_are_usage_errors(call, needle):
    with pytest.raises(UsageError) as e:
        call(random_motion(5, 100))
    assert needle in str(e.value) and "\n" not in str(e.value)


def test_times_in_frames_or_seconds():
    from mocap.edit.times import parse_time

    assert parse_time("120", 1 / 60, "--at") == 120 and parse_time("2.5s", 1 / 60, "--at") == 150
    assert parse_time("0.21s", 1 / 100, "--key", fractional=True) == pytest.approx(21.0)
    assert parse_time("12.5", 1 / 60, "--key", fractional=True) == 12.5
    for bad, needle in (("abc", "must be frames (120) or seconds"), ("1e400s", "must be a finite time"),
                        ("99999999999999999999", "frames away: at most 10,000,000,000 frames"),
                        (True, "must be frames")):
        with pytest.raises(UsageError) as e:
            parse_time(bad, 1 / 60, "--window")
        assert needle in str(e.value), (bad, str(e.value))

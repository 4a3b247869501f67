"""Filters on motions (rotations in the log space around a local mean, positions) and on marker
trajectories with gaps; the fast kernels against mocap.rotations."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from test_edit_support import humanoid, random_motion, real_takes

from mocap.edit import _kernels as K
from mocap.edit import (
    butterworth,
    filter_markers,
    gaussian,
    median,
    resample,
    savgol,
    signals,
    speed,
    timewarp,
)
from mocap.edit.filters import butterworth_rows
from mocap.edit.interpolate import sample, sample_lowpassed
from mocap.edit.markers import contiguous_runs
from mocap.errors import UsageError
from mocap.motion import Motion
from mocap.rotations import (
    quat_angle,
    quat_conj,
    quat_exp,
    quat_from_axis_angle,
    quat_log,
    quat_mul,
    quat_normalize,
)

SETTINGS = settings(max_examples=20, deadline=None)
FILTERS = {
    "butterworth": lambda m: butterworth(m, min(6.0, 0.4 * m.fps)),
    "savgol": lambda m: savgol(m, 9 if m.n_frames >= 9 else (m.n_frames - 1) // 2 * 2 + 1, 2),
    "gaussian": lambda m: gaussian(m, 2.0),
    "median": lambda m: median(m, 5),
}


@SETTINGS
@given(seed=st.integers(0, 10_000), n=st.integers(5, 200), name=st.sampled_from(sorted(FILTERS)))
def test_constant_motion_is_unchanged(seed, n, name):
    m = random_motion(seed, 1)
    const = m.replace(rotations=np.repeat(m.rotations, n, axis=0), positions=np.repeat(m.positions, n, 0))
    out = FILTERS[name](const)
    assert np.abs(out.rotations - const.rotations).max() <= 1e-12
    assert np.abs(out.positions - const.positions).max() <= 1e-12


@SETTINGS
@given(seed=st.integers(0, 10_000), n=st.integers(10, 300), name=st.sampled_from(sorted(FILTERS)))
def test_filtered_quaternions_are_unit_and_close(seed, n, name):
    m = random_motion(seed, n, max_hz=2.0)
    noisy = m.replace(rotations=quat_mul(m.rotations, quat_exp(np.random.default_rng(seed).normal(
        size=m.rotations.shape[:2] + (3,)) * 0.02)))
    out = FILTERS[name](noisy)
    assert np.abs(np.linalg.norm(out.rotations, axis=-1) - 1).max() < 1e-12
    assert np.degrees(quat_angle(out.rotations, m.rotations)).max() < 12.0


def _tremor_motion(fps=600.0, seconds=2.0, tremor_hz=60.0):
    t = np.arange(int(fps * seconds)) / fps
    sk = humanoid()
    j = sk.n_joints
    axes = np.random.default_rng(0).normal(size=(j, 3))
    base = quat_from_axis_angle(axes, 1.5 * np.sin(2 * np.pi * 0.4 * t)[:, None] + np.arange(j))  # big, slow
    tremor = quat_from_axis_angle(np.array([1.0, 0, 0]), 0.05 * np.sin(2 * np.pi * tremor_hz * t))[:, None]
    pos = np.zeros((t.size, 1, 3))
    pos[:, 0, 0] = 1.3 * t + 0.01 * np.sin(2 * np.pi * tremor_hz * t)
    return Motion(sk, quat_mul(base, tremor), pos, 1 / fps), base, 1.3 * t


def _amplitude_at(signal: np.ndarray, fps: float, hz: float) -> np.ndarray:
    """Amplitude of the ``hz`` component of each column of ``signal`` (frames first), Hann-windowed."""
    win = np.hanning(signal.shape[0]).reshape((-1,) + (1,) * (signal.ndim - 1))
    spec = np.abs(np.fft.rfft(signal * win, axis=0))
    return spec[np.argmin(np.abs(np.fft.rfftfreq(signal.shape[0], 1 / fps) - hz))]


@pytest.mark.parametrize("seconds", [2.0, 6.0])  # 6 s: long enough for the frequency-domain filter
def test_butterworth_6hz_removes_a_60hz_tremor_by_40db(seconds):
    m, base, line = _tremor_motion(seconds=seconds)
    out = butterworth(m, 6.0, order=4)
    mid = slice(120, -120)  # away from the ends, which keep their values (odd reflection)
    # rotations: the 60 Hz component of every joint's rotation relative to the slow motion
    before = _amplitude_at(quat_log(quat_mul(quat_conj(base[mid]), m.rotations[mid])), 600, 60)
    after = _amplitude_at(quat_log(quat_mul(quat_conj(base[mid]), out.rotations[mid])), 600, 60)
    gain = np.linalg.norm(after, axis=-1) / np.linalg.norm(before, axis=-1)
    assert np.all(20 * np.log10(gain) <= -40)
    # what is left is the slow motion, up to the tremor's second-order (rectified) part, a^2 / 4
    assert np.degrees(quat_angle(out.rotations[mid], base[mid])).max() < np.degrees(0.05**2 / 4) * 1.5
    # positions: the 60 Hz component, and the deviation from the line away from the ends' transients
    wiggle = m.positions[mid, 0, 0] - line[mid]
    rest = out.positions[mid, 0, 0] - line[mid]
    assert 20 * np.log10(_amplitude_at(rest, 600, 60) / _amplitude_at(wiggle, 600, 60)) <= -40
    assert np.abs(rest[200:-200]).max() <= 0.01 * 10 ** (-40 / 20)


def test_filters_preserve_slow_motion_and_straight_lines():
    m, base, line = _tremor_motion(tremor_hz=60.0)
    slow = m.replace(rotations=base)
    for name, fn in FILTERS.items():
        out = fn(slow)
        assert np.degrees(quat_angle(out.rotations, base)).max() < 0.5, name
    clean = m.replace(positions=np.stack([line, 0 * line, 0.9 + 0 * line], -1)[:, None])
    for name, fn in FILTERS.items():
        assert np.allclose(fn(clean).positions, clean.positions, atol=1e-9), name


def test_median_removes_spikes_and_keeps_the_rest():
    m = random_motion(4, 200)
    spiky = m.rotations.copy()
    spiky[[50, 120], 4] = quat_mul(spiky[[50, 120], 4], quat_from_axis_angle(np.array([0, 1.0, 0]), 1.0))
    pos = m.positions.copy()
    pos[80, 0, 2] += 0.5
    out = median(m.replace(rotations=spiky, positions=pos), 5)
    assert np.degrees(quat_angle(out.rotations[[50, 120], 4], m.rotations[[50, 120], 4])).max() < 5.0  # of 57
    assert abs(out.positions[80, 0, 2] - m.positions[80, 0, 2]) < 0.02
    ok = np.ones(200, bool)
    ok[[50, 120]] = False
    assert np.degrees(quat_angle(out.rotations[ok], m.rotations[ok])).max() < 1.0


def test_joint_and_channel_selection():
    m = random_motion(5, 100)
    out = butterworth(m, 3.0, joints=["LeftArm"], channels="rotations")
    j = m.skeleton.index("LeftArm")
    others = [i for i in range(m.skeleton.n_joints) if i != j]
    assert np.array_equal(out.rotations[:, others], m.rotations[:, others])
    assert np.array_equal(out.positions, m.positions)
    assert not np.array_equal(out.rotations[:, j], m.rotations[:, j])


def test_filters_on_real_takes_are_gentle():
    for name, m in real_takes():
        out = butterworth(m, 12.0)
        assert np.abs(np.linalg.norm(out.rotations, axis=-1) - 1).max() < 1e-12
        assert np.degrees(quat_angle(out.rotations, m.rotations)).max() < 25.0, name
        assert np.percentile(np.degrees(quat_angle(out.rotations, m.rotations)), 99) < 2.0, name


@pytest.mark.parametrize("call,needle", [
    (lambda m: butterworth(m, 40.0), "--cutoff must be a frequency in Hz between 0 and 30"),
    (lambda m: butterworth(m, 0.0), "--cutoff must be a frequency in Hz between 0 and 30"),
    (lambda m: butterworth(m, 5.0, order=0), "--order must be a whole number from 1 to 8"),
    (lambda m: savgol(m, 4), "--window must be an odd number of frames"),
    (lambda m: savgol(m, 501), "--window must be an odd number of frames from 5 to 99"),
    (lambda m: gaussian(m, -1), "--sigma must be a positive number"),
    (lambda m: median(m, 5, threshold=-1), "--threshold must be a number >= 0"),
    (lambda m: butterworth(m, 5.0, joints=["Tail"]), "--joints: no joint named 'Tail'"),
    (lambda m: butterworth(m, 5.0, channels="angles"), "--channels must be one of all, rotations, positions"),
])
def test_bad_filter_options_are_usage_errors(call, needle):
    with pytest.raises(UsageError) as e:
        call(random_motion(6, 100))
    assert needle in str(e.value) and "\n" not in str(e.value)


# ------------------------------------------------------------------------------------------------ markers


def test_contiguous_runs():
    assert contiguous_runs(np.array([1, 1, 0, 1, 0, 0, 1, 1, 1], bool)) == [(0, 2), (3, 4), (6, 9)]
    assert contiguous_runs(np.zeros(3, bool)) == []


@SETTINGS
@given(seed=st.integers(0, 10_000), method=st.sampled_from(["butterworth", "savgol", "gaussian", "median"]))
def test_marker_filters_never_reach_across_a_gap(seed, method):
    rng = np.random.default_rng(seed)
    f, n = 300, 4
    t = np.arange(f) / 100.0
    x = np.stack([np.sin(2 * np.pi * rng.uniform(0.2, 1.0) * t + p) for p in rng.uniform(0, 6, 3 * n)], -1)
    x = x.reshape(f, n, 3)
    gaps = x + rng.normal(0, 0.002, (f, n, 3))
    for m in range(n):
        a = int(rng.integers(20, 250))
        gaps[a:a + int(rng.integers(1, 30)), m] = np.nan
    gaps[100, 0, 1] = np.nan  # one missing coordinate makes the whole sample a gap
    params = {"butterworth": dict(cutoff=8.0), "savgol": dict(window=11, polyorder=2),
              "gaussian": dict(sigma=2.0), "median": dict(window=5)}[method]
    out = filter_markers(gaps, 100.0, method, **params)
    seen = np.isfinite(gaps).all(axis=2)
    assert np.array_equal(np.isfinite(out).all(axis=2), seen)
    # a run filtered alone gives the same result: nothing on the other side of a gap matters
    for m in range(n):
        for a, b in contiguous_runs(seen[:, m]):
            alone = filter_markers(gaps[a:b, m:m + 1], 100.0, method, **params)
            assert np.allclose(out[a:b, m], alone[:, 0], atol=1e-12, equal_nan=True)
    # the filter does filter: less frame-to-frame roughness (second differences)
    if method != "median":
        assert np.nanstd(np.diff(out, 2, axis=0)) < 0.5 * np.nanstd(np.diff(gaps, 2, axis=0))


@settings(max_examples=15, deadline=None)
@given(seed=st.integers(0, 10_000), case=st.sampled_from([
    ("butterworth", dict(cutoff=6.0)), ("butterworth", dict(cutoff=40.0, order=2)),
    ("savgol", dict(window=11, polyorder=3)), ("savgol", dict(window=31, polyorder=2)),
    ("gaussian", dict(sigma=2.0)), ("median", dict(window=5)), ("median", dict(window=7, threshold=0.0))]))
def test_marker_runs_filtered_together_match_a_run_at_a_time(seed, case):
    # runs of similar length share rows (each with its own end padding): the same as filtering each run
    # length on its own, the way before (markers._by_length), to 1e-13 of a signal of a few units
    from mocap.edit import markers as mk

    method, params = case
    rng = np.random.default_rng(seed)
    f, m = int(rng.integers(50, 3000)), int(rng.integers(1, 8))
    t = np.arange(f) / 120.0
    x = (np.sin(2 * np.pi * rng.uniform(0.2, 5, (1, m, 3)) * t[:, None, None] + rng.uniform(0, 6, (1, m, 3)))
         + 0.01 * rng.normal(size=(f, m, 3)) + 3 * rng.normal(size=(1, m, 3)))
    for j in range(m):
        for _ in range(int(rng.integers(0, 15))):
            a = int(rng.integers(0, f))
            x[a:a + int(rng.integers(1, 40)), j, int(rng.integers(0, 3))] = np.nan
    out = filter_markers(x, 120.0, method, **params)
    ref = np.array(x)
    fn, _, _ = mk._row_filter(method, 120.0, params)
    seen = np.isfinite(ref).all(axis=2)
    ref[~seen] = np.nan
    mk._by_length(ref, *mk.run_table(seen), fn)
    assert np.array_equal(np.isnan(out), np.isnan(ref))
    assert np.allclose(out, ref, atol=1e-13, rtol=0, equal_nan=True)


def test_marker_filter_errors_and_constant():
    x = np.ones((50, 2, 3))
    assert np.allclose(filter_markers(x, 100.0, "butterworth", cutoff=10.0), x, atol=1e-12, rtol=0)
    with pytest.raises(UsageError, match="--cutoff must be a frequency in Hz between 0 and 50"):
        filter_markers(x, 100.0, "butterworth", cutoff=60.0)
    with pytest.raises(UsageError, match="shape \\(frames, markers, 3\\)"):
        filter_markers(np.ones((5, 3)), 100.0, "gaussian", sigma=1.0)
    with pytest.raises(UsageError, match="--cutoff 1e-300 Hz is too low: at least 0.0001 Hz"):
        filter_markers(x, 100.0, "butterworth", cutoff=1e-300)


# ------------------------------------------------------------------------------------------------ kernels


def test_kernels_match_mocap_rotations():
    rng = np.random.default_rng(0)
    q = quat_normalize(rng.normal(size=(5000, 4)))
    m = quat_normalize(rng.normal(size=(5000, 4)))
    tiny = quat_normalize(np.concatenate([np.ones((100, 1)), rng.normal(size=(100, 3)) * 1e-5], 1))
    q, m = np.concatenate([q, tiny]), np.concatenate([m, quat_normalize(tiny + 1e-7)])
    r = K.log_residual(m.T.copy(), q.T.copy()).T
    assert np.abs(r - quat_log(quat_mul(quat_conj(m), q))).max() < 1e-12
    back = K.apply_residual(m.T.copy(), r.T.copy()).T
    assert np.abs(np.abs(np.sum(back * q, axis=1)) - 1).max() < 1e-12
    big = rng.normal(size=(100, 3)) * 2.0  # beyond pi, as a filter may overshoot
    assert np.abs(np.abs(np.sum(K.apply_residual(m[:100].T.copy(), big.T.copy()).T
                                * quat_mul(m[:100], quat_exp(big)), axis=1)) - 1).max() < 1e-12


def test_kernels_take_component_major_views():
    # (J, 4, F) rows seen as (4, J, F), as the filters lay them out: the same as the flat (4, n) layout
    rng = np.random.default_rng(1)

    def rows(a):  # (J, F, 4) -> contiguous (J, 4, F) -> the (4, J, F) view
        return np.ascontiguousarray(a.transpose(0, 2, 1)).transpose(1, 0, 2)

    q = rows(quat_normalize(rng.normal(size=(3, 700, 4))))
    m = rows(quat_normalize(rng.normal(size=(3, 700, 4))))
    r = np.empty((3, 3, 700)).transpose(1, 0, 2)  # a strided output view too
    K.log_residual(m, q, r)
    flat = K.log_residual(m.reshape(4, -1), q.reshape(4, -1))
    assert np.array_equal(r.reshape(3, -1), flat)
    ref = quat_log(quat_mul(quat_conj(m.transpose(1, 2, 0)), q.transpose(1, 2, 0)))  # (J, F, 3)
    assert np.abs(r.transpose(1, 2, 0) - ref).max() < 1e-12
    back = K.apply_residual(m, r)
    assert np.array_equal(back.reshape(4, -1), K.apply_residual(m.reshape(4, -1), flat))


# ------------------------------------------------------------------------------ frequency-domain filters


@pytest.mark.parametrize("order", [1, 2, 3, 4, 8])
@pytest.mark.parametrize("fps,cutoff", [(120.0, 6.0), (120.0, 18.0), (120.0, 54.0), (30.0, 14.0),
                                        (600.0, 6.0), (100.0, 0.5)])
def test_fft_butterworth_matches_sosfiltfilt(order, fps, cutoff):
    rng = np.random.default_rng(order)
    pad = signals.butterworth_pad(fps, cutoff, order)
    n = max(signals._FFT_MIN, pad + 1) + int(rng.integers(0, 500))
    t = np.arange(n) / fps
    # an offset, a trend, a random walk and content up to the Nyquist frequency
    x = (250.0 + 3.0 * t + np.cumsum(rng.normal(size=(5, n)), axis=-1) * 0.1
         + np.sin(2 * np.pi * 0.45 * fps * t + rng.uniform(0, 6, (5, 1))))
    fast = signals.butterworth(x, fps, cutoff, order)
    ref = signals.butterworth_sos(x, fps, cutoff, order)
    tol = 1e-11 * np.abs(x).max()  # what rounding in the FFT leaves, far below any filter error
    assert np.abs(fast - ref).max() <= tol
    assert np.abs(fast[:, :pad] - ref[:, :pad]).max() <= tol  # at the ends too
    assert np.abs(fast[:, -pad:] - ref[:, -pad:]).max() <= tol


def test_butterworth_gain_is_sosfreqz():
    from scipy.signal import butter, sosfreqz

    for order, fps, cutoff in [(1, 120.0, 6.0), (4, 120.0, 6.0), (8, 120.0, 54.0), (8, 30.0, 2.0)]:
        n_fft = 1000
        gain = signals.butterworth_gain2(n_fft, fps, cutoff, order)
        _, h = sosfreqz(butter(order, cutoff, fs=fps, output="sos"), worN=np.arange(n_fft // 2 + 1),
                        fs=n_fft)
        assert np.abs(gain - np.abs(h) ** 2).max() < 1e-12


def test_fft_filter_keeps_a_constant_exactly():
    x = np.full((3, 5000), 0.123456789)
    assert np.array_equal(signals.butterworth(x, 120.0, 6.0, 4), x)


def test_fast_despike_is_the_selection_despike(monkeypatch):
    rng = np.random.default_rng(3)
    for window in (3, 5):
        for n in (3, 4, 6, 61, 5000):
            x = np.cumsum(rng.normal(size=(4, n)), axis=-1)
            x[:, ::7] += rng.normal(size=x[:, ::7].shape) * 5  # spikes
            x[:, 1::5] = np.round(x[:, 1::5])  # and ties
            fast = signals.despike(x, window, 3.0)
            with monkeypatch.context() as mp:
                mp.setattr(signals, "_SORT_NETWORK", {})  # the generic selection networks
                ref = signals.despike(x, window, 3.0)
            assert np.array_equal(fast, ref)


def test_fused_lowpass_resampling_is_filter_then_sample():
    m = random_motion(7, 3000, fps=120.0, max_hz=20.0)
    rot = m.rotations.copy()
    rot[:, 2] = rot[0, 2]  # a still joint
    rot[1500:, 3] *= -1  # a sign flip
    m = m.replace(rotations=rot)
    for step in (1.5, 1.2, 2.0):
        src = np.arange(int((m.n_frames - 1) / step) + 1) * step
        cutoff = 0.9 * m.fps / (2 * step)
        ref = sample(butterworth(m, cutoff, order=8), src, m.frame_time, "cubic")
        fn, window = butterworth_rows(m.fps, cutoff, 8)
        got = sample_lowpassed(m, src, m.frame_time, fn, window)
        assert np.abs(got.rotations - ref.rotations).max() <= 1e-15
        assert np.abs(got.positions - ref.positions).max() <= 1e-15
    assert speed(m, 1.5, fps="same").n_frames == 2000 and resample(m, 100).n_frames == 2500


# ------------------------------------------------------------------------------------ compiled kernels


def _flipped_spiky(seed: int, n: int) -> Motion:
    """A random motion with quaternion sign flips (continuity has work) and position spikes (despiking
    has work), a constant joint and a few frames' worth of pi-size rotations (the far-centre path)."""
    m = random_motion(seed, n)
    rng = np.random.default_rng(seed)
    rot, pos = m.rotations.copy(), m.positions.copy()
    rot[rng.random(rot.shape[:2]) < 0.05] *= -1
    rot[:, 2] = quat_normalize(np.array([0.3, 0.1, -0.2, 0.9]))  # a constant joint
    spin = quat_from_axis_angle(np.array([0.0, 0.0, 1.0]), np.linspace(0, 40 * np.pi, n))
    rot[:, 3] = spin  # a fast spin: far from its local mean
    pos[rng.random(pos.shape) < 0.01] += 0.3
    return m.replace(rotations=rot, positions=pos)


_COMPILED_CASES = {
    "butterworth": lambda m: butterworth(m, 6.0),
    "butterworth joints": lambda m: butterworth(m, 6.0, joints=[m.skeleton.names[1], m.skeleton.names[3]]),
    "savgol": lambda m: savgol(m, 11, 3),
    "gaussian": lambda m: gaussian(m, 2.0),
    "median 5": lambda m: median(m, 5),
    "median 3": lambda m: median(m, 3, 2.0),
    "median plain": lambda m: median(m, 5, 0.0),
    "speed 1.5": lambda m: speed(m, 1.5, fps="same"),
    "speed 0.5": lambda m: speed(m, 0.5, fps="same"),
    "speed 0.5 slerp": lambda m: speed(m, 0.5, "slerp", fps="same"),
    "resample 60 to 40": lambda m: resample(m, 40),
    "resample 60 to 40 no low-pass": lambda m: resample(m, 40, lowpass=False),
    "timewarp, rate up to 3, low-passed": lambda m: timewarp(m, [(m.n_frames // 2, m.n_frames // 4)],
                                                              lowpass=True),
}


@pytest.mark.skipif(K.jit() is None, reason="numba kernels unavailable (MOCAP_NUMBA=0 or no numba)")
@pytest.mark.parametrize("name", sorted(_COMPILED_CASES))
@pytest.mark.parametrize("n", [40, 1500])  # 1500: the frequency-domain Butterworth
def test_compiled_kernels_match_the_numpy_code(name, n, monkeypatch):
    m = _flipped_spiky(3, n)
    fast = _COMPILED_CASES[name](m)
    monkeypatch.setattr(K, "_JIT_MODULE", False)  # the numpy code
    ref = _COMPILED_CASES[name](m)
    assert fast.n_frames == ref.n_frames
    assert np.abs(fast.rotations - ref.rotations).max() < 1e-12, name
    assert np.abs(np.linalg.norm(fast.rotations, axis=-1) - 1).max() < 1e-12
    if name.startswith("median"):  # the same comparisons: bit for bit
        assert np.array_equal(fast.positions, ref.positions), name
    else:
        assert np.abs(fast.positions - ref.positions).max() < 1e-12, name
    if not name.startswith("timewarp"):  # (its levels are sampled from parts of the take: the spline's
        # solve over a part rounds a constant joint differently in LAPACK and in the kernel, by 1e-16)
        assert np.array_equal(fast.rotations[:, 2], ref.rotations[:, 2])  # the constant joint, exactly


@pytest.mark.skipif(K.jit() is None, reason="numba kernels unavailable (MOCAP_NUMBA=0 or no numba)")
def test_compiled_median_and_box_rows():
    rng = np.random.default_rng(4)
    x = np.cumsum(rng.normal(size=(7, 900)), axis=1)
    x[:, ::37] += 20.0
    jit = K.jit()
    for w in (3, 5):
        xp = np.ascontiguousarray(K.odd_pad(x, w // 2))
        out = np.empty_like(x)
        jit.despike_rows(xp, w, 3.0 * 1.4826, out)
        assert np.array_equal(out, signals._unflat(signals._despike_sorted(xp.reshape(-1), w, 3.0),
                                                   x.shape[:-1], x.shape[1] + w - 1, x.shape[1]))
        jit.median_rows(xp, w, out)
        assert np.array_equal(out, signals._unflat(signals._window_median(xp.reshape(-1), w),
                                                   x.shape[:-1], x.shape[1] + w - 1, x.shape[1]))
    from mocap.edit.filters import _box3

    for w in (2, 3, 40, 899, 2000):  # even and odd windows, and wider than the rows
        out = np.empty_like(x)
        jit.box3_rows(x, w, out)
        assert np.abs(out - _box3(x, w)).max() < 1e-12 * np.abs(x).max()

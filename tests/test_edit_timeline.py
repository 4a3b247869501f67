"""cut, copy, paste, concat, loop: exact splits and joins, ground alignment, seams without pops, errors."""

from __future__ import annotations

import warnings
from unittest import mock

import numpy as np
import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as st
from test_edit_support import humanoid, max_angle_deg, random_motion, real_takes

import mocap.edit.timeline as timeline
from mocap.edit import concat, copy, cut, loop, paste
from mocap.edit.blend import crossfade, ease_weights, joint_speeds, seam_weights
from mocap.edit.rigid import ground_pose, reference_joint
from mocap.errors import MocapError, MocapWarning, UsageError
from mocap.kinematics import forward_kinematics
from mocap.motion import Motion

SETTINGS = settings(max_examples=25, deadline=None)


def _speeds(m: Motion) -> np.ndarray:
    return joint_speeds(m.skeleton, m.rotations, m.positions, m.frame_time)


def _seam_spy():
    """Patch that records the calls of concat / loop to seam_weights (the windows they cross-fade)."""
    return mock.patch.object(timeline, "seam_weights", wraps=seam_weights)


def _fade_bounds(call) -> tuple[float, float, float, float]:
    """For one seam_weights call (its window): (the limit it was given, the peak joint speed of the plain
    smoothstep fade, the smallest peak of any fade whose weights lie on the grid 0, 1/23, ..., 1 (brute force
    over all monotone paths: an achievable peak; seam_weights' search starts from this grid, so where this
    is above the limit its peak is no higher), a lower bound on the peak of any fade (some joint goes from
    clip a's pose at the window's first frame to clip b's at its last in N frame steps))."""
    sk, ra, pa, rb, pb, ft, limit = call.args
    n = ra.shape[0] - 1
    rot, pos = crossfade(ra, pa, rb, pb, ease_weights(n))
    smooth = float(joint_speeds(sk, rot, pos, ft).max())
    grid = np.linspace(0.0, 1.0, 24)
    wp = np.stack([forward_kinematics(sk, *crossfade(ra, pa, rb, pb, np.full(n + 1, g)))[1] for g in grid], 1)
    best = np.where(grid == 0.0, 0.0, np.inf)  # (G,) smallest peak so far of a path ending at each weight
    later = grid[None, :] >= grid[:, None]  # from weight i to weight k
    for t in range(n):
        step = np.linalg.norm(wp[t + 1][None] - wp[t][:, None], axis=-1).max(-1) / ft  # (G from, G to)
        best = np.where(later, np.maximum(best[:, None], step), np.inf).min(axis=0)
    ends = forward_kinematics(sk, np.stack([ra[0], rb[-1]]), np.stack([pa[0], pb[-1]]))[1]
    lower = float(np.linalg.norm(ends[1] - ends[0], axis=-1).max()) / (n * ft)
    return float(limit), smooth, float(best[-1]), lower


@SETTINGS
@given(seed=st.integers(0, 10_000), n=st.integers(2, 150), data=st.data())
def test_cut_then_concat_is_exact(seed, n, data):
    m = random_motion(seed, n)
    k = data.draw(st.integers(0, n - 1))
    back = concat(cut(m, 0, k), cut(m, k))
    assert back.n_frames == n
    assert np.array_equal(back.rotations, m.rotations) and np.array_equal(back.positions, m.positions)


def test_cut_then_concat_is_exact_on_real_takes():
    for name, m in real_takes():
        for k in (0, 1, m.n_frames // 3, m.n_frames - 1):
            back = concat(cut(m, 0, k), cut(m, k))
            assert np.array_equal(back.rotations, m.rotations), name
            assert np.array_equal(back.positions, m.positions), name
        pieces = [cut(m, a, b) for a, b in ((0, 50), (50, 51), (51, m.n_frames - 1))]
        assert np.array_equal(concat(*pieces).rotations, m.rotations)


def test_cut_keeps_an_inclusive_range():
    m = random_motion(1, 100)
    c = cut(m, 10, 20)
    assert c.n_frames == 11 and np.array_equal(c.rotations, m.rotations[10:21])
    assert c.duration == pytest.approx(10 * m.frame_time)
    c.rotations[:] = 0  # a copy: the input is untouched
    assert np.all(m.rotations[10:21, :, 0] != 0) or np.any(m.rotations[10:21] != 0)


@SETTINGS
@given(seed=st.integers(0, 10_000), blend=st.integers(0, 20))
def test_concat_aligns_the_clip_on_the_ground(seed, blend):
    a = random_motion(seed, 80)
    b = random_motion(seed + 1, 90)
    out = concat(a, b, blend=blend)
    assert out.n_frames == a.n_frames + b.n_frames - 1 - blend
    ref = reference_joint(a)
    # B's frame that plays when A ends (frame `blend` of B) lands where A ends: position and heading.
    pa, ha = ground_pose(a, a.n_frames - 1, ref)
    po, ho = ground_pose(out, a.n_frames - 1, ref)
    assert np.allclose(po, pa, atol=1e-9)
    assert np.isclose(np.angle(np.exp(1j * (ho - ha))), 0, atol=1e-9)
    # heights and joint angles of B are kept after the seam
    tail = out.rotations[a.n_frames:]
    assert max_angle_deg(tail[:, 1:], b.rotations[blend + 1:, 1:]) < 1e-9
    assert np.allclose(out.positions[a.n_frames:, 0, 2], b.positions[blend + 1:, 0, 2], atol=1e-12)
    # frames before the window are A's, bit for bit
    k = a.n_frames - 1 - blend
    assert np.array_equal(out.rotations[:k], a.rotations[:k])


def test_concat_without_alignment_keeps_the_clip_in_place():
    a, b = random_motion(3, 50), random_motion(4, 50)
    out = concat(a, b, align=False)
    assert np.array_equal(out.rotations[49:], b.rotations) and np.array_equal(out.positions[49:], b.positions)


@SETTINGS
@given(seed=st.integers(0, 10_000), k=st.integers(50, 100), gap=st.integers(0, 60), blend=st.integers(24, 48))
# no fade of these 26 frames can stay under the clips' speed: every one peaks at 1.0002 x it or more (a grid
# search with a bound on what rounding the weights to the grid changes). seam_weights: 1.017 x (it was 1.09 x)
@example(seed=6890, k=71, gap=52, blend=26)
def test_blended_seam_is_no_faster_than_the_clips(seed, k, gap, blend):
    # blends of 0.4 to 0.8 s between two parts of a take (shorter fades between distant poses cannot
    # both finish in time and stay under the clips' speed; even these, rarely: 7 in a scan of 15,000
    # draws, 6 of them shown to be, where the seam may be no faster than the best fade on a grid)
    m = random_motion(seed, 260, max_hz=1.5)
    a, b = cut(m, 0, k), cut(m, k + gap)
    with _seam_spy() as spy:
        out = concat(a, b, blend=blend)
    limit = max(_speeds(a).max(), _speeds(b).max())
    window = _speeds(out)[a.n_frames - 2 - blend:a.n_frames]
    given, smooth, reachable, _ = _fade_bounds(spy.call_args)
    assert given <= limit
    assert window.max() <= max(limit, min(smooth, reachable)) * (1 + 1e-9)


def test_blended_seams_of_real_takes_are_no_faster_than_the_clips():
    takes = real_takes()
    for na, a in takes:
        for nb, b in takes:
            n = int(round(0.5 * a.fps))
            out = concat(a, b, blend=n)
            limit = max(_speeds(a).max(), _speeds(b).max())
            window = _speeds(out)[a.n_frames - 2 - n:a.n_frames]
            assert window.max() <= limit * (1 + 1e-9), (na, nb)
        looped = loop(a, int(round(0.33 * a.fps)))
        twice = concat(looped, looped)
        assert _speeds(twice).max() <= _speeds(a).max() * (1 + 1e-9), na


@SETTINGS
@given(seed=st.integers(0, 10_000), n=st.integers(60, 200), data=st.data())
def test_loop_is_cyclic(seed, n, data):
    m = random_motion(seed, n)
    blend = data.draw(st.integers(24, (n - 1) // 2))  # fades of 0.4 s or more
    with _seam_spy() as spy:
        out = loop(m, blend)
    assert out.n_frames == n - blend
    # the last frame is the first frame's pose (joints below the root), the take moved by one cycle
    assert max_angle_deg(out.rotations[-1, 1:], out.rotations[0, 1:]) < 1e-9
    assert np.allclose(out.positions[-1, 0, 2], out.positions[0, 0, 2], atol=1e-12)
    # played back to back there is no pop: even from a clip that is not cyclic at all. Its end and start
    # can be too far apart to fade in `blend` frames under the clip's speed (typically not: p99 1.09 x in a
    # scan); then the fade is no faster than the plain smoothstep fade, nor than the best fade on a grid.
    twice = concat(out, out)
    assert twice.n_frames == 2 * out.n_frames - 1
    limit, peak = _speeds(m).max(), _speeds(twice).max()
    given, smooth, reachable, lower = _fade_bounds(spy.call_args)
    assert given <= limit
    assert peak <= max(limit, min(smooth, reachable)) * (1 + 1e-9)
    assert peak >= lower * (1 - 1e-9)


@SETTINGS
@given(seed=st.integers(0, 10_000), period=st.integers(60, 150), blend=st.integers(12, 40))
# the clip's own motion at the start of the fade is at the limit: seam_weights' rounds used to oscillate
# there (a frame held back to step 0 measured no fade, was let go the next round) and overshot by 1.3e-4
@example(seed=115, period=115, blend=12)
def test_loop_of_a_roughly_cyclic_clip_is_no_faster_than_the_clip(seed, period, blend):
    # one cycle plus the blend (the poses of the clip's end and start agree up to the root's travel)
    m = random_motion(seed, period + blend + 1, period=period / 60.0)
    twice = concat(loop(m, blend), loop(m, blend))
    assert _speeds(twice).max() <= _speeds(m).max() * (1 + 1e-9)


def test_paste_insert_and_replace_frame_counts():
    m = random_motion(5, 100)
    clip = random_motion(6, 30)
    ins = paste(m, clip, at=40)
    assert ins.n_frames == 100 + 30 - 1  # the clip's duration is added
    assert np.array_equal(ins.rotations[:40], m.rotations[:40])
    assert max_angle_deg(ins.rotations[40:69, 1:], clip.rotations[:29, 1:]) < 1e-9
    assert max_angle_deg(ins.rotations[69:, 1:], m.rotations[40:, 1:]) < 1e-9
    rep = paste(m, clip, replace=(20, 60))
    assert rep.n_frames == 20 + 30 + (100 - 60) - 1
    assert max_angle_deg(rep.rotations[-40:, 1:], m.rotations[60:, 1:]) < 1e-9
    dup = copy(m, 10, 30, at=50, blend=5)
    assert dup.n_frames == 100 + 20 - 2 * 5


def test_copy_of_a_span_over_itself_is_the_identity():
    m = random_motion(7, 80)
    same = copy(m, 20, 40, replace=(20, 40))
    assert np.allclose(same.rotations, m.rotations, atol=1e-12)
    assert np.allclose(same.positions, m.positions, atol=1e-12)


@pytest.mark.parametrize("call,needle", [
    (lambda m: cut(m, 0, 500), "--end must be a frame in 0..99"),
    (lambda m: cut(m, -1, 5), "--start must be a frame in 0..99"),
    (lambda m: cut(m, 50, 10), "--end (10) must not be before --start (50)"),
    (lambda m: concat(m, m, blend=200), "--blend must be a whole number of frames in 0..99"),
    (lambda m: loop(m, 60), "--blend must be a whole number of frames in 1..49"),
    (lambda m: loop(cut(m, 0, 1)), "loop needs a clip of at least 3 frames"),
    (lambda m: paste(m, m), "give exactly one of --at"),
    (lambda m: paste(m, m, at=100), "--at must be a frame in 0..99"),
])
def test_bad_ranges_are_usage_errors(call, needle):
    with pytest.raises(UsageError) as e:
        call(random_motion(8, 100))
    assert needle in str(e.value) and "\n" not in str(e.value)


def test_mismatched_skeletons_and_rates_are_clear_errors():
    m = random_motion(9, 50)
    sk = humanoid()
    other = Motion(sk.with_channels(sk.channels), m.rotations[:, ::-1].copy(), m.positions, m.frame_time)
    names = tuple(n.replace("Head", "Skull") for n in sk.names)
    renamed = type(sk)(names, sk.parents, sk.offsets, sk.channels)
    with pytest.raises(MocapError, match="joint 3 is 'Skull', expected 'Head'"):
        concat(m, Motion(renamed, m.rotations, m.positions, m.frame_time))
    with pytest.raises(MocapError, match="30 fps, the motion at 60 fps"):
        concat(m, m.replace(frame_time=1 / 30))
    fewer = type(sk)(sk.names[:3], sk.parents[:3], sk.offsets[:3], sk.channels[:3])
    with pytest.raises(MocapError, match="3 joints instead of 12"):
        paste(m, Motion(fewer, m.rotations[:, :3], m.positions, m.frame_time), at=3)
    assert other.n_frames == 50


# Issue 7: two examples hypothesis found. Here, in frames 18 to 20 of the window, the blended pose itself
# moves faster than both clips at a constant weight (up to 1.015 x the limit at weights near 0.3: slerp and
# forward kinematics are not linear in the weight), yet the limit is feasible (the fade can be ahead of
# those frames: the best fade peaks at 0.88 x the limit). seam_weights' linearised rounds settled 1.4e-3
# above the limit (1.16e-3 after 100 rounds); its exact search finds weights under it.
def test_seam_where_the_blended_pose_outruns_both_clips():
    with warnings.catch_warnings():
        warnings.simplefilter("error", MocapWarning)  # the limit is met: no warning
        test_blended_seam_is_no_faster_than_the_clips.hypothesis.inner_test(seed=295, k=55, gap=4, blend=39)


def test_a_seam_over_the_limit_is_a_one_line_warning_on_the_command_line(tmp_path):
    import subprocess
    import sys
    from pathlib import Path

    from mocap.io.bvh import write_bvh

    src = tmp_path / "clip.bvh"
    write_bvh(random_motion(104, 87), src)
    root = Path(__file__).resolve().parents[1]

    def run(*args):
        r = subprocess.run([sys.executable, "-m", "cli.main", *args], capture_output=True, text=True,
                           cwd=root)
        return r.returncode, [line for line in r.stderr.splitlines() if not line.startswith("wrote ")]

    code, err = run("edit", "loop", str(src), "--blend", "24", "-o", str(tmp_path / "out.bvh"))
    assert code == 0 and len(err) == 1, err
    assert err[0].startswith("warning: the loop's seam (output frames 0..24): a cross-fade of 24 frames")
    code, err = run("edit", "loop", str(src), "--blend", "40", "-o", str(tmp_path / "out40.bvh"))
    assert code == 0 and err == []  # 40 frames are enough for these poses
    # the user's filters come first: -W error makes it fatal (one line, exit 1)
    r = subprocess.run([sys.executable, "-W", "error::UserWarning", "-m", "cli.main", "edit",
                        "loop", str(src), "--blend", "24", "-o", str(tmp_path / "out2.bvh")],
                       capture_output=True, text=True, cwd=root)
    assert r.returncode == 1 and not (tmp_path / "out2.bvh").exists(), r.stderr


def test_held_poses_fade_without_a_limit():
    def held(m):
        return m.replace(rotations=np.repeat(m.rotations[:1], 30, 0),
                         positions=np.repeat(m.positions[:1], 30, 0))

    still_a, still_b = held(random_motion(1, 30)), held(random_motion(2, 30))
    with warnings.catch_warnings():
        warnings.simplefilter("error", MocapWarning)
        out = concat(still_a, still_b, blend=5)
        looped = loop(still_a, 5)
    assert out.n_frames == 54 and looped.n_frames == 25



# A loop of a clip that is not cyclic: its end and start are up to 0.74 m apart (a joint) and a fade of 24
# frames cannot stay under the clip's speed (any fade peaks at 1.16 x it or more: `lower`). The rounds gave
# 1.5016 x (the plain smoothstep fade 1.91 x, the best fade on the test's grid 1.58 x); the exact search
# 1.268 x (the best found with much finer grids: 1.267 x).
def test_loop_of_a_non_cyclic_clip_peaks_no_higher_than_it_must():
    m = random_motion(104, 87)
    message = (r"the loop's seam \(output frames 0\.\.24\): a cross-fade of 24 frames cannot keep every "
               r"joint under .* it peaks at 1\.2\d\d times that speed \(a longer --blend lowers it\)")
    with _seam_spy() as spy, pytest.warns(MocapWarning, match=message):
        out = loop(m, 24)
    limit, peak = _speeds(m).max(), _speeds(concat(out, out)).max()
    given, smooth, reachable, lower = _fade_bounds(spy.call_args)
    assert given == limit and lower > 1.16 * limit  # infeasible
    assert lower * (1 - 1e-9) <= peak <= min(smooth, reachable) * (1 + 1e-9)
    assert peak <= 1.27 * limit

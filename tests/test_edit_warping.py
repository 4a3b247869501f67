"""Motion warping: the keys are hit exactly, frames outside the warped intervals are untouched."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from test_edit_support import max_angle_deg, random_motion, real_takes

from mocap.edit import Key, pose_keys, warp
from mocap.errors import UsageError
from mocap.rotations import quat_angle, quat_from_rotvec, quat_normalize

SETTINGS = settings(max_examples=25, deadline=None)


def _keys(draw, m, n_keys):
    rng = np.random.default_rng(draw(st.integers(0, 2**31)))
    keys = []
    for _ in range(n_keys):
        f = int(rng.integers(0, m.n_frames))
        j = int(rng.integers(0, m.skeleton.n_joints))
        keys.append(Key(f, j, rotation=quat_from_rotvec(rng.normal(size=3) * 0.8)))
        if rng.random() < 0.3:
            keys.append(Key(f, 0, position=m.positions[f, 0] + rng.normal(size=3) * 0.2))
    uniq = {}
    for k in keys:  # one key per joint, kind and frame
        uniq[(k.frame, k.joint, k.rotation is None)] = k
    return list(uniq.values())


def _untouched(m, out, keys, window):
    """Frames outside every key's [frame - window, frame + window] are bit-identical."""
    near = np.zeros(m.n_frames, bool)
    for k in keys:
        near[max(0, int(np.ceil(k.frame - window))):int(np.floor(k.frame + window)) + 1] = True
    far = ~near
    return (np.array_equal(out.rotations[far], m.rotations[far])
            and np.array_equal(out.positions[far], m.positions[far]))


@SETTINGS
@given(seed=st.integers(0, 10_000), n_keys=st.integers(1, 6), window=st.floats(1.0, 40.0), data=st.data())
def test_warp_hits_every_key_and_leaves_the_rest(seed, n_keys, window, data):
    m = random_motion(seed, 150)
    keys = _keys(data.draw, m, n_keys)
    out = warp(m, keys, window)
    for k in keys:
        if k.rotation is not None:
            assert np.array_equal(out.rotations[k.frame, k.joint], quat_normalize(k.rotation))
        else:
            assert np.array_equal(out.positions[k.frame, 0], k.position)
    assert _untouched(m, out, keys, window)
    assert np.allclose(np.linalg.norm(out.rotations, axis=-1), 1.0)


def test_warp_is_smooth_and_local():
    m = random_motion(1, 200)
    target = quat_from_rotvec(np.array([0.0, 0.0, 0.6]))
    out = warp(m, [Key(100, "LeftForeArm", rotation=target)], window=30)
    j = m.skeleton.index("LeftForeArm")
    changed = np.flatnonzero(np.any(out.rotations[:, j] != m.rotations[:, j], axis=-1))
    assert changed.min() >= 71 and changed.max() <= 129
    # the displacement eases in and out: small next to the ends of the interval, no jumps anywhere
    step = np.degrees(quat_angle(out.rotations[1:, j], out.rotations[:-1, j]))
    orig = np.degrees(quat_angle(m.rotations[1:, j], m.rotations[:-1, j]))
    assert np.all(step <= 2 * orig.max() + 2 * 35.0 / 30)
    d = max_angle_deg(out.rotations[100, j], m.rotations[100, j])
    assert max_angle_deg(out.rotations[71:73, j], m.rotations[71:73, j]) < 0.05 * d


def test_keys_far_apart_warp_separately():
    m = random_motion(2, 300)
    out = warp(m, [Key(50, 3, rotation=quat_from_rotvec(np.array([0.5, 0, 0]))),
                   Key(250, 3, rotation=quat_from_rotvec(np.array([0, 0.5, 0])))], window=20)
    assert np.array_equal(out.rotations[71:230], m.rotations[71:230])


def test_pose_keys_on_real_takes():
    for name, m in real_takes():
        f, g = m.n_frames // 2, 10
        out = warp(m, pose_keys(m, f, m, g), window=15)
        # every joint below the placement takes the pose; the take keeps its place on the ground
        assert max_angle_deg(out.rotations[f, 2:], m.rotations[g, 2:]) < 1e-9, name
        assert np.array_equal(out.rotations[:f - 15], m.rotations[:f - 15]), name
        assert np.array_equal(out.rotations[f + 16:], m.rotations[f + 16:]), name
        hips = m.skeleton.index("Hips")
        assert np.allclose(out.world_positions()[f, hips, :2], m.world_positions()[f, hips, :2], atol=1e-9)


@pytest.mark.parametrize("keys,window,needle", [
    ([Key(500, 0, rotation=np.array([1.0, 0, 0, 0]))], 10, "--key (frame) must be a frame in 0..99"),
    ([Key(5, "Tail", rotation=np.array([1.0, 0, 0, 0]))], 10, "no joint named 'Tail'"),
    ([Key(5, "Head", position=np.zeros(3))], 10, "has no position channels"),
    ([], 10, "at least one key"),
    ([Key(5, 0, rotation=np.array([1.0, 0, 0, 0]))], 0, "--window must be a positive time"),
])
def test_bad_keys_are_usage_errors(keys, window, needle):
    with pytest.raises(UsageError) as e:
        warp(random_motion(3, 100), keys, window)
    assert needle in str(e.value)

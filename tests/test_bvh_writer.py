"""The BVH writer: continuity, options (order, precision, units, up), determinism, atomic output."""

from __future__ import annotations

import numpy as np
import pytest
from bvh_reference import reference_read
from hypothesis import given, settings
from hypothesis import strategies as st
from test_bvh_grammar import CANONICAL

from mocap.errors import MocapError
from mocap.io.bvh import channel_values, format_bvh, parse_bvh, write_bvh
from mocap.motion import Motion
from mocap.rotations import quat_from_axis_angle, quat_from_euler
from mocap.skeleton import Skeleton


def _spin_motion(order="ZXY", turns=2.0, n=145):
    sk = Skeleton(("root", "child"), [-1, 0], [[0, 0, 0], [0, 0, 0.5]],
                  (("Xposition", "Yposition", "Zposition") + tuple(f"{a}rotation" for a in order),
                   tuple(f"{a}rotation" for a in order)), [1], [[0, 0, 0.2]], units="m", up="z")
    ang = np.linspace(0, 2 * np.pi * turns, n)
    q_root = quat_from_axis_angle(np.array([0.0, 0.0, 1.0]), ang)
    q_child = quat_from_euler(np.stack([ang * 0.5, np.full(n, 0.3), -ang], -1), "XYZ")
    rot = np.stack([q_root, q_child], 1)
    pos = np.zeros((n, 1, 3))
    return Motion(sk, rot, pos, 1 / 120)


def test_720_degree_spin_written_as_a_ramp():
    m = _spin_motion()
    out = format_bvh(m, units="m", up="z").decode()
    *_, values = reference_read(out)
    spin = values[:, 3]  # Zrotation of the root (Z-up file): the spin itself
    assert np.abs(np.diff(spin)).max() < 6.0
    assert spin[-1] == pytest.approx(720.0, abs=1e-6)
    assert np.abs(np.diff(values[:, 3:], axis=0)).max() < 180.0


def test_gimbal_lock_gives_finite_consistent_angles():
    n = 50
    sk = Skeleton(("j",), [-1], [[0, 0, 0]], (("Zrotation", "Xrotation", "Yrotation"),), units="m", up="z")
    t = np.linspace(-1, 1, n)
    ang = np.stack([0.5 * t, np.full(n, np.pi / 2), 0.3 + 0.2 * t], -1)  # middle angle exactly 90 degrees
    m = Motion(sk, quat_from_euler(ang, "ZXY")[:, None], np.zeros((n, 0, 3)), 0.01)
    *_, values = reference_read(format_bvh(m, units="m", up="z", precision=9).decode())
    assert np.all(np.isfinite(values))
    assert np.abs(np.diff(values, axis=0)).max() < 5.0
    back = parse_bvh(format_bvh(m, units="m", up="z", precision=9), units="m", up="z")
    d = np.abs(np.sum(back.rotations * m.rotations, -1))
    assert np.all(d > 1 - 1e-12)


@pytest.mark.parametrize("order, units, up", [(None, "cm", "y"), ("YZX", "m", "z"), ("XZY", "mm", "y")])
def test_channel_values_are_the_motion_section(order, units, up):
    """`channel_values`: the file's channels and numbers, joints in index order (the file: depth first)."""
    m = parse_bvh(CANONICAL)
    channels, values = channel_values(m, order=order, units=units, up=up)
    text = format_bvh(m, order=order, units=units, up=up, precision=9)
    assert channels == parse_bvh(text, units=units, up=up).skeleton.channels
    file_names, *_, file_values = reference_read(text.decode())
    start = np.concatenate([[0], np.cumsum([len(c) for c in channels])])
    dfs = [m.skeleton.names.index(n) for n in file_names]
    cols = np.concatenate([np.arange(start[j], start[j + 1]) for j in dfs])
    assert values.shape == (m.n_frames, start[-1])
    np.testing.assert_allclose(values[:, cols], file_values, atol=1e-9, rtol=0)
    _, spin = channel_values(_spin_motion(), units="m", up="z")
    assert spin[-1, 3] == pytest.approx(720.0, abs=1e-6)  # continuous, as written


@pytest.mark.parametrize("order", ["XYZ", "YZX", "ZYX", "XZY"])
def test_order_option_keeps_world_positions(order):
    m = parse_bvh(CANONICAL)
    out = format_bvh(m, order=order)
    m2 = parse_bvh(out)
    sk2 = m2.skeleton
    assert sk2.rotation_order(sk2.index("Spine")) == order
    assert sk2.rotation_order(sk2.index("LeftFoot")) == "ZY"  # joints with fewer channels keep theirs
    np.testing.assert_allclose(m2.world_positions(), m.world_positions(), atol=1e-7)


def test_precision_units_and_up_options():
    m = parse_bvh(CANONICAL)
    out = format_bvh(m, precision=2).decode()
    first = out.split("Frame Time: 0.0333333\n")[1].split("\n")[0].split()
    assert all(len(x.split(".")[1]) == 2 for x in first)
    mm = parse_bvh(format_bvh(m, units="mm"), units="mm")
    np.testing.assert_allclose(mm.world_positions(), m.world_positions(), atol=1e-9)
    zup = parse_bvh(format_bvh(m, up="z"), up="z")
    np.testing.assert_allclose(zup.world_positions(), m.world_positions(), atol=1e-8)
    with pytest.raises(ValueError):
        format_bvh(m, order="XXY")
    with pytest.raises(ValueError):
        format_bvh(m, precision=13)


def test_frame_time_written_to_round_trip():
    for ft in (1 / 120, 0.0333333, 1 / 30, 0.01):
        m = parse_bvh(CANONICAL).replace(frame_time=ft)
        assert parse_bvh(format_bvh(m)).frame_time == ft


def test_atomic_write_and_force(tmp_path):
    m = parse_bvh(CANONICAL)
    p = tmp_path / "out.bvh"
    write_bvh(m, p)
    first = p.read_bytes()
    with pytest.raises(MocapError, match="already exists"):
        write_bvh(m, p, overwrite=False)
    assert p.read_bytes() == first
    write_bvh(m, p, precision=3)
    assert p.read_bytes() != first
    assert [x.name for x in tmp_path.iterdir()] == ["out.bvh"]  # no temporary file left behind
    bad = Motion(m.skeleton, m.rotations, np.full_like(m.positions, np.nan), m.frame_time)
    with pytest.raises(ValueError):
        write_bvh(bad, p)
    assert [x.name for x in tmp_path.iterdir()] == ["out.bvh"]


@st.composite
def _motions(draw):
    n_joints = draw(st.integers(1, 6))
    parents = [-1] + [draw(st.integers(0, j - 1)) for j in range(1, n_joints)]
    orders = ["XYZ", "ZXY", "YXZ", "ZYX", "X", "ZY", ""]
    channels = []
    for j in range(n_joints):
        o = draw(st.sampled_from(orders))
        pos = ("Xposition", "Yposition", "Zposition") if j == 0 or draw(st.booleans()) else ()
        channels.append(pos + tuple(f"{a}rotation" for a in o))
    rng = np.random.default_rng(draw(st.integers(0, 2**32 - 1)))
    n = draw(st.integers(1, 20))
    offsets = rng.normal(size=(n_joints, 3))
    sk = Skeleton(tuple(f"j {k}:x" for k in range(n_joints)), parents, offsets, tuple(channels),
                  units="m", up="z")
    # Rotations that the channels can represent exactly.
    rot = np.zeros((n, n_joints, 4))
    for j in range(n_joints):
        o = sk.rotation_order(j)
        ang = rng.uniform(-3, 3, size=(n, len(o)))
        q = np.tile([1.0, 0, 0, 0], (n, 1))
        from mocap.rotations import quat_mul

        for i, a in enumerate(o):
            q = quat_mul(q, quat_from_axis_angle(np.eye(3)["XYZ".index(a)], ang[:, i]))
        rot[:, j] = q
    pos = rng.normal(size=(n, len(sk.position_joints), 3))
    return Motion(sk, rot, pos, draw(st.sampled_from([1 / 24, 1 / 120, 0.0333333])))


@settings(max_examples=60, deadline=None)
@given(_motions())
def test_round_trip_property(m):
    out = format_bvh(m, units="m", up="z", precision=10)
    back = parse_bvh(out, units="m", up="z")
    # Joints come back in depth-first order; compare by name.
    order = [m.skeleton.index(n) for n in back.skeleton.names]
    assert sorted(order) == list(range(m.skeleton.n_joints))
    assert back.frame_time == m.frame_time
    np.testing.assert_allclose(back.world_positions(), m.world_positions()[:, order], atol=1e-8)
    dots = np.abs(np.sum(back.rotations * m.rotations[:, order], -1))
    np.testing.assert_allclose(dots, 1.0, atol=1e-12)
    # Writing what we read gives the same text, up to one unit of the last decimal where conversion noise
    # (1e-13) meets a rounding boundary.
    again = format_bvh(back, units="m", up="z", precision=10).decode()
    head, body = out.decode().split("Frame Time:")
    head2, body2 = again.split("Frame Time:")
    assert head2 == head
    v1 = np.array(body.split()[1:], float)
    v2 = np.array(body2.split()[1:], float)
    np.testing.assert_allclose(v2, v1, rtol=0, atol=1.01e-10)


def test_rotations_the_channels_cannot_hold_are_reported(tmp_path):
    import warnings

    from mocap.errors import MocapWarning
    from mocap.io.bvh import rotation_loss
    from mocap.rotations import quat_from_axis_angle

    m = parse_bvh(CANONICAL)
    # read back: every joint's rotation is what its channels say (1, 2 and 0 rotation channels included)
    assert rotation_loss(m) == []
    with warnings.catch_warnings():
        warnings.simplefilter("error", MocapWarning)
        write_bvh(m, tmp_path / "same.bvh")
    # a turn about Y given to LeftLeg, which has Xrotation only, and one to Prop, which has no channels
    rot = m.rotations.copy()
    leg, prop = m.skeleton.names.index("LeftLeg"), m.skeleton.names.index("Prop")
    rot[1, leg] = quat_from_axis_angle(np.array([0.0, 1.0, 0.0]), np.deg2rad(30.0))
    rot[2, prop] = quat_from_axis_angle(np.array([0.0, 0.0, 1.0]), np.deg2rad(10.0))
    bad = m.replace(rotations=rot)
    lost = rotation_loss(bad)
    assert [(name, round(deg, 6), frame) for name, deg, frame, _ in lost] == [("LeftLeg", 30.0, 1),
                                                                             ("Prop", 10.0, 2)]
    with pytest.warns(MocapWarning, match=r"joint 'LeftLeg' has rotation channels Xrotation, which cannot "
                                          r"hold its rotation: written up to 30 degrees off \(frame 2\) "
                                          r"\(and 1 more joints\)"):
        write_bvh(bad, tmp_path / "lossy.bvh")


def test_rotation_loss_of_joints_with_position_channels(tmp_path):
    from mocap.io.bvh import rotation_loss

    text = CANONICAL.replace("CHANNELS 1 Xrotation", "CHANNELS 4 Xposition Yposition Zposition Xrotation")
    text = text.replace("CHANNELS 0", "CHANNELS 3 Xposition Yposition Zposition")
    text = "\n".join(line if not line[:1].isdigit() and not line.startswith("-") else line + " 0 0 0 0 0 0"
                     for line in text.splitlines())
    m = parse_bvh(text)
    assert rotation_loss(m) == []
    write_bvh(m, tmp_path / "pos.bvh")  # no error, no warning: what was read can be written

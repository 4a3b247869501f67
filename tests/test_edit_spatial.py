"""rotate, translate, scale and mirror: rigid moves of the whole take, reflections with paired joints."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from test_edit_support import humanoid, random_motion, real_takes

from mocap.edit import mirror, rotate, scale, translate
from mocap.edit.mirroring import _quat_map, _reflection, mirror_pairs
from mocap.errors import MocapError, UsageError
from mocap.motion import Motion
from mocap.rotations import quat_from_axis_angle, quat_from_matrix, quat_to_matrix
from mocap.skeleton import Skeleton

SETTINGS = settings(max_examples=25, deadline=None)


@SETTINGS
@given(seed=st.integers(0, 10_000), angle=st.floats(-720, 720), pivot=st.sampled_from(["origin", "root"]))
def test_rotate_about_up_turns_the_world_positions(seed, angle, pivot):
    m = random_motion(seed, 40)
    out = rotate(m, angle, pivot=pivot)
    w, wo = m.world_positions(), out.world_positions()
    c = np.zeros(3) if pivot == "origin" else np.array([*m.world_positions()[0, 0, :2], 0.0])
    r = quat_to_matrix(quat_from_axis_angle(np.array([0, 0, 1.0]), angle, degrees=True))
    assert np.allclose(wo, (w - c) @ r.T + c, atol=1e-9)
    assert np.allclose(out.rotations[:, 1:], m.rotations[:, 1:])  # joint angles kept


@SETTINGS
@given(seed=st.integers(0, 10_000),
       axis=st.tuples(*[st.floats(-1, 1)] * 3).filter(lambda v: np.linalg.norm(v) > 0.1),
       pivot=st.tuples(*[st.floats(-3, 3)] * 3))
def test_rotate_about_any_axis_and_pivot(seed, axis, pivot):
    m = random_motion(seed, 30)
    out = rotate(m, 37.0, axis=axis, pivot=pivot)
    r = quat_to_matrix(quat_from_axis_angle(np.array(axis), 37.0, degrees=True))
    c = np.array(pivot)
    assert np.allclose(out.world_positions(), (m.world_positions() - c) @ r.T + c, atol=1e-9)


def test_translate_and_scale():
    m = random_motion(1, 30)
    t = translate(m, [1.0, -2.0, 0.5])
    assert np.allclose(t.world_positions(), m.world_positions() + [1.0, -2.0, 0.5])
    s = scale(m, 2.0)
    assert np.allclose(s.world_positions(), 2 * m.world_positions())
    assert np.allclose(s.skeleton.offsets, 2 * m.skeleton.offsets)
    c = np.array([*m.world_positions()[0, 0, :2], 0.0])
    sp = scale(m, 0.5, pivot="root")
    assert np.allclose(sp.world_positions(), c + 0.5 * (m.world_positions() - c))


def test_real_takes_move_on_the_moving_joint():
    # joint_Root stays at the origin in the professional takes: the moves go to Hips, below it
    for name, m in real_takes():
        out = rotate(translate(m, [1.0, 0.0, 0.0]), 90)
        assert np.array_equal(out.rotations[:, 0], m.rotations[:, 0]), name
        assert np.array_equal(out.positions[:, 0], m.positions[:, 0]), name
        r = quat_to_matrix(quat_from_axis_angle(np.array([0, 0, 1.0]), 90, degrees=True))
        moved = (m.world_positions()[:, 1:] + [1, 0, 0]) @ r.T
        assert np.allclose(out.world_positions()[:, 1:], moved, atol=1e-9)


@SETTINGS
@given(seed=st.integers(0, 10_000), normal=st.sampled_from(["x", "y", "oblique"]),
       pivot=st.sampled_from(["origin", "root", (0.3, -1.0, 0.0)]))
def test_mirror_twice_is_the_identity(seed, normal, pivot):
    m = random_motion(seed, 40)
    n = {"x": [1, 0, 0], "y": [0, 1, 0], "oblique": [0.6, 0.8, 0]}[normal]
    twice = mirror(mirror(m, n, pivot), n, pivot)
    assert np.allclose(twice.rotations, m.rotations, atol=1e-12)
    assert np.allclose(twice.positions, m.positions, atol=1e-12)


@SETTINGS
@given(seed=st.integers(0, 10_000))
def test_mirror_reflects_the_world_and_swaps_sides(seed):
    m = random_motion(seed, 40)
    out = mirror(m)
    sigma = mirror_pairs(m.skeleton)
    w = m.world_positions() * [-1, 1, 1]
    assert np.allclose(out.world_positions()[:, sigma], w, atol=1e-9)  # symmetric rig: exact
    # world rotations: the partner's is M W S (here S = M for every joint of the T-pose rig)
    wr, wro = m.forward_kinematics()[0], out.forward_kinematics()[0]
    mm = np.diag([-1.0, 1, 1])
    assert np.allclose(quat_to_matrix(wro[:, sigma]), mm @ quat_to_matrix(wr) @ mm, atol=1e-9)


def test_mirror_on_real_takes():
    for name, m in real_takes():
        sigma = mirror_pairs(m.skeleton)
        names = m.skeleton.names
        assert names[sigma[names.index("Hand_L")]] == "Hand_R"
        out = mirror(m)
        assert np.allclose(out.world_positions()[:, sigma], m.world_positions() * [-1, 1, 1], atol=1e-9)
        twice = mirror(out)
        assert np.array_equal(twice.rotations, m.rotations) or np.allclose(twice.rotations, m.rotations,
                                                                            atol=1e-12), name
        assert np.allclose(twice.positions, m.positions, atol=1e-12), name
        end = np.asarray(out.world_positions())
        assert np.isfinite(end).all()


def test_quaternion_map_is_the_reflection_product():
    rng = np.random.default_rng(0)
    na, nb = rng.normal(size=(5, 3)), rng.normal(size=(5, 3))
    na /= np.linalg.norm(na, axis=1, keepdims=True)
    nb /= np.linalg.norm(nb, axis=1, keepdims=True)
    q = rng.normal(size=(5, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    out = np.einsum("jlk,jk->jl", _quat_map(na, nb), q)
    expect = _reflection(na) @ quat_to_matrix(q) @ _reflection(nb)
    assert np.allclose(quat_to_matrix(out), expect, atol=1e-12)
    assert np.allclose(np.linalg.norm(out, axis=1), 1)
    assert np.allclose(np.abs(np.sum(quat_from_matrix(expect) * out, axis=1)), 1)


@pytest.mark.parametrize("names,pairs", [
    (("Hips", "LeftUpLeg", "RightUpLeg"), {"LeftUpLeg": "RightUpLeg"}),
    (("root", "L_thigh", "R_thigh"), {"L_thigh": "R_thigh"}),
    (("root", "thigh_L", "thigh_R"), {"thigh_L": "thigh_R"}),
    (("root", "thigh.l", "thigh.r"), {"thigh.l": "thigh.r"}),
    (("mixamorig:Hips", "mixamorig:LeftUpLeg", "mixamorig:RightUpLeg"),
     {"mixamorig:LeftUpLeg": "mixamorig:RightUpLeg"}),
    (("pelvis", "LThigh", "RThigh"), {"LThigh": "RThigh"}),
    (("root", "lfemur", "rfemur"), {"lfemur": "rfemur"}),
    (("root", "Bip01 L Thigh", "Bip01 R Thigh"), {"Bip01 L Thigh": "Bip01 R Thigh"}),
])
def test_joint_names_pair_by_common_patterns(names, pairs):
    sk = Skeleton(names, [-1, 0, 0], [[0, 0, 1], [0.1, 0, 0], [-0.1, 0, 0]], [(), (), ()])
    sigma = mirror_pairs(sk)
    found = {names[i]: names[sigma[i]] for i in range(3) if sigma[i] != i}
    assert found == {**pairs, **{v: k for k, v in pairs.items()}}


def test_mirror_errors():
    m = random_motion(2, 10)
    with pytest.raises(UsageError, match="--normal must be horizontal"):
        mirror(m, [0, 0, 1])
    with pytest.raises(UsageError, match="--pair: no joint named 'Nose'"):
        mirror(m, pairs=[("Nose", "Head")])
    sk = humanoid()
    bad = Skeleton(sk.names, [-1, 0, 1, 2, 2, 4, 2, 6, 0, 8, 0, 0], sk.offsets, sk.channels)
    with pytest.raises(MocapError, match="are paired but their parents"):
        mirror(Motion(bad, m.rotations, m.positions, m.frame_time))
    with pytest.raises(UsageError, match="--factor must be a positive number"):
        scale(m, 0)
    with pytest.raises(UsageError, match="--pivot must be origin, root or three numbers"):
        rotate(m, 10, pivot="middle")


def test_mirror_normal_of_any_length():
    m = random_motion(11, 20)
    ref = mirror(m)
    for normal in ([1e-200, 0.0, 0.0], [1e200, 0.0, 0.0], [5e-324, 0.0, 0.0]):
        out = mirror(m, normal=normal)
        assert np.array_equal(out.rotations, ref.rotations) and np.array_equal(out.positions, ref.positions)

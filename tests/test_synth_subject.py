"""The built-in subject: skeleton, Plug-in Gait marker set, joint limits, and the shipped package data."""

from __future__ import annotations

import numpy as np
import pytest

from mocap.io.bvh import parse_bvh
from mocap.synth import subject as S
from mocap.synth.markers import segment_bones

PIG = ("LFHD RFHD LBHD RBHD C7 T10 CLAV STRN RBAK LSHO LUPA LELB LFRM LWRA LWRB LFIN RSHO RUPA RELB RFRM "
       "RWRA RWRB RFIN LASI RASI LPSI RPSI LTHI LKNE LTIB LANK LHEE LTOE RTHI RKNE RTIB RANK RHEE "
       "RTOE").split()


@pytest.fixture(scope="module")
def sk():
    return S.subject_skeleton()


@pytest.fixture(scope="module")
def ms():
    return S.subject_markerset()


def _world(sk, ms):
    rest = S.rest_positions(sk)
    return rest[[sk.index(j) for j in ms.joints]] + ms.offsets


def test_skeleton_shape(sk):
    assert sk.n_joints == 22 and sk.units == "m" and sk.up == "z" and list(sk.roots) == [0]
    for base in ("Shoulder", "Arm", "ForeArm", "Hand", "UpLeg", "Leg", "Foot", "ToeBase"):
        assert "Left" + base in sk.names and "Right" + base in sk.names
    assert sk.names[:6] == ("Hips", "Spine", "Spine1", "Spine2", "Neck", "Head")
    rot = sum(c.endswith("rotation") for ch in sk.channels for c in ch)
    pos = sum(c.endswith("position") for ch in sk.channels for c in ch)
    assert (rot, pos, sk.n_channels) == (56, 3, 59)
    assert sk.channels[sk.index("LeftLeg")] == ("Xrotation",)
    assert sk.channels[sk.index("LeftForeArm")] == ("Yrotation", "Xrotation")
    assert len(sk.end_parents) == 5


def test_skeleton_proportions(sk):
    rest = S.rest_positions(sk)
    ends = rest[sk.end_parents] + sk.end_offsets
    assert ends[:, 2].max() == pytest.approx(1.75)  # head top
    span = ends[:, 0].max() - ends[:, 0].min()
    assert 1.7 < span < 1.9
    lo = lambda n: rest[sk.index(n)]  # noqa: E731
    assert lo("LeftFoot")[2] == pytest.approx(0.08) and lo("LeftUpLeg")[2] == pytest.approx(0.92)
    np.testing.assert_allclose(lo("RightArm") * [-1, 1, 1], lo("LeftArm"))  # mirror symmetric


def test_marker_names_and_count(ms):
    assert list(ms.names) == PIG and 39 <= len(ms) <= 45
    assert np.all(ms.weights == 1.0)


def _segment_distance(p, bones):
    d = []
    for b in bones:
        t = np.clip(p @ b / (b @ b), 0, 1)
        d.append(np.linalg.norm(p - t * b))
    return min(d)


def test_markers_sit_on_the_skin(sk, ms):
    bones = segment_bones(sk)
    dist = np.array([_segment_distance(o, bones[sk.index(j)])
                     for j, o in zip(ms.joints, ms.offsets, strict=True)])
    assert dist.min() >= 0.02 and dist.max() <= 0.15, dict(zip(ms.names, dist.round(3), strict=True))
    w = _world(sk, ms)
    assert w[:, 2].min() > 0.05  # toe and heel markers well above the floor at rest
    rest = S.rest_positions(sk)
    hjc = rest[sk.index("LeftUpLeg")]
    asi = w[ms.index("LASI")]
    assert 0.05 < hjc[1] - asi[1] < 0.10 and 0.05 < asi[2] - hjc[2] < 0.10  # in front of and above the HJC
    assert 0.09 < np.linalg.norm(asi - hjc) < 0.13
    kne = w[ms.index("LKNE")] - rest[sk.index("LeftLeg")]
    assert kne[0] == pytest.approx(0.05, abs=0.005)  # lateral epicondyle, 5 cm lateral of the knee centre
    assert w[ms.index("LTOE"), 2] == pytest.approx(w[ms.index("LHEE"), 2])  # same height, as PiG asks


def test_left_right_markers_mirror(sk, ms):
    w = _world(sk, ms)
    for n in ms.names:
        if n[0] == "L" and n not in ("LUPA", "LTHI", "LTIB"):
            np.testing.assert_allclose(w[ms.index("R" + n[1:])], w[ms.index(n)] * [-1, 1, 1], atol=1e-12)
            assert ms.joints[ms.index("R" + n[1:])] == ms.joints[ms.index(n)].replace("Left", "Right")
    for n in ("UPA", "THI", "TIB"):  # placed asymmetrically on purpose (labelling tells the sides apart)
        assert np.linalg.norm(w[ms.index("L" + n)] - w[ms.index("R" + n)] * [-1, 1, 1]) >= 0.025


def test_shipped_data_matches_the_code():
    for name, data in S.format_data().items():
        stale = f"{name} is stale: run python -m mocap.synth.subject --write-data"
        assert (S.DATA_DIR / name).read_bytes() == data, stale
    assert S.main(["--check"]) == 0


def test_shipped_data_reads_back(sk, ms):
    loaded = S.load_skeleton()
    assert loaded.names == sk.names and loaded.channels == sk.channels
    np.testing.assert_allclose(loaded.offsets, sk.offsets, atol=1e-12)
    np.testing.assert_allclose(loaded.end_offsets, sk.end_offsets, atol=1e-12)
    text = (S.DATA_DIR / "skeleton.bvh").read_text()
    assert "OFFSET 0 97 0" in text and "CHANNELS 1 Xrotation" in text  # centimetres, Y-up
    assert parse_bvh(text).n_frames == 1
    lm = S.load_markerset()
    assert lm.names == ms.names and lm.joints == ms.joints and lm.name == ms.name
    np.testing.assert_allclose(lm.offsets, ms.offsets, atol=1e-12)


def test_write_data_to_another_folder(tmp_path):
    paths = S.write_data(tmp_path)
    assert sorted(p.name for p in paths) == ["markerset.toml", "skeleton.bvh"]
    for p in paths:
        assert p.read_bytes() == (S.DATA_DIR / p.name).read_bytes()


def test_limits_table(sk):
    assert set(S.JOINT_LIMITS) == set(sk.names)
    lo, hi = S.limit_arrays(sk)
    assert np.all(lo <= 0) and np.all(hi >= 0)  # the T-pose is inside
    assert np.all((lo[:, 1] > -90) & (hi[:, 1] < 90))  # middle angles away from gimbal lock
    assert S.JOINT_LIMITS["LeftLeg"].lo[1:] == (0, 0) and S.JOINT_LIMITS["LeftLeg"].hi[0] >= 130
    right, left = S.JOINT_LIMITS["RightUpLeg"], S.JOINT_LIMITS["LeftUpLeg"]
    assert right.order == left.order and right.lo == left.lo
    assert right.signs == (left.signs[0], -left.signs[1], -left.signs[2])


def test_angles_round_trip_and_mirror(sk):
    rng = np.random.default_rng(3)
    lo, hi = S.limit_arrays(sk)
    a = lo + (hi - lo) * rng.uniform(size=(50, sk.n_joints, 3))
    jl, jr = sk.index("LeftArm"), sk.index("RightArm")
    a[:, jr] = a[:, jl]
    q = S.angles_to_rotations(a, sk)
    np.testing.assert_allclose(S.joint_angles(q, sk), a, atol=1e-9)
    assert S.limit_violations(q, sk) == []
    # The same angles on both sides are mirror images: R_right = M R_left M with M = diag(-1, 1, 1).
    from mocap.rotations import quat_to_matrix

    m = np.diag([-1.0, 1.0, 1.0])
    np.testing.assert_allclose(quat_to_matrix(q[:, jr]), m @ quat_to_matrix(q[:, jl]) @ m, atol=1e-12)
    bad = q.copy()
    bad[:, sk.index("LeftLeg")] = S.angles_to_rotations(np.full((50, 22, 3), -20.0), sk)[:, 0]
    assert any("LeftLeg" in v for v in S.limit_violations(bad, sk))


def test_anatomical_signs(sk):
    """Positive flexion moves the distal segment the anatomical way (subject faces -Y, left is +X)."""
    from mocap.motion import Motion
    from mocap.rotations import quat_identity

    def tip(joint, angles, child):
        a = np.zeros((1, sk.n_joints, 3))
        a[0, sk.index(joint)] = angles
        q = S.angles_to_rotations(a, sk)
        q[0, 0] = quat_identity()
        m = Motion(sk, q, sk.offsets[[0]][None], 1.0)
        return m.world_positions()[0, sk.index(child)] - S.rest_positions(sk)[sk.index(child)]

    assert tip("LeftUpLeg", (30, 0, 0), "LeftFoot")[1] < -0.1  # hip flexion: foot forward
    assert tip("LeftUpLeg", (0, 30, 0), "LeftFoot")[0] > 0.1  # left hip abduction: foot to the left
    assert tip("RightUpLeg", (0, 30, 0), "RightFoot")[0] < -0.1  # right hip abduction: foot to the right
    assert tip("LeftLeg", (60, 0, 0), "LeftFoot")[1] > 0.1  # knee flexion: foot backward
    assert tip("LeftArm", (-60, 0, 0), "LeftHand")[2] < -0.1  # negative abduction: arm down
    assert tip("RightArm", (0, 45, 0), "RightHand")[1] < -0.1  # shoulder flexion: hand forward
    assert tip("LeftForeArm", (90, 0, 0), "LeftHand")[1] < -0.1  # elbow flexion: hand forward
    assert tip("Spine", (20, 0, 0), "Head")[1] < -0.05  # trunk flexion: head forward

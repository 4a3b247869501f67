"""The BVH reader on synthetic files covering each grammar point, and each malformed case's error."""

from __future__ import annotations

import numpy as np
import pytest
from bvh_reference import reference_fk, reference_read
from scipy.spatial.transform import Rotation

from mocap.errors import FormatError
from mocap.io.bvh import parse_bvh

CANONICAL = """HIERARCHY
ROOT Hips
{
\tOFFSET 1.0 2.0 3.0
\tCHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation
\tJOINT Spine
\t{
\t\tOFFSET 0.0 10.0 0.0
\t\tCHANNELS 3 Zrotation Xrotation Yrotation
\t\tJOINT Head
\t\t{
\t\t\tOFFSET 0.0 12.5 1.5
\t\t\tCHANNELS 6 Xposition Yposition Zposition Yrotation Xrotation Zrotation
\t\t\tEnd Site
\t\t\t{
\t\t\t\tOFFSET 0.0 5.0 0.0
\t\t\t}
\t\t}
\t}
\tJOINT LeftLeg
\t{
\t\tOFFSET 5.0 -2.0 0.0
\t\tCHANNELS 1 Xrotation
\t\tJOINT LeftFoot
\t\t{
\t\t\tOFFSET 0.0 -40.0 0.0
\t\t\tCHANNELS 2 Zrotation Yrotation
\t\t\tEnd Site
\t\t\t{
\t\t\t\tOFFSET 0.0 -5.0 10.0
\t\t\t}
\t\t}
\t}
\tJOINT Prop
\t{
\t\tOFFSET -5.0 0.0 0.0
\t\tCHANNELS 0
\t\tEnd Site
\t\t{
\t\t\tOFFSET -1.0 0.0 0.0
\t\t}
\t}
}
MOTION
Frames: 3
Frame Time: 0.0333333
0.5 90.0 -3.25 10.0 20.0 30.0 -5.0 15.0 25.0 0.1 12.4 1.6 45.0 -30.0 60.0 35.0 10.0 -20.0
1.5 91.0 -3.0 -170.0 80.0 179.0 5.0 -15.0 25.5 0.2 12.6 1.4 -45.0 30.0 -60.0 -35.0 -10.0 20.0
2.5 92.5 -2.5 175.0 -89.0 -179.5 0.0 0.0 0.0 0.0 12.5 1.5 0.0 0.0 0.0 90.0 0.0 0.0
"""


def _parse(text, **kw):
    return parse_bvh(text, name="t.bvh", to_units="cm", to_up="y", **kw)


def _arrays(m):
    wq, wp = m.forward_kinematics()
    return m.rotations, m.positions, wp


def _same(a, b, atol=1e-12):
    for x, y in zip(_arrays(a), _arrays(b), strict=True):
        np.testing.assert_allclose(x, y, atol=atol)
    assert a.skeleton.names == b.skeleton.names
    assert a.skeleton.channels == b.skeleton.channels
    np.testing.assert_array_equal(a.skeleton.parents, b.skeleton.parents)


def test_canonical_matches_independent_reference():
    m = _parse(CANONICAL)
    names, parents, offsets, channels, ft, values = reference_read(CANONICAL)
    pos, mats = reference_fk(names, parents, offsets, channels, values)
    assert m.skeleton.names == tuple(names)
    np.testing.assert_allclose(m.world_positions(), pos, atol=1e-10)
    wq = m.forward_kinematics()[0]
    np.testing.assert_allclose(Rotation.from_quat(wq[..., [1, 2, 3, 0]].reshape(-1, 4)).as_matrix(),
                               mats.reshape(-1, 3, 3), atol=1e-12)
    assert m.frame_time == 0.0333333
    assert m.fps == 1 / 0.0333333  # 30.00003 fps, not 30
    sk = m.skeleton
    assert sk.rotation_order(sk.index("LeftLeg")) == "X"
    assert sk.rotation_order(sk.index("LeftFoot")) == "ZY"
    assert sk.channels[sk.index("Prop")] == ()
    assert list(sk.position_joints) == [0, 2]
    assert sk.n_channels == 21 - 3
    np.testing.assert_allclose(sk.end_offsets, [[0, 5, 0], [0, -5, 10], [-1, 0, 0]])


def test_one_and_two_channel_joints_against_scipy():
    m = _parse(CANONICAL)
    sk = m.skeleton
    leg, foot = sk.index("LeftLeg"), sk.index("LeftFoot")
    values = reference_read(CANONICAL)[-1]
    r_leg = Rotation.from_euler("X", values[:, 15:16], degrees=True)
    r_foot = Rotation.from_euler("ZY", values[:, 16:18], degrees=True)
    got_leg = Rotation.from_quat(m.rotations[:, leg][:, [1, 2, 3, 0]])
    got_foot = Rotation.from_quat(m.rotations[:, foot][:, [1, 2, 3, 0]])
    assert np.all((r_leg.inv() * got_leg).magnitude() < 1e-12)
    assert np.all((r_foot.inv() * got_foot).magnitude() < 1e-12)


def test_non_root_position_channels_replace_offset():
    m = _parse(CANONICAL)
    head = list(m.skeleton.position_joints).index(m.skeleton.index("Head"))
    np.testing.assert_allclose(m.positions[:, head], [[0.1, 12.4, 1.6], [0.2, 12.6, 1.4], [0, 12.5, 1.5]])
    root = list(m.skeleton.position_joints).index(0)
    np.testing.assert_allclose(m.positions[:, root, 1], [90.0, 91.0, 92.5])  # not OFFSET + channel


def _variants():
    c = CANONICAL
    yield "crlf", c.replace("\n", "\r\n")
    yield "cr", c.replace("\n", "\r")
    yield "spaces", c.replace("\t", "    ")
    yield "trailing-space", c.replace("\n", "  \t\n")
    yield "lowercase-keywords", (c.replace("HIERARCHY", "hierarchy").replace("ROOT", "root")
                                 .replace("JOINT", "joint").replace("OFFSET", "offset")
                                 .replace("CHANNELS", "channels").replace("End Site", "end site")
                                 .replace("MOTION", "motion").replace("Frames:", "frames:")
                                 .replace("Frame Time:", "frame time:").replace("rotation", "ROTATION"))
    yield "braces-inline", c.replace("\n\t{", " {").replace("Site\n\t\t\t{", "Site {")
    yield "bom", "\ufeff" + c
    head, body = c.split("Frame Time: 0.0333333\n")
    nums = body.split()
    yield "wrapped-frames", head + "Frame Time: 0.0333333\n" + "\n".join(
        " ".join(nums[i:i + 7]) for i in range(0, len(nums), 7)) + "\n"
    yield "one-line-frames", head + "Frame Time: 0.0333333\n" + " ".join(nums)
    yield "sci-and-plus", head + "Frame Time: 0.0333333\n" + "\n".join(
        " ".join(f"+{float(x):.6e}" if float(x) >= 0 else f"{float(x):.6E}"
                 for x in body.split("\n")[k].split())
        for k in range(3)) + "\n"
    yield "tabs-in-motion", head + "Frame Time:\t0.0333333\n" + body.replace(" ", "\t")
    yield "no-final-newline", c.rstrip("\n")
    yield "blank-lines", c.replace("\n", "\n\n")


@pytest.mark.parametrize("label,text", list(_variants()), ids=[v[0] for v in _variants()])
def test_grammar_variants_parse_identically(label, text):
    _same(_parse(text), _parse(CANONICAL), atol=1e-9)


def test_joint_names_with_punctuation_and_spaces():
    text = (CANONICAL.replace("ROOT Hips", "ROOT mixamorig:Hips").replace("JOINT Spine", "JOINT Spine.001")
            .replace("JOINT Head", "JOINT Head-Top end").replace("JOINT LeftLeg", "JOINT Left Up Leg"))
    m = _parse(text)
    assert m.skeleton.names[:4] == ("mixamorig:Hips", "Spine.001", "Head-Top end", "Left Up Leg")
    _same(m.replace(skeleton=_parse(CANONICAL).skeleton), _parse(CANONICAL))


def test_several_roots():
    second = """ROOT Ball
{
\tOFFSET 0 0 0
\tCHANNELS 3 Xposition Yposition Zposition
\tEnd Site
\t{
\t\tOFFSET 0 1 0
\t}
}
MOTION"""
    text = CANONICAL.replace("MOTION", second)
    lines = text.split("\n")
    start = lines.index("Frame Time: 0.0333333") + 1
    for k in range(3):
        lines[start + k] += f" {k} {k * 2} {k * 3}"
    m = _parse("\n".join(lines))
    assert list(m.skeleton.roots) == [0, 6]
    np.testing.assert_allclose(m.world_positions()[:, 6], [[0, 0, 0], [1, 2, 3], [2, 4, 6]])


def test_zero_frames():
    head = CANONICAL.split("Frames:")[0]
    m = _parse(head + "Frames: 0\nFrame Time: 0.01\n")
    assert m.n_frames == 0 and m.rotations.shape == (0, 6, 4)


def test_frame_time_kept_exactly():
    for ft in ("0.0333333", "0.008333333333333333", "1e-2", "0.041666667"):
        m = _parse(CANONICAL.replace("0.0333333", ft))
        assert m.frame_time == float(ft)


def test_units_and_up_conversion_on_read():
    ref = _parse(CANONICAL)
    m = parse_bvh(CANONICAL)  # default: file in cm, Y-up; library frame metres, Z-up
    assert (m.skeleton.units, m.skeleton.up) == ("m", "z")
    p = ref.world_positions() / 100.0
    np.testing.assert_allclose(m.world_positions(), np.stack([p[..., 0], -p[..., 2], p[..., 1]], -1),
                               atol=1e-12)


MALFORMED = [
    ("empty", "", None, "empty file"),
    ("no-hierarchy", CANONICAL.replace("HIERARCHY", "HIERARCH"), 1, "expected HIERARCHY"),
    ("no-motion", CANONICAL.split("MOTION")[0], None, "no MOTION"),
    ("unknown-channel", CANONICAL.replace("Zrotation Xrotation Yrotation\n\t\tJOINT Head",
                                          "Zrotation Wrotation Yrotation\n\t\tJOINT Head"), 9,
     "unknown channel"),
    ("channel-count", CANONICAL.replace("CHANNELS 3 Zrotation", "CHANNELS 4 Zrotation"), 9, "declares 4"),
    ("unbalanced-open",
     CANONICAL.replace("\t\t\t}\n\t\t}\n\t}\n\tJOINT LeftLeg", "\t\t\t}\n\t\t}\n\tJOINT LeftLeg"),
     None, "unbalanced braces"),
    ("unbalanced-close", CANONICAL.replace("}\nMOTION", "}\n}\nMOTION"), 44, "unbalanced '}'"),
    ("offset-count", CANONICAL.replace("OFFSET 0.0 10.0 0.0", "OFFSET 0.0 10.0"), 8, "OFFSET needs 3"),
    ("offset-nan", CANONICAL.replace("OFFSET 0.0 10.0 0.0", "OFFSET 0.0 nan 0.0"), 8, "finite"),
    ("offset-word", CANONICAL.replace("OFFSET 0.0 10.0 0.0", "OFFSET 0.0 ten 0.0"), 8, "expected a number"),
    ("unknown-keyword", CANONICAL.replace("\tJOINT Spine", "\tJIONT Spine"), 6, "unknown keyword"),
    ("truncated", CANONICAL.rsplit("\n", 2)[0] + "\n", 48, "truncated MOTION"),
    ("truncated-mid-frame", CANONICAL[:-20], 49, "truncated MOTION"),
    ("too-many", CANONICAL + "1 2 3\n", 50, "more numbers"),
    ("frames-count-word", CANONICAL.replace("Frames: 3", "Frames: three"), 45, "Frames:"),
    ("frames-missing", CANONICAL.replace("Frames: 3\n", ""), 45, "Frames: N"),
    ("frame-time-zero", CANONICAL.replace("0.0333333", "0"), 46, "positive"),
    ("frame-time-negative", CANONICAL.replace("0.0333333", "-0.01"), 46, "positive"),
    ("non-number", CANONICAL.replace("-170.0", "-17O.0"), 48, "expected a number"),
    ("nan-value", CANONICAL.replace("-170.0", "nan"), 48, "expected a number"),
    ("huge-value", CANONICAL.replace("-170.0", "1e999"), 48, "not finite"),
    ("duplicate-joint", CANONICAL.replace("JOINT Prop", "JOINT Spine"), 34, "duplicate joint name"),
    ("joint-outside", "HIERARCHY\nJOINT a\n{\nOFFSET 0 0 0\n}\nMOTION\nFrames: 0\nFrame Time: 1\n", 2,
     "outside"),
    ("no-brace", CANONICAL.replace("JOINT Spine\n\t{", "JOINT Spine\n\tOFFSET 0 0 0 \n\t{"), 7,
     "expected '{'"),
    ("missing-offset", CANONICAL.replace("\t\tOFFSET 0.0 10.0 0.0\n", ""), 6, "has no OFFSET"),
    ("lying-frames", CANONICAL.replace("Frames: 3", "Frames: 1000000000000"), None, "truncated MOTION"),
    ("not-utf8", CANONICAL.replace("Spine", "Sp\udcffine").encode("utf-8", "surrogateescape"), 6, "UTF-8"),
]


@pytest.mark.parametrize("label,text,line,message", MALFORMED, ids=[m[0] for m in MALFORMED])
def test_malformed_files_name_line_and_problem(label, text, line, message):
    with pytest.raises(FormatError) as info:
        _parse(text)
    err = info.value
    assert message in str(err)
    assert err.path == "t.bvh"
    if line is not None:
        assert err.line == line, str(err)
    assert "\n" not in str(err)

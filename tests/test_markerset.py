"""`MarkerSet` and its TOML file: round trip, units and axes, and every malformed case."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from mocap.errors import FormatError, MocapError
from mocap.io.markerset_toml import UNITS, format_markerset, parse_markerset, read_markerset, write_markerset
from mocap.markerset import MarkerSet
from mocap.synth.subject import subject_markerset, subject_skeleton

GOOD = """\
name = "test set"
units = "mm"

[[markers]]
name = "A"
joint = "Hips"
offset = [10, 20.5, -30]

[[markers]]
name = "B"
joint = "Spine"
offset = [0, 0, 100]
weight = 0.5
"""


def test_read_good_file():
    ms = parse_markerset(GOOD)
    assert ms.name == "test set" and ms.names == ("A", "B") and ms.joints == ("Hips", "Spine")
    np.testing.assert_allclose(ms.offsets, [[0.01, 0.0205, -0.03], [0, 0, 0.1]])
    np.testing.assert_array_equal(ms.weights, [1.0, 0.5])
    assert list(ms.check(subject_skeleton())) == [0, 1]


@pytest.mark.parametrize("units", sorted(UNITS))
def test_units(units):
    ms = parse_markerset(GOOD.replace('"mm"', f'"{units}"'))
    np.testing.assert_allclose(ms.offsets[0], np.array([10, 20.5, -30]) * UNITS[units])


def test_y_up_offsets_are_converted():
    ms = parse_markerset(GOOD.replace('units = "mm"', 'units = "m"\nup = "y"'))
    np.testing.assert_allclose(ms.offsets[0], [10, 30, 20.5])  # (x, y, z)_file -> (x, -z, y)


names = st.text(st.characters(blacklist_categories=("Cs",)), min_size=1, max_size=12)
finite = st.floats(-1e3, 1e3, allow_nan=False)


@st.composite
def markersets(draw):
    n = draw(st.integers(1, 8))
    ns = draw(st.lists(names, min_size=n, max_size=n, unique=True))
    js = draw(st.lists(names, min_size=n, max_size=n))
    off = draw(st.lists(st.tuples(finite, finite, finite), min_size=n, max_size=n))
    w = draw(st.lists(st.one_of(st.just(1.0), st.floats(0, 1e3)), min_size=n, max_size=n))
    return MarkerSet(tuple(ns), tuple(js), np.array(off, dtype=float), np.array(w), draw(names))


@settings(max_examples=60, deadline=None)
@given(markersets(), st.sampled_from(sorted(UNITS)))
def test_round_trip(ms, units):
    text = format_markerset(ms, units=units)
    back = parse_markerset(text)
    assert back.names == ms.names and back.joints == ms.joints and back.name == ms.name
    np.testing.assert_array_equal(back.weights, ms.weights)
    if units == "m":
        np.testing.assert_array_equal(back.offsets, ms.offsets)  # shortest round-trip digits: exact
    else:
        np.testing.assert_allclose(back.offsets, ms.offsets, rtol=1e-15, atol=1e-300)
    assert format_markerset(back, units=units) == text or units != "m"


def test_writer_is_deterministic_and_atomic(tmp_path):
    ms = subject_markerset()
    p = write_markerset(ms, tmp_path / "set.toml", decimals=2)
    assert p.read_bytes() == format_markerset(ms, decimals=2)
    assert [x.name for x in tmp_path.iterdir()] == ["set.toml"]  # no temporary file left behind
    back = read_markerset(p)
    np.testing.assert_allclose(back.offsets, ms.offsets, atol=1e-12)
    with pytest.raises(MocapError):
        write_markerset(ms, p, overwrite=False)
    with pytest.raises(ValueError):
        format_markerset(ms, units="ft")


def test_strings_are_escaped():
    ms = MarkerSet(('a "q" \\ b\n\t\x01\x7f é',), ("j",), [[0, 0, 0]], name="x")
    assert parse_markerset(format_markerset(ms)).names == ms.names


BAD = [
    ("duplicate", GOOD.replace('name = "B"', 'name = "A"'), "duplicate marker name 'A'", 10),
    ("unknown key", GOOD.replace("weight = 0.5", "wieght = 0.5"), "unknown key 'wieght'", 13),
    ("unknown top key", GOOD.replace('units = "mm"', 'units = "mm"\ncolour = 1'), "unknown top-level key", 3),
    ("nan offset", GOOD.replace("[0, 0, 100]", "[0, nan, 100]"), "finite", 12),
    ("inf offset", GOOD.replace("[0, 0, 100]", "[0, 0, inf]"), "finite", 12),
    ("bad units", GOOD.replace('"mm"', '"furlong"'), "units must be one of", 2),
    ("units type", GOOD.replace('"mm"', "5"), "units must be one of", 2),
    ("missing units", GOOD.replace('units = "mm"\n', ""), "missing top-level key 'units'", None),
    ("missing name", GOOD.replace('name = "test set"\n', ""), "missing top-level key 'name'", None),
    ("missing offset", GOOD.replace("offset = [0, 0, 100]\n", ""), "marker 2 ('B'): missing 'offset'", 9),
    ("missing joint", GOOD.replace('joint = "Spine"\n', ""), "missing 'joint'", 9),
    ("offset length", GOOD.replace("[0, 0, 100]", "[0, 100]"), "array of 3 numbers", 12),
    ("offset type", GOOD.replace("[0, 0, 100]", '"up"'), "array of 3 numbers", 12),
    ("offset bool", GOOD.replace("[0, 0, 100]", "[0, true, 1]"), "array of 3 numbers", 12),
    ("joint type", GOOD.replace('"Spine"', "3"), "'joint' must be a non-empty string", 11),
    ("empty name", GOOD.replace('name = "B"', 'name = ""'), "'name' must be a non-empty string", 10),
    ("weight", GOOD.replace("weight = 0.5", "weight = -1"), "'weight' must be a finite number >= 0", 13),
    ("weight type", GOOD.replace("= 0.5", '= "heavy"'), "'weight' must be a finite number >= 0", 13),
    ("no markers", GOOD.split("[[markers]]")[0], "no markers", None),
    ("markers type", 'name = "x"\nunits = "m"\nmarkers = 3\n', "array of tables", 3),
    ("set name type", GOOD.replace('"test set"', "[1]"), "'name' must be a string", 1),
    ("up", GOOD.replace('units = "mm"', 'units = "mm"\nup = "x"'), "up must be", 3),
    ("syntax", GOOD.replace("offset = [10, 20.5, -30]", "offset = [10, 20.5,"), "not valid TOML", None),
    ("not utf-8", b'name = "\xff"\nunits = "m"\n', "not UTF-8", 1),
]


@pytest.mark.parametrize(("text", "needle", "line"), [b[1:] for b in BAD], ids=[b[0] for b in BAD])
def test_malformed(text, needle, line):
    with pytest.raises(FormatError) as e:
        parse_markerset(text, name="set.toml")
    assert needle in e.value.message, e.value.message
    assert str(e.value).startswith("set.toml")
    if line is not None:
        assert e.value.line == line, str(e.value)


def test_toml_syntax_error_names_the_line():
    with pytest.raises(FormatError) as e:
        parse_markerset(GOOD.replace("offset = [0, 0, 100]", "offset = [0, 0, 100"))
    assert e.value.line is not None and e.value.line >= 12


def test_check_names_the_missing_joint():
    ms = parse_markerset(GOOD.replace('"Spine"', '"Chest"'))
    with pytest.raises(MocapError, match="marker 'B' is on joint 'Chest', which the skeleton does not have"):
        ms.check(subject_skeleton())


def test_container_validation():
    with pytest.raises(ValueError, match="duplicate marker name"):
        MarkerSet(("a", "a"), ("j", "j"), np.zeros((2, 3)))
    with pytest.raises(ValueError, match="not finite"):
        MarkerSet(("a",), ("j",), [[0, np.nan, 0]])
    with pytest.raises(ValueError, match="disagree"):
        MarkerSet(("a", "b"), ("j",), np.zeros((2, 3)))
    ms = subject_markerset()
    sub = ms.select(["RTOE", "LFHD"])
    assert sub.names == ("RTOE", "LFHD") and sub.joints == ("RightFoot", "Head")
    with pytest.raises(KeyError, match="XYZ"):
        ms.index("XYZ")
    assert not ms.offsets.flags.writeable


def test_read_missing_file(tmp_path):
    with pytest.raises(MocapError, match="cannot read"):
        read_markerset(tmp_path / "nope.toml")

"""TRC marker files: OpenSim's layout, exact round trip within the written precision, real-world variants."""

from __future__ import annotations

import time

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from mocap.errors import FormatError, MocapError
from mocap.io.trc import UNITS, default_decimals, format_trc, parse_trc, read_trc, write_trc
from mocap.markerset import Markers

# As OpenSim's TRCFileAdapter writes it (tabs, trailing tabs, an empty 6th line), Y-up millimetres.
OPENSIM = (
    "PathFileType\t4\t(X/Y/Z)\twalk.trc\n"
    "DataRate\tCameraRate\tNumFrames\tNumMarkers\tUnits\tOrigDataRate\tOrigDataStartFrame\tOrigNumFrames\n"
    "100\t100\t3\t2\tmm\t100\t1\t3\n"
    "Frame#\tTime\tLASI\t\t\tRASI\t\t\t\n"
    "\t\tX1\tY1\tZ1\tX2\tY2\tZ2\t\n"
    "\n"
    "1\t0\t100.5\t1000\t-20\t-100.5\t1000\t-20\t\n"
    "2\t0.01\t101.5\t1001\t-21\t\t\t\t\n"
    "3\t0.02\t102.5\t1002\t-22\t-102.5\t1002\t-22\t\n"
)


def test_read_opensim_layout():
    m = parse_trc(OPENSIM)
    assert m.names == ("LASI", "RASI") and m.rate == 100.0 and m.n_frames == 3
    np.testing.assert_array_equal(m.frames, [1, 2, 3])
    np.testing.assert_allclose(m.times, [0, 0.01, 0.02])
    # Y-up millimetres -> Z-up metres: (x, y, z)_file -> (x, -z, y).
    np.testing.assert_allclose(m.positions[0, 0], [0.1005, 0.02, 1.0])
    assert np.isnan(m.positions[1, 1]).all() and m.visible().sum() == 5
    z = parse_trc(OPENSIM, up="z")
    np.testing.assert_allclose(z.positions[0, 0], [0.1005, 1.0, -0.02])


def test_written_layout_matches_opensim():
    m = parse_trc(OPENSIM)
    text = format_trc(m, decimals=1, filename="walk.trc").decode()
    lines = text.split("\n")
    assert lines[0] == "PathFileType\t4\t(X/Y/Z)\twalk.trc"
    assert lines[1:6] == OPENSIM.split("\n")[1:6]
    assert lines[6] == "1\t0.00000000\t100.5\t1000.0\t-20.0\t-100.5\t1000.0\t-20.0\t"
    assert lines[7] == "2\t0.01000000\t101.5\t1001.0\t-21.0\t\t\t\t"  # missing marker: empty cells
    assert text.endswith("\t\n") and "\r" not in text


@st.composite
def takes(draw):
    f = draw(st.integers(0, 12))
    n = draw(st.integers(0, 5))
    pos = draw(hnp.arrays(np.float64, (f, n, 3), elements=st.floats(-5, 5, allow_nan=False)))
    gaps = draw(hnp.arrays(np.bool_, (f, n)))
    pos[gaps] = np.nan
    names = draw(st.lists(st.text(st.characters(blacklist_categories=("Cs", "Cc", "Zs", "Zl", "Zp")),
                                  min_size=1, max_size=8), min_size=n, max_size=n, unique=True))
    rate = draw(st.sampled_from([30.0, 100.0, 120.0, 29.97, 1000.0 / 3]))
    return Markers(tuple(names), pos, rate)


@settings(max_examples=80, deadline=None)
@given(takes(), st.sampled_from(["mm", "m", "cm"]), st.sampled_from(["y", "z"]))
def test_round_trip(m, units, up):
    text = format_trc(m, units=units, up=up)
    back = parse_trc(text, up=up)
    assert back.names == m.names and back.rate == m.rate
    np.testing.assert_array_equal(back.frames, m.frames)
    np.testing.assert_allclose(back.times, m.times, atol=5e-9)
    np.testing.assert_array_equal(np.isnan(back.positions), np.isnan(m.positions))
    half_step = 0.5 * 10.0 ** -default_decimals(units) * UNITS[units]
    np.testing.assert_allclose(back.positions, m.positions, rtol=0, atol=half_step * (1 + 1e-9) + 1e-15)
    assert format_trc(back, units=units, up=up) == text  # a second trip is byte-identical


def test_write_file(tmp_path):
    m = parse_trc(OPENSIM)
    p = write_trc(tmp_path / "out.trc", m, units="m")
    assert p.read_text().startswith("PathFileType\t4\t(X/Y/Z)\tout.trc\n")
    back = read_trc(p)
    np.testing.assert_allclose(back.positions, m.positions, atol=5e-9)
    with pytest.raises(MocapError):
        write_trc(p, m, overwrite=False)
    with pytest.raises(ValueError):
        format_trc(m, units="in")


def _v(old, new):
    assert old in OPENSIM
    return OPENSIM.replace(old, new)


VARIANTS = {
    "crlf": OPENSIM.replace("\n", "\r\n"),
    "cr": OPENSIM.replace("\n", "\r"),
    "bom": "\ufeff" + OPENSIM,
    "no blank 6th line": OPENSIM.replace("\t\n\n1\t", "\t\n1\t"),
    "blank lines at the end and inside": OPENSIM.replace("\n2\t", "\n\n  \n2\t") + "\n\n",
    "no trailing tabs": "\n".join(line.rstrip("\t") for line in OPENSIM.split("\n")),
    "header whitespace": _v("100\t100\t3\t2\tmm\t100\t1\t3", "  100 \t 100\t\t3   2  mm 100 1 3 "),
    "keys reordered": OPENSIM.replace("DataRate\tCameraRate", "CameraRate\tDataRate"),
    "nan cells": _v("-21\t\t\t\t", "-21\tNaN\tnan\t-nan\t"),
    "spaces in cells": OPENSIM.replace("\t100.5\t", "\t 100.5 \t"),
    "upper-case units": OPENSIM.replace("\tmm\t", "\tMM\t"),
}


@pytest.mark.parametrize("text", VARIANTS.values(), ids=VARIANTS.keys())
def test_real_world_variants(text):
    ref = parse_trc(OPENSIM)
    m = parse_trc(text)
    assert m.names == ref.names and m.rate == ref.rate
    np.testing.assert_array_equal(m.positions, ref.positions)
    np.testing.assert_array_equal(m.frames, ref.frames)


def test_short_rows_are_missing_trailing_markers():
    m = parse_trc(OPENSIM.replace("2\t0.01\t101.5\t1001\t-21\t\t\t\t", "2\t0.01\t101.5\t1001\t-21"))
    assert np.isnan(m.positions[1, 1]).all() and np.isfinite(m.positions[1, 0]).all()
    m = parse_trc(OPENSIM.replace("-102.5\t1002\t-22\t\n", "-102.5\t\n"))  # partial marker: missing
    assert np.isnan(m.positions[2, 1]).all()


@pytest.mark.parametrize("units,scale", [("m", 1.0), ("cm", 0.01), ("mm", 0.001)])
def test_units(units, scale):
    m = parse_trc(OPENSIM.replace("\tmm\t", f"\t{units}\t"), up="z")
    np.testing.assert_allclose(m.positions[0, 0], np.array([100.5, 1000, -20]) * scale)


BAD = [
    ("numframes", _v("100\t100\t3\t2", "100\t100\t4\t2"), "NumFrames is 4 but the file has 3", 3),
    ("numframes short", _v("100\t100\t3\t2", "100\t100\t2\t2"), "NumFrames is 2", 3),
    ("non-numeric", _v("\t1001\t", "\t1o01\t"), "column 4 (Y1): expected a number, found '1o01'",
     8),
    ("two numbers in a cell", _v("\t1001\t", "\t10 01\t"), "column 4 (Y1): expected a number",
     8),
    ("too many cells", _v("-22\t-102.5\t1002\t-22\t\n", "-22\t-102.5\t1002\t-22\t7\n"),
     "column 9: more values than the 8 columns", 9),
    ("missing frame", _v("\n3\t0.02", "\n\t0.02"), "column 1 (Frame#) is empty", 9),
    ("fractional frame", _v("\n3\t0.02", "\n3.5\t0.02"), "whole number", 9),
    ("names vs count", _v("\tRASI\t\t\t", ""), "NumMarkers is 2 but line 4 names 1", 4),
    ("xyz labels", _v("\tX2\tY2\tZ2", ""), "expected 6 coordinate labels", 5),
    ("missing key", _v("\tUnits", ""), "header key 'Units' missing", 2),
    ("values vs keys", _v("\t1\t3\n", "\t1\n"), "8 header keys on line 2 but 7 values", 3),
    ("bad units", _v("\tmm\t", "\tft\t"), "Units must be one of", 3),
    ("bad rate", _v("100\t100\t3", "fast\t100\t3"), "DataRate must be a number", 3),
    ("zero rate", _v("100\t100\t3", "0\t100\t3"), "DataRate must be a positive", 3),
    ("bad count", _v("\t3\t2\tmm", "\t3\t2.5\tmm"), "NumMarkers must be a whole number", 3),
    ("not trc", "Frame,Time\n1,2\n3,4\n5,6\n7,8\n", "expected 'PathFileType'", 1),
    ("truncated header", "PathFileType\t4\t(X/Y/Z)\tx.trc\nDataRate\n", "truncated header", 3),
    ("frame labels", _v("Frame#\tTime", "Frame\tTime"), "expected 'Frame#' and 'Time'", 4),
    ("duplicate names", _v("\tRASI\t", "\tLASI\t"), "marker 'LASI' is named twice", 4),
    ("overflow", _v("\t1001\t", "\t1e999\t"), "not finite", 8),
]


@pytest.mark.parametrize(("text", "needle", "line"), [b[1:] for b in BAD], ids=[b[0] for b in BAD])
def test_malformed(text, needle, line):
    with pytest.raises(FormatError) as e:
        parse_trc(text, name="take.trc")
    assert needle in e.value.message, e.value.message
    assert e.value.line == line, str(e.value)
    assert str(e.value).startswith(f"take.trc:{line}:")


def test_empty_and_missing_files(tmp_path):
    with pytest.raises(FormatError, match="empty file"):
        parse_trc(b"")
    with pytest.raises(MocapError, match="cannot read"):
        read_trc(tmp_path / "nope.trc")


def test_writer_rejects_bad_values():
    bad = Markers(("A",), np.full((1, 1, 3), np.inf), 100.0)
    with pytest.raises(ValueError, match="finite"):
        format_trc(bad)
    for name in ("A\tB", " A", "A\n"):
        with pytest.raises(ValueError, match="no tabs"):
            format_trc(Markers((name,), np.zeros((1, 1, 3)), 100.0))


def test_big_file_is_parsed_vectorised():
    rng = np.random.default_rng(0)
    pos = rng.normal(size=(20000, 40, 3))
    pos[rng.uniform(size=(20000, 40)) < 0.05] = np.nan
    m = Markers(tuple(f"M{i}" for i in range(40)), pos, 240.0)
    text = format_trc(m)
    t0 = time.perf_counter()
    back = parse_trc(text)
    elapsed = time.perf_counter() - t0
    np.testing.assert_allclose(back.positions, pos, atol=5e-9)
    assert elapsed < 5.0, f"{len(text) / 1e6:.1f} MB parsed in {elapsed:.2f} s"

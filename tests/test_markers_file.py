"""Marker files by extension: TRC / C3D dispatch, default up axes, round trips of names, positions, rate,
gaps and residuals."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from mocap.errors import MocapError, UsageError
from mocap.io.markers_file import marker_format, read_markers, read_markers_info, write_markers
from mocap.io.trc import read_trc
from mocap.markerset import Markers


def _take(f=6, m=3):
    rng = np.random.default_rng(3)
    pos = rng.normal(0, 1, (f, m, 3))
    pos[1, 0] = np.nan
    return Markers(tuple(f"M{i}" for i in range(m)), pos, 120.0, residuals=np.full((f, m), 0.0005))


@pytest.mark.parametrize("name,fmt", [("a.trc", "trc"), ("a.TRC", "trc"), ("b.c3d", "c3d"), ("b.C3D", "c3d")])
def test_format_by_extension(name, fmt):
    assert marker_format(name) == fmt


@pytest.mark.parametrize("name", ["a.csv", "a", "a.trc.bak"])
def test_other_extensions_are_usage_errors(tmp_path, name):
    with pytest.raises(UsageError, match="must end in .trc or .c3d"):
        read_markers(tmp_path / name)
    with pytest.raises(UsageError, match=name.split(".")[-1] if "." in name else "no extension"):
        write_markers(tmp_path / name, _take())


def test_default_up_axes(tmp_path):
    m = _take()
    write_markers(tmp_path / "a.trc", m)
    raw = read_trc(tmp_path / "a.trc", up="z")  # the file's own axes: Y-up, as OpenSim writes it
    np.testing.assert_allclose(raw.positions[..., 1], m.positions[..., 2], atol=1e-8)
    write_markers(tmp_path / "a.c3d", m)
    _, info = read_markers_info(tmp_path / "a.c3d")
    assert info["up"] == "z" and info["units"] == "mm"
    np.testing.assert_allclose(read_markers(tmp_path / "a.c3d", up="z").positions, m.positions, rtol=1e-7)
    write_markers(tmp_path / "y.c3d", m, up="y")
    np.testing.assert_allclose(read_markers(tmp_path / "y.c3d", up="y").positions, m.positions, rtol=1e-7)
    assert not np.allclose(read_markers(tmp_path / "y.c3d").positions[0, 1], m.positions[0, 1])


def test_overwrite_and_units(tmp_path):
    m = _take()
    write_markers(tmp_path / "a.c3d", m)
    with pytest.raises(MocapError, match="already exists"):
        write_markers(tmp_path / "a.c3d", m)
    write_markers(tmp_path / "a.c3d", m, units="in", overwrite=True)
    assert read_markers_info(tmp_path / "a.c3d")[1]["units"] == "in"
    with pytest.raises(UsageError, match="TRC units"):
        write_markers(tmp_path / "b.trc", m, units="in")
    write_markers(tmp_path / "b.trc", m, units="cm")
    assert read_markers_info(tmp_path / "b.trc")[1]["units"] == "cm"


@st.composite
def takes(draw):
    f = draw(st.integers(1, 10))
    n = draw(st.integers(1, 4))
    pos = draw(hnp.arrays(np.float64, (f, n, 3), elements=st.floats(-3, 3, allow_nan=False)))
    gaps = draw(hnp.arrays(np.bool_, (f, n)))
    pos[gaps] = np.nan
    res = draw(hnp.arrays(np.float64, (f, n), elements=st.floats(0, 0.002, allow_nan=False)))
    names = draw(st.lists(st.from_regex(r"[A-Za-z][A-Za-z0-9_]{0,7}", fullmatch=True), min_size=n, max_size=n,
                          unique=True))
    rate = draw(st.sampled_from([50.0, 100.0, 120.0, 240.0]))
    return Markers(tuple(names), pos, rate, residuals=res)


@settings(max_examples=40, deadline=None)
@given(takes(), st.sampled_from(["trc", "c3d"]), st.sampled_from(["mm", "cm", "m"]))
def test_round_trip(tmp_path_factory, m, fmt, units):
    path = tmp_path_factory.mktemp("mk") / f"t.{fmt}"
    write_markers(path, m, units=units)
    back = read_markers(path)
    assert back.names == m.names and back.rate == m.rate and back.n_frames == m.n_frames
    np.testing.assert_array_equal(back.frames, m.frames)
    np.testing.assert_array_equal(np.isnan(back.positions), np.isnan(m.positions))
    if fmt == "trc":  # fixed decimals resolving 1e-8 m
        np.testing.assert_allclose(back.positions, m.positions, rtol=0, atol=0.5e-8 * (1 + 1e-6) + 1e-15)
        assert back.residuals is None  # TRC has no residuals
    else:  # 32-bit floats; residuals 8 bits x |scale| (1e-5 m here)
        np.testing.assert_allclose(back.positions, m.positions, rtol=2 ** -23, atol=1e-30)
        vis = m.visible()
        assert (np.abs(back.residuals - m.residuals)[vis] <= 1e-5 * (1 + 1e-6)).all()
        assert np.isnan(back.residuals[~vis]).all()


def test_what_a_format_cannot_store_is_a_one_line_error(tmp_path):
    bad_name = Markers(("A\tB",), np.zeros((2, 1, 3)), 100.0)
    with pytest.raises(MocapError, match=r"a\.trc: cannot write this take as TRC: .*no tabs"):
        write_markers(tmp_path / "a.trc", bad_name)
    gappy = Markers(("A",), np.zeros((3, 1, 3)), 100.0, frames=[1, 2, 5])
    with pytest.raises(MocapError, match=r"a\.c3d: cannot write this take as C3D: .*consecutive"):
        write_markers(tmp_path / "a.c3d", gappy)
    write_markers(tmp_path / "ok.trc", gappy)  # TRC stores frame numbers
    np.testing.assert_array_equal(read_markers(tmp_path / "ok.trc").frames, [1, 2, 5])
    assert sorted(p.name for p in tmp_path.iterdir()) == ["ok.trc"]

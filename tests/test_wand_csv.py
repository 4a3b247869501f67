"""Wand detection CSV (``mocap.io.wand_csv``): writer, reader, round trips and the synth re-export."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from test_synth_calibration_data import HI, LO, ring_rig

from mocap.io.wand_csv import WandDetections, format_wand_csv, read_wand_csv, write_wand_csv
from mocap.synth.calibration_data import wand_detections, wand_wave


def read_wand_csv_text(tmp_path, lines, names):
    p = tmp_path / "plain.csv"
    p.write_text("\n".join(lines) + "\n")
    return read_wand_csv(p, names)


def test_wand_csv(tmp_path):
    rig = ring_rig(3)
    w = wand_wave(LO, HI, 2.0, 50.0, seed=4)
    det = wand_detections(rig, w, seed=4)
    path = write_wand_csv(tmp_path / "wand.csv", det, rig.names)
    text = path.read_text()
    lines = text.splitlines()
    assert lines[0] == "frame,camera,x,y,marker"
    f, cam, x, y, m = lines[1].split(",")
    assert cam in rig.names and len(x.split(".")[1]) == 4 and m in "012"
    back = read_wand_csv(path, rig.names)
    assert np.array_equal(back.frame, det.frame) and np.array_equal(back.camera, det.camera)
    assert np.array_equal(back.marker, det.marker)
    assert np.abs(back.xy - det.xy).max() <= 5e-5
    plain = format_wand_csv(det, rig.names, marker=False).decode().splitlines()
    assert plain[0] == "frame,camera,x,y" and len(plain) == len(lines)
    assert read_wand_csv_text(tmp_path, plain, rig.names).marker.tolist() == [-1] * len(det)
    again = write_wand_csv(tmp_path / "again.csv", wand_detections(rig, wand_wave(LO, HI, 2.0, 50.0, seed=4),
                                                                   seed=4), rig.names)
    assert again.read_bytes() == path.read_bytes()  # deterministic
    with pytest.raises(ValueError, match="unknown camera"):
        read_wand_csv(path, rig.names[:1])


def test_empty_bom_and_crlf(tmp_path):
    z = np.zeros(0, np.int64)
    empty = WandDetections(z, z, np.zeros((0, 2)), z)
    assert format_wand_csv(empty, ["a"]) == b"frame,camera,x,y,marker\n"
    assert len(read_wand_csv(write_wand_csv(tmp_path / "e.csv", empty, ["a"]), ["a"])) == 0
    p = tmp_path / "bom.csv"
    p.write_bytes(b"\xef\xbb\xbfframe,camera,x,y\r\n3,b,1.5,-2.25\r\n")
    d = read_wand_csv(p, ["a", "b"])
    assert d.frame.tolist() == [3] and d.camera.tolist() == [1] and d.marker.tolist() == [-1]
    assert d.xy.tolist() == [[1.5, -2.25]]
    with pytest.raises(ValueError, match="must not contain ','"):
        format_wand_csv(empty, ["a,b"])


def test_messages_name_file_and_line(tmp_path):
    p = tmp_path / "bad.csv"
    p.write_text("frame,camera,x,y\n0,a,1,2\n1,a,x,2\n")
    with pytest.raises(ValueError, match=r"bad\.csv: line 3: x: expected a number, found 'x'"):
        read_wand_csv(p, ["a"])
    p.write_text("frame,cam,x,y\n")
    with pytest.raises(ValueError, match=r"line 1: header 'frame,cam,x,y', expected frame,camera,x,y\["):
        read_wand_csv(p, ["a"])
    p.write_text("frame,camera,x,y\n-1,a,1,2\n")
    with pytest.raises(ValueError, match=r"line 2: frame: expected a whole number >= 0"):
        read_wand_csv(p, ["a"])


@st.composite
def detections(draw):
    n = draw(st.integers(0, 30))
    frame = np.array(draw(st.lists(st.integers(0, 2**40), min_size=n, max_size=n)), np.int64)
    cam = np.array(draw(st.lists(st.integers(0, 2), min_size=n, max_size=n)), np.int64)
    # pixels on the 4-decimal grid, so the round trip is exact
    xy = np.array(draw(st.lists(st.integers(-10**8, 10**8), min_size=2 * n, max_size=2 * n)),
                  np.float64).reshape(n, 2) / 1e4
    marker = np.array(draw(st.lists(st.integers(0, 2), min_size=n, max_size=n)), np.int64)
    return WandDetections(frame, cam, xy, marker)


@settings(max_examples=60, deadline=None)
@given(detections(), st.booleans())
def test_round_trip(tmp_path_factory, det, with_marker):
    names = ["cam01", "cam02", "c3"]
    path = write_wand_csv(tmp_path_factory.mktemp("w") / "w.csv", det, names, marker=with_marker)
    back = read_wand_csv(path, names)
    assert np.array_equal(back.frame, det.frame) and np.array_equal(back.camera, det.camera)
    assert np.array_equal(back.xy, det.xy)
    assert np.array_equal(back.marker, det.marker if with_marker else np.full(len(det), -1))


def test_synth_reexport_is_the_same():
    """The old import path (``mocap.synth.calibration_data``) names the very same objects."""
    import mocap.io.wand_csv as io_mod
    import mocap.synth.calibration_data as synth_mod

    for name in ("WandDetections", "format_wand_csv", "write_wand_csv", "read_wand_csv"):
        assert getattr(synth_mod, name) is getattr(io_mod, name)
        assert name in synth_mod.__all__

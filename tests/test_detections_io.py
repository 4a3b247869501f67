"""The Detections container and the detections CSV / npz files: exact round trips and errors naming lines."""

from __future__ import annotations

import time

import numpy as np
import pytest

from mocap.detections import Detections
from mocap.errors import FormatError
from mocap.io.detections import format_detections_csv, read_detections, write_detections

CAMS = ("cam01", "cam02", "cam03")


def random_det(n=500, seed=0, labelled=True, confidence=True):
    rng = np.random.default_rng(seed)
    xy = rng.uniform(0, 2048, (n, 2))
    xy[:5] = [[0.0, -0.0], [1e-300, 5e-324], [1 / 3, 2047.0], [1e-5, 123456.789], [0.1, 0.2]]
    return Detections(rng.integers(0, 50, n), rng.integers(0, 3, n), xy, CAMS,
                      rng.integers(-1, 4, n) if labelled else None, ("LASI", "RASI", "L,KNE", 'R"KNE'),
                      rng.uniform(0, 1, n) if confidence else None)


def same(a, b):
    assert a.camera_names == b.camera_names
    for k in ("frame", "camera", "xy", "label"):
        np.testing.assert_array_equal(getattr(a, k), getattr(b, k), err_msg=k)
    assert (a.confidence is None) == (b.confidence is None)
    if a.confidence is not None:
        np.testing.assert_array_equal(a.confidence, b.confidence)


def test_container_sorts_and_helpers():
    d = Detections([2, 0, 2, 1, 0], [1, 2, 0, 0, 2], [[1, 1], [2, 2], [3, 3], [4, 4], [5, 5]], CAMS)
    np.testing.assert_array_equal(d.frame, [0, 0, 1, 2, 2])
    np.testing.assert_array_equal(d.camera, [2, 2, 0, 0, 1])
    np.testing.assert_array_equal(d.xy[:2, 0], [2, 5])  # stable within a frame and camera
    assert len(d) == 5 and d.n_frames == 3 and not d.labelled and np.all(d.label == -1)
    np.testing.assert_array_equal(d.counts_per_frame_camera(), [[0, 0, 2], [1, 0, 0], [1, 1, 0]])
    assert d.counts_per_frame_camera(4).shape == (4, 3)
    off = d.offsets()
    assert off[-1] == 5 and off[2 * 3] == 3 and off[2 * 3 + 1] == 4
    r = d.for_frame_range(1, 3, renumber=True)
    np.testing.assert_array_equal(r.frame, [0, 1, 1])
    np.testing.assert_array_equal(d.for_frame_range(1, 2).frame, [1])
    assert len(d.for_camera("cam03")) == 2 and len(d.for_camera(0)) == 2
    assert len(d.select(d.frame == 2)) == 2
    assert "5 detections" in repr(d)
    with pytest.raises(ValueError):
        Detections([0], [3], [[0, 0]], CAMS)
    with pytest.raises(ValueError):
        Detections([-1], [0], [[0, 0]], CAMS)
    with pytest.raises(ValueError):
        Detections([0], [0], [[np.nan, 0]], CAMS)
    with pytest.raises(ValueError):
        Detections([0], [0], [[0, 0]], CAMS, [2], ("a",))
    empty = Detections(np.zeros(0), np.zeros(0), np.zeros((0, 2)), CAMS)
    assert empty.n_frames == 0 and empty.counts_per_frame_camera().shape == (0, 3)


@pytest.mark.parametrize("ext", ["csv", "npz"])
@pytest.mark.parametrize("labelled, confidence", [(True, True), (False, False), (True, False)])
def test_round_trip_exact_deterministic(tmp_path, ext, labelled, confidence):
    d = random_det(labelled=labelled, confidence=confidence)
    p = write_detections(tmp_path / f"d.{ext}", d)
    back = read_detections(p, camera_names=CAMS, label_names=d.label_names)
    same(d, back)
    first = p.read_bytes()
    write_detections(p, back)
    assert p.read_bytes() == first
    auto = read_detections(p)  # names from the file
    assert auto.camera_names == CAMS
    if labelled:
        assert set(auto.label_names) <= set(d.label_names)
        np.testing.assert_array_equal(np.array(auto.label_names + ("",))[auto.label],
                                      np.array(d.label_names + ("",))[d.label])


def test_csv_layout():
    d = Detections([0, 0, 1], [0, 1, 0], [[1.5, 2.0], [1e-5, 3.25], [0.1, 1 / 3]], ("cam 1", "c,2"),
                   [0, -1, 1], ("L", "R"))
    text = format_detections_csv(d).decode()
    assert text == ('frame,camera,x,y,label\n0,cam 1,1.5,2.0,L\n0,"c,2",1e-05,3.25,\n'
                    '1,cam 1,0.1,0.3333333333333333,R\n')


@pytest.mark.parametrize("ext", ["csv", "npz"])
def test_unicode_names(tmp_path, ext):
    d = Detections([0, 1, 1], [0, 1, 0], [[1, 2], [3, 4], [5, 6]], ["kamera_ü", "相机"], [0, -1, 1],
                   ["Läbel", "b"])
    back = read_detections(write_detections(tmp_path / f"u.{ext}", d))
    assert back.camera_names == d.camera_names and back.label_names == d.label_names
    np.testing.assert_array_equal(back.label, d.label)


def test_read_variants(tmp_path):
    p = tmp_path / "v.csv"
    p.write_bytes(b'\xef\xbb\xbfFrame, Camera ,x,y,confidence\r\n0,camB,1,2,0.5\r\n\r\n1, camA ,3.5,4,1\r\n'
                  b'1,"cam""C",5,6,0.25\r\n')
    d = read_detections(p)
    assert d.camera_names == ('cam"C', "camA", "camB")  # sorted (byte order)
    np.testing.assert_array_equal(d.camera, [2, 0, 1])  # sorted by (frame, camera index)
    np.testing.assert_array_equal(d.xy, [[1, 2], [5, 6], [3.5, 4]])
    np.testing.assert_array_equal(d.confidence, [0.5, 0.25, 1])
    d2 = read_detections(p, camera_names=("x", 'cam"C', "camB", "camA"))
    np.testing.assert_array_equal(d2.camera, [2, 1, 3])
    q = tmp_path / "empty.csv"
    q.write_text("frame,camera,x,y\n")
    assert len(read_detections(q, camera_names=CAMS)) == 0


@pytest.mark.parametrize(
    "body, match, line",
    [
        ("0,cam01,1,2\n1,cam01,abc,2\n", r"x: expected a number, found 'abc'", 3),
        ("0,cam01,1,2\n\n1,cam01,1.5\n", r"expected 4 fields \(frame,camera,x,y\), found 3", 4),
        ("0,cam01,1,2\n1,cam01,1,2,3\n", r"expected 4 fields", 3),
        ("0,cam01,1,2\n1.5,cam01,1,2\n", r"frame: expected a whole number, found '1.5'", 3),
        ("0,cam01,1,2\n-1,cam01,1,2\n", r"frame: expected a whole number >= 0", 3),
        ("0,cam01,1,2\n1,cam01,nan,2\n", r"x: expected a finite number", 3),
        ("0,cam01,1,2\n\n1,cam01,1,inf\n", r"y: expected a finite number", 4),
        ("0,cam01,1,2\n1,,1,2\n", r"camera: empty name", 3),
        ("0,cam01,1,2\n0,cam09,1,2\n1,cam09,1,2\n", r"camera: unknown name 'cam09' \(expected one of", 3),
        ("0,cam01,1,\n", r"y: expected a number, found ''", 2),
    ],
)
def test_errors_name_the_line(tmp_path, body, match, line):
    p = tmp_path / "bad.csv"
    p.write_text("frame,camera,x,y\n" + body)
    with pytest.raises(FormatError, match=match) as e:
        read_detections(p, camera_names=CAMS)
    assert e.value.line == line and str(p) in str(e.value)


def test_header_and_file_errors(tmp_path):
    p = tmp_path / "h.csv"
    for header, match in [("frame,camera,x\n", "missing column 'y'"),
                          ("frame,camera,x,y,z\n", "unknown column 'z'"),
                          ("frame,camera,x,y,x\n", "repeated column 'x'")]:
        p.write_text(header + "0,cam01,1,2\n")
        with pytest.raises(FormatError, match=match) as e:
            read_detections(p)
        assert e.value.line == 1
    with pytest.raises(FormatError, match="cannot read"):
        read_detections(tmp_path / "nope.csv")
    p.write_text("frame,camera,x,y\n0,cam01,1,2\n0," + "c" * 2000 + ",1,2\n")
    with pytest.raises(FormatError, match="line of 2006 characters") as e:
        read_detections(p)
    assert e.value.line == 3
    p.write_text("frame,camera,x,y,label\n0,cam01,1,2,LKNE\n")
    with pytest.raises(FormatError, match="label: unknown name 'LKNE'") as e:
        read_detections(p, label_names=("RKNE",))
    assert e.value.line == 2
    z = tmp_path / "bad.npz"
    np.savez(z, frame=np.zeros(2, np.int64), camera=np.array(["a", "b"]), x=np.zeros(2))
    with pytest.raises(FormatError, match="missing array 'y'"):
        read_detections(z)
    np.savez(z, frame=np.zeros(2, np.int64), camera=np.array(["a", "b"]), x=np.zeros(2), y=np.zeros(3))
    with pytest.raises(FormatError, match="array 'y': expected shape"):
        read_detections(z)
    np.savez(z, frame=np.zeros(2, np.int64), camera=np.array(["a", "zz"]), x=np.zeros(2), y=np.zeros(2))
    with pytest.raises(FormatError, match="unknown name 'zz'"):
        read_detections(z, camera_names=("a",))
    d = read_detections(z)
    assert d.camera_names == ("a", "zz")


def test_large_file_is_fast(tmp_path):
    n = 300_000
    rng = np.random.default_rng(1)
    d = Detections(np.sort(rng.integers(0, 1200, n)), rng.integers(0, 3, n), rng.uniform(0, 2048, (n, 2)),
                   CAMS)
    t0 = time.perf_counter()
    p = write_detections(tmp_path / "big.csv", d)
    t1 = time.perf_counter()
    back = read_detections(p, camera_names=CAMS)
    t2 = time.perf_counter()
    same(d, back)
    assert t1 - t0 < 5 and t2 - t1 < 5, (t1 - t0, t2 - t1)


# ------------------------------------------------------------------------- broken files: the reliability bugs


def _npz_bytes_of(arrays):
    import io
    import zipfile

    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w", compression=zipfile.ZIP_DEFLATED) as zf:
        for k, v in arrays.items():
            m = io.BytesIO()
            np.lib.format.write_array(m, np.asarray(v))
            zf.writestr(f"{k}.npy", m.getvalue())
    return buf.getvalue()


GOOD = {"frame": np.array([0, 0, 1]), "camera": np.array([0, 1, 0]), "x": np.array([1.0, 2.0, 3.0]),
        "y": np.array([4.0, 5.0, 6.0]), "camera_names": np.array(["cam01", "cam02"])}


def test_npz_not_a_zip(tmp_path):
    """An empty file or junk named .npz: 'not an .npz (zip) file', never numpy's allow_pickle advice."""
    for name, data in (("empty.npz", b""), ("junk.npz", b"\x93NUMPY junk \x00\xff" * 20)):
        p = tmp_path / name
        p.write_bytes(data)
        with pytest.raises(FormatError, match=r"not an \.npz \(zip\) file") as e:
            read_detections(p)
        assert str(p) in str(e.value) and "pickle" not in str(e.value)


def test_npz_header_declaring_too_much_is_not_allocated(tmp_path):
    """An .npy member whose header declares 10^12 elements: refused from the header and the member's
    size, without allocating (the message names the array, the shape and the sizes)."""
    import io
    import zipfile

    head = "{'descr': '<i8', 'fortran_order': False, 'shape': (1000000000000,), }"
    head = head + " " * (63 - (len(head) + 10) % 64) + "\n"
    lie = np.lib.format.magic(1, 0) + np.uint16(len(head)).tobytes() + head.encode() + bytes(16)
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w") as zf:
        zf.writestr("frame.npy", lie)
        for k, v in GOOD.items():
            if k != "frame":
                m = io.BytesIO()
                np.lib.format.write_array(m, v)
                zf.writestr(f"{k}.npy", m.getvalue())
    p = tmp_path / "lie.npz"
    p.write_bytes(buf.getvalue())
    t = time.perf_counter()
    with pytest.raises(FormatError, match=r"array 'frame': the header declares shape \(1000000000000,\) of "
                                          r"int64 \(8000000000000 bytes\), the member holds at most"):
        read_detections(p)
    assert time.perf_counter() - t < 1.0


def test_npz_unknown_compression_and_complex(tmp_path):
    import struct

    data = bytearray(_npz_bytes_of(GOOD))
    for sig, off in ((b"PK\x03\x04", 8), (b"PK\x01\x02", 10)):
        i = data.find(sig)
        while i >= 0:
            data[i + off:i + off + 2] = struct.pack("<H", 99)
            i = data.find(sig, i + 4)
    p = tmp_path / "method.npz"
    p.write_bytes(bytes(data))
    with pytest.raises(FormatError, match="not a readable .npz: 'That compression method is not supported'"):
        read_detections(p)
    p = tmp_path / "complex.npz"
    p.write_bytes(_npz_bytes_of({**GOOD, "x": np.array([1 + 1j, 2, 3])}))
    with pytest.raises(FormatError, match=r"array 'x': expected real numbers, found complex128"):
        read_detections(p)
    p = tmp_path / "object.npz"
    p.write_bytes(_npz_bytes_of({**GOOD, "x": np.array([1, "a", None], dtype=object)}))
    with pytest.raises(FormatError, match=r"array 'x': an object \(pickled\) array"):
        read_detections(p)
    p = tmp_path / "ok.npz"
    p.write_bytes(_npz_bytes_of({**GOOD, "x": np.array([1, 2, 3], np.int32), "frame": np.array([0, 0, 1],
                                                                                                np.uint8)}))
    d = read_detections(p)
    assert d.xy[:, 0].tolist() == [1.0, 2.0, 3.0] and d.frame.tolist() == [0, 0, 1]
    assert d.frame.dtype == np.int64


@pytest.mark.parametrize("body,match,line", [
    (b"frame,camera,x,y\r\n0,cam01,1.0,2.0\r\n0,cam02,3\r.5,4.0\r\n", "a carriage return", 3),
    (b"frame,camera,x,y\n0,cam01,1.0,2.0\n1,cam01,1.0,2.0\n99999999999999999999,cam01,1.0,2.0\n",
     r"frame: '99999999999999999999' is beyond the 64-bit integer range", 4),
])
def test_csv_errors_name_the_file_line(tmp_path, body, match, line):
    p = tmp_path / "d.csv"
    p.write_bytes(body)
    with pytest.raises(FormatError, match=match) as e:
        read_detections(p)
    assert e.value.line == line and "at row" not in str(e.value)


def test_junk_header_quoted_short(tmp_path):
    p = tmp_path / "d.csv"
    p.write_bytes(b"\x00" * 1024 + b"\n0,cam01,1,2\n")
    with pytest.raises(FormatError, match="missing column 'frame'") as e:
        read_detections(p)
    msg = str(e.value)
    assert len(msg) - len(str(p)) < 300 and msg.isprintable() and "..." in msg

"""C3D marker files: the real c3d.org files, byte orders, storage kinds, round trips, bad files."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest
from conftest import SHARED_DATA
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from mocap.errors import FormatError, MocapError
from mocap.io.c3d import UNITS, decode_points, parse_header, read_c3d, read_c3d_info, transcode, write_c3d
from mocap.markerset import Markers

C3D_DIR = SHARED_DATA / "c3d"
REAL = sorted(C3D_DIR.glob("*.c3d")) if C3D_DIR.is_dir() else []
needs_data = pytest.mark.skipif(not REAL, reason=f"real C3D files not found in {C3D_DIR}")
REAL_OR_ABSENT = REAL or [C3D_DIR / "absent.c3d"]  # parametrised tests then skip with the reason above
PC_INT = C3D_DIR / "c3dorg_sample02_pc_int.c3d"
PC_REAL = C3D_DIR / "c3dorg_sample02_pc_real.c3d"
SAMPLE28 = C3D_DIR / "c3dorg_sample28_type1.c3d"


def _take(f=20, m=4, seed=0, first=1, gaps=True, residuals=True):
    rng = np.random.default_rng(seed)
    pos = rng.normal(0, 1.0, (f, m, 3))
    if gaps and f > 3 and m:
        pos[2:4, 0] = np.nan
    res = rng.uniform(0.0001, 0.0025, (f, m)) if residuals else None
    return Markers(tuple(f"MK{i}" for i in range(m)), pos, 100.0, np.arange(first, first + f), residuals=res)


# ----------------------------------------------------------------------------------------- real files


# The vertical axis of each file: sample 02 is Z-up (POINT:Y_SCREEN '+Z'), sample 28 (a BTS system) Y-up.
UP = {"c3dorg_sample02_pc_int.c3d": "z", "c3dorg_sample02_pc_real.c3d": "z", "c3dorg_sample28_type1.c3d": "y"}


@needs_data
@pytest.mark.parametrize("path", REAL_OR_ABSENT, ids=[p.name for p in REAL_OR_ABSENT])
def test_every_shared_file_reads(path):
    m, info = read_c3d_info(path, up=UP.get(path.name, "z"))
    assert m.n_markers == info["points"] > 0 and m.n_frames == info["frames"] > 0
    assert info["units"] == "mm" and m.rate in (50.0, 100.0) and m.frames[0] == 1
    assert len(set(m.names)) == m.n_markers and all(m.names)
    vis = m.visible()
    assert 0.3 < vis.mean() < 1.0  # real takes with real gaps
    assert np.array_equal(np.isnan(m.residuals), ~vis)  # residuals known exactly where a sample is valid
    assert np.nanmax(m.residuals) < 0.02  # metres: a few millimetres at most
    # Human motion in metres, Z-up: markers within a lab volume, consecutive samples close together.
    p = m.positions[vis]
    assert np.abs(p).max() < 10 and 0.5 < p[:, 2].max() < 2.2 and p[:, 2].min() > -0.1
    step = np.linalg.norm(np.diff(m.positions, axis=0), axis=-1) * m.rate  # m/s
    assert np.nanmedian(step) < 3.0 and np.nanmax(step) < 20.0


@needs_data
def test_integer_and_float_storage_give_the_same_trajectories():
    a, ia = read_c3d_info(PC_INT)
    b, ib = read_c3d_info(PC_REAL)
    assert (ia["storage"], ib["storage"]) == ("int", "float")
    assert a.names == b.names and a.rate == b.rate == 50.0 and a.n_frames == b.n_frames == 89
    assert a.names[:4] == ("RFT1", "RFT2", "RFT3", "RSK1")
    np.testing.assert_array_equal(a.frames, b.frames)
    np.testing.assert_array_equal(np.isnan(a.positions), np.isnan(b.positions))
    step = abs(ia["scale"]) * UNITS["mm"]  # the integer file's resolution: 0.28 mm
    diff = np.nanmax(np.abs(a.positions - b.positions))
    assert 0 < diff <= step * (1 + 1e-6)
    np.testing.assert_allclose(a.residuals, b.residuals, rtol=0, atol=1e-12)  # both: 8 bits x |scale|
    # Integer coordinates are whole multiples of the scale.
    q = a.positions[a.visible()] / step
    np.testing.assert_allclose(q, np.round(q), atol=1e-6)


@needs_data
@pytest.mark.parametrize("path", [PC_INT, PC_REAL], ids=["int", "real"])
def test_numpy_decoder_matches_ezc3d_where_ezc3d_gets_the_layout(path):
    """Our point decoder against an independent one (ezc3d) on the coordinates and the valid samples."""
    import ezc3d

    c = ezc3d.c3d(str(path))
    ez = np.moveaxis(c["data"]["points"][:3], 0, -1).transpose(1, 0, 2) * 0.001
    m = read_c3d(path)
    np.testing.assert_array_equal(np.isnan(ez), np.isnan(m.positions))
    np.testing.assert_allclose(m.positions, ez, rtol=0, atol=1e-12)


@needs_data
def test_residual_byte_is_the_low_byte():
    """The 4th word: camera mask in bits 8-14, residual / |scale| in the low byte (the C3D standard and
    py-c3d; ezc3d 1.7.2 swaps the two). A 3D point needs two or more cameras: the high bytes say so."""
    data = PC_INT.read_bytes()
    h = parse_header(data)
    words = np.frombuffer(data, "<i2", offset=(h.data_start - 1) * 512,
                          count=89 * (4 * 36 + h.analog_per_frame)).reshape(89, -1)[:, 3:4 * 36:4]
    valid = words >= 0
    measured = words[words > 0]  # 0: a modelled (interpolated) sample, no cameras, no residual
    assert (words == 0).sum() == 3
    high = np.array([bin(int(w) >> 8).count("1") for w in measured])
    low = np.array([bin(int(w) & 0xFF).count("1") for w in measured])
    assert high.min() >= 2  # as camera masks the high bytes make sense ...
    assert (low == 1).sum() > 900  # ... the low bytes would have hundreds of one-camera 3D points
    m = read_c3d(PC_INT)
    np.testing.assert_allclose(m.residuals[valid] / 0.001, (words[valid] & 0xFF) * h.scale, rtol=1e-12)


@needs_data
def test_sample28_frame_layout_from_the_header():
    """Sample 28 has no ANALOG:RATE: its 6 analog words per frame are known from the header only. Read
    with them, every trajectory is smooth (ezc3d 1.7.2, without them, misaligns every frame after the
    first)."""
    m, info = read_c3d_info(SAMPLE28)
    assert info["analog_per_frame"] == 6 and m.n_frames == 296 and m.n_markers == 28
    assert m.names[:3] == ("RASI", "RTHI", "RBAR1")
    speed = np.linalg.norm(np.diff(m.positions, axis=0), axis=-1) * m.rate
    assert np.nanpercentile(speed, 99) < 6.0  # m/s: walking, not frames torn apart


@needs_data
@pytest.mark.parametrize("processor", [85, 86], ids=["DEC", "MIPS"])
@pytest.mark.parametrize("path", REAL_OR_ABSENT, ids=[p.name for p in REAL_OR_ABSENT])
def test_dec_and_mips_byte_orders(path, processor, tmp_path):
    data = path.read_bytes()
    other = tmp_path / f"{processor}.c3d"
    other.write_bytes(transcode(data, processor))
    ref, ref_info = read_c3d_info(path)
    m, info = read_c3d_info(other)
    assert info["processor"] == {85: "DEC", 86: "MIPS"}[processor] and info["storage"] == ref_info["storage"]
    assert m.names == ref.names and m.rate == ref.rate
    np.testing.assert_array_equal(m.frames, ref.frames)
    np.testing.assert_array_equal(m.positions, ref.positions)
    np.testing.assert_array_equal(m.residuals, ref.residuals)
    if processor == 86:  # a byte swap: exact both ways
        assert transcode(other.read_bytes(), 84) == data


@needs_data
def test_ezc3d_reads_dec_parameters_as_we_encode_them(tmp_path):
    """ezc3d decodes DEC floats itself: the rate and scale of our DEC encoding must come back."""
    import ezc3d

    p = tmp_path / "dec.c3d"
    p.write_bytes(transcode(PC_REAL.read_bytes(), 85))
    c = ezc3d.c3d(str(p))
    assert c["parameters"]["POINT"]["RATE"]["value"][0] == 50.0
    assert c["parameters"]["POINT"]["SCALE"]["value"][0] == pytest.approx(-0.28118187, rel=1e-7)
    ez = np.moveaxis(c["data"]["points"][:3], 0, -1).transpose(1, 0, 2) * 0.001
    np.testing.assert_allclose(read_c3d(p).positions, ez, rtol=0, atol=1e-12)


@needs_data
def test_up_axis(tmp_path):
    z = read_c3d(PC_REAL)
    y = read_c3d(PC_REAL, up="y")
    np.testing.assert_array_equal(y.positions, z.positions[..., [0, 2, 1]] * np.array([1.0, -1.0, 1.0]))


# ------------------------------------------------------------------------------------------ round trips


@st.composite
def takes(draw):
    f = draw(st.integers(0, 12))
    n = draw(st.integers(0, 5))
    pos = draw(hnp.arrays(np.float64, (f, n, 3), elements=st.floats(-5, 5, allow_nan=False)))
    gaps = draw(hnp.arrays(np.bool_, (f, n)))
    pos[gaps] = np.nan
    res = draw(hnp.arrays(np.float64, (f, n), elements=st.floats(0, 0.01, allow_nan=False)))
    names = draw(st.lists(st.text(st.characters(blacklist_categories=("Cs", "Cc", "Zs", "Zl", "Zp")),
                                  min_size=1, max_size=8), min_size=n, max_size=n, unique=True))
    rate = draw(st.sampled_from([30.0, 100.0, 120.0, 29.97, 1000.0 / 3]))
    first = draw(st.sampled_from([0, 1, 2, 100, 65535, 70000]))
    return Markers(tuple(names), pos, rate, np.arange(first, first + f), residuals=res)


@settings(max_examples=60, deadline=None)
@given(takes(), st.sampled_from(sorted(UNITS)), st.sampled_from(["y", "z"]))
def test_round_trip(tmp_path_factory, m, units, up):
    path = tmp_path_factory.mktemp("c3d") / "t.c3d"
    write_c3d(path, m, units=units, up=up)
    back, info = read_c3d_info(path, up=up)
    # C3D stores the rate as a 32-bit float; it comes back as that float's shortest digits.
    assert back.names == m.names and back.rate == float(str(np.float32(m.rate)))
    assert abs(back.rate - m.rate) <= 2 ** -23 * m.rate
    assert info["units"] == units and info["storage"] == "float" and info["processor"] == "Intel"
    np.testing.assert_array_equal(back.frames, m.frames)
    gaps = np.isnan(m.positions).any(axis=-1)
    np.testing.assert_array_equal(np.isnan(back.positions).any(axis=-1), gaps)
    # float32 storage in the file's units: 2^-24 relative, at most.
    np.testing.assert_allclose(back.positions, m.positions, rtol=2 ** -23, atol=1e-30)
    step = abs(info["scale"]) * UNITS[units]
    assert np.isnan(back.residuals[gaps]).all()
    err = np.abs(back.residuals - m.residuals)[~gaps]
    assert (err <= step * (1 + 1e-6)).all()


def test_rate_and_first_frame_and_residual_resolution(tmp_path):
    m = _take(f=30, m=3, first=42)
    p = write_c3d(tmp_path / "a.c3d", m)
    back, info = read_c3d_info(p)
    assert back.rate == 100.0 and info["first_frame"] == 42 and back.frames[0] == 42
    np.testing.assert_allclose(back.times, m.times)
    assert abs(info["scale"]) == pytest.approx(0.01, rel=1e-6)  # 0.01 mm residual steps
    vis = m.visible()
    assert np.abs(back.residuals[vis] - m.residuals[vis]).max() <= 0.5e-5 * (1 + 1e-6)
    # Big residuals get a coarser step so the largest still fits in 8 bits.
    big = Markers(m.names, m.positions, 100.0, residuals=np.full((30, 3), 0.1))
    back, info = read_c3d_info(write_c3d(tmp_path / "b.c3d", big))
    assert abs(info["scale"]) * 255 >= 100.0
    np.testing.assert_allclose(back.residuals[vis], 0.1, atol=abs(info["scale"]) * 1e-3)


def test_no_residuals_and_filled_samples_write_zero(tmp_path):
    m = _take(f=10, m=2, residuals=False)
    back = read_c3d(write_c3d(tmp_path / "a.c3d", m))
    vis = m.visible()
    assert (back.residuals[vis] == 0).all() and np.isnan(back.residuals[~vis]).all()
    filled = np.zeros((10, 2), bool)
    filled[5, 1] = True
    m2 = Markers(m.names, m.positions, m.rate, residuals=np.full((10, 2), 0.001), filled=filled)
    back = read_c3d(write_c3d(tmp_path / "b.c3d", m2))
    assert back.residuals[5, 1] == 0 and back.residuals[6, 1] == pytest.approx(0.001)


def test_invalid_samples_as_the_standard_writes_them(tmp_path):
    """Invalid samples: coordinates 0 and a residual word of -1; ezc3d reads our files back the same."""
    import ezc3d

    m = _take(f=8, m=3)
    p = write_c3d(tmp_path / "a.c3d", m, units="m")
    data = p.read_bytes()
    h = parse_header(data)
    block = np.frombuffer(data, "<f4", offset=(h.data_start - 1) * 512, count=8 * 3 * 4).reshape(8, 3, 4)
    assert (block[2:4, 0] == [0, 0, 0, -1]).all()
    c = ezc3d.c3d(str(p))
    assert c["parameters"]["POINT"]["UNITS"]["value"] == ["m"]
    assert list(c["parameters"]["POINT"]["LABELS"]["value"]) == list(m.names)
    ez = np.moveaxis(c["data"]["points"][:3], 0, -1).transpose(1, 0, 2)
    np.testing.assert_array_equal(np.isnan(ez), np.isnan(m.positions))
    np.testing.assert_allclose(ez, m.positions, rtol=1e-7)
    xyz, res = decode_points(data, h, 3, 8, h.scale, h.data_start)
    np.testing.assert_allclose(xyz, m.positions, rtol=1e-7)


def test_more_than_255_labels_use_labels2(tmp_path):
    import ezc3d

    m = _take(f=3, m=300, gaps=False)
    p = write_c3d(tmp_path / "many.c3d", m)
    c = ezc3d.c3d(str(p))
    assert len(c["parameters"]["POINT"]["LABELS"]["value"]) == 255
    assert len(c["parameters"]["POINT"]["LABELS2"]["value"]) == 45
    back = read_c3d(p)
    assert back.names == m.names
    np.testing.assert_allclose(back.positions, m.positions, rtol=1e-7)


def test_more_than_65535_frames(tmp_path):
    """Past the header's 16-bit frame fields: TRIAL:ACTUAL_START/END_FIELD and POINT:LONG_FRAMES."""
    m = Markers(("A",), np.arange(70000 * 3, dtype=float).reshape(70000, 1, 3) * 1e-6, 120.0,
                np.arange(70001, 140001))
    back, info = read_c3d_info(write_c3d(tmp_path / "long.c3d", m))
    assert back.n_frames == 70000 and back.frames[0] == 70001 and back.frames[-1] == 140000
    np.testing.assert_allclose(back.positions, m.positions, rtol=1e-7)


def test_empty_takes(tmp_path):
    for f, n in ((0, 3), (4, 0), (0, 0)):
        m = Markers(tuple(f"M{i}" for i in range(n)), np.zeros((f, n, 3)), 100.0)
        back = read_c3d(write_c3d(tmp_path / f"e{f}{n}.c3d", m))
        assert back.n_frames == f and back.names == m.names


def test_writer_checks(tmp_path):
    m = _take()
    p = write_c3d(tmp_path / "a.c3d", m)
    with pytest.raises(MocapError, match="already exists"):
        write_c3d(p, m, overwrite=False)
    with pytest.raises(ValueError, match="units"):
        write_c3d(tmp_path / "b.c3d", m, units="ft")
    with pytest.raises(ValueError, match="consecutive"):
        write_c3d(tmp_path / "b.c3d", Markers(("A",), np.zeros((3, 1, 3)), 100.0, [1, 2, 4]))
    with pytest.raises(ValueError, match="finite"):
        write_c3d(tmp_path / "b.c3d", Markers(("A",), np.full((2, 1, 3), np.inf), 100.0))
    with pytest.raises(ValueError, match="marker name"):
        write_c3d(tmp_path / "b.c3d", Markers(("A\tB",), np.zeros((2, 1, 3)), 100.0))
    assert sorted(q.name for q in tmp_path.iterdir()) == ["a.c3d"]  # no temporary files left behind


def test_upper_case_extension_and_atomic_replace(tmp_path):
    m = _take()
    p = tmp_path / "TAKE.C3D"
    write_c3d(p, m)
    write_c3d(p, _take(seed=1), overwrite=True)
    assert [q.name for q in tmp_path.iterdir()] == ["TAKE.C3D"]
    np.testing.assert_allclose(read_c3d(p).positions, _take(seed=1).positions, rtol=1e-7)


# ------------------------------------------------------------------------------------------- bad files


def _bad_cases(good: bytes) -> dict[str, bytes]:
    h = parse_header(good)
    cases = {
        "empty": (b"", "empty file"),
        "short": (good[:100], "shorter than the 512-byte header"),
        "text": (b"PathFileType\t4\n" * 100, "0x50"),
        "zeros": (bytes(2048), "0x50"),
        "pointer": (bytes([0, 0x50]) + good[2:], "parameter section pointer"),
        "pointer_past_end": (bytes([200, 0x50]) + good[2:], "truncated C3D file"),
        "no_parameters": (good[:512], "truncated C3D file"),
        "processor": (good[:515] + bytes([99]) + good[516:], "processor type byte is 99"),
        "truncated_data": (good[:len(good) - 700], "truncated C3D file"),
        "truncated_parameters": (good[:900], "truncated C3D file"),
    }
    garbage = np.frombuffer(good, np.uint8).copy()
    rng = np.random.default_rng(0)
    garbage[516:(h.data_start - 1) * 512] = rng.integers(0, 256, (h.data_start - 1) * 512 - 516, np.uint8)
    cases["garbage_parameters"] = (garbage.tobytes(), "")
    return cases


def _good_bytes(tmp_path) -> bytes:
    return write_c3d(tmp_path / "good.c3d", _take(f=40, m=5)).read_bytes()


@pytest.mark.parametrize("case", ["empty", "short", "text", "zeros", "pointer", "pointer_past_end",
                                  "no_parameters", "processor", "truncated_data", "truncated_parameters",
                                  "garbage_parameters"])
def test_bad_files_are_format_errors(tmp_path, case):
    data, needle = _bad_cases(_good_bytes(tmp_path))[case]
    p = tmp_path / "bad.c3d"
    p.write_bytes(data)
    with pytest.raises(FormatError) as e:
        read_c3d(p)
    assert str(p) in str(e.value) and needle in str(e.value)


def test_bad_files_never_crash_the_interpreter(tmp_path):
    """Random byte changes in the parameter section (hundreds) and truncations, all read in one child
    process: a clean exit (each a FormatError or a read), never a segfault or a hang."""
    sources = [_good_bytes(tmp_path)] + [p.read_bytes() for p in REAL]
    rng = np.random.default_rng(1)
    paths = []
    for i in range(240):
        good = sources[i % len(sources)]
        h = parse_header(good)
        b = np.frombuffer(good, np.uint8).copy()
        k = int(rng.integers(1, 4))
        b[rng.integers(516, (h.data_start - 1) * 512, k)] = rng.integers(0, 256, k, np.uint8)
        paths.append(tmp_path / f"corrupt{i}.c3d")
        paths[-1].write_bytes(b.tobytes())
    for n in (520, 600, 1024, 1500, 2000, 2600, 3000):
        paths.append(tmp_path / f"cut{n}.c3d")
        paths[-1].write_bytes(sources[0][:n])
    code = ("import sys\nfrom mocap.io.c3d import read_c3d\nfrom mocap.errors import FormatError\n"
            "for p in sys.argv[1:]:\n    try:\n        read_c3d(p)\n    except FormatError:\n        pass\n"
            "print('done')\n")
    r = subprocess.run([sys.executable, "-c", code, *map(str, paths)], capture_output=True, text=True,
                       timeout=300)
    assert r.returncode == 0 and r.stdout.strip() == "done", r.stderr[-2000:]


@needs_data
def test_files_that_crash_ezc3d_read_or_fail_cleanly(tmp_path):
    """Found by fuzzing: ezc3d 1.7.2 segfaults on these one-byte changes of sample 02."""
    good = PC_REAL.read_bytes()
    renamed = bytearray(good)
    renamed[2675] = ord("{")  # ANALOG:OFFSET renamed: an analog parameter ezc3d needs is missing
    (tmp_path / "renamed.c3d").write_bytes(bytes(renamed))
    m = read_c3d(tmp_path / "renamed.c3d")  # we need no analog parameter
    np.testing.assert_array_equal(m.positions, read_c3d(PC_REAL).positions)
    as_group = bytearray(PC_INT.read_bytes())
    as_group[1403] = 256 - 80  # POINT:DESCRIPTIONS turned into a group: its type byte 255 read as a length
    (tmp_path / "group.c3d").write_bytes(bytes(as_group))
    with pytest.raises(FormatError, match="description length 255"):
        read_c3d(tmp_path / "group.c3d")


def test_missing_file(tmp_path):
    with pytest.raises(MocapError, match="cannot read"):
        read_c3d(tmp_path / "nope.c3d")


@needs_data
def test_analog_count_from_the_parameters_when_the_header_is_wrong(tmp_path):
    """Header word 3 (analog samples per frame) zeroed: the data section's size then only fits
    ANALOG:USED x ANALOG:RATE / POINT:RATE (16 x 4), and the take reads as before."""
    b = bytearray(PC_INT.read_bytes())
    b[4:6] = (0).to_bytes(2, "little")
    (tmp_path / "h.c3d").write_bytes(bytes(b))
    m, info = read_c3d_info(tmp_path / "h.c3d")
    assert info["analog_per_frame"] == 64
    np.testing.assert_array_equal(m.positions, read_c3d(PC_INT).positions)


def test_parameters_of_the_wrong_kind_are_format_errors(tmp_path):
    """POINT:UNITS or POINT:LABELS stored as numbers (a changed type byte): one-line errors."""
    from mocap.io.c3d import _walk_parameters

    good = _good_bytes(tmp_path)
    h = parse_header(good)
    _, _, where = _walk_parameters(good, h, "good")
    for key, needle in (("UNITS", "POINT:UNITS holds numbers"), ("LABELS", "POINT:LABELS holds numbers")):
        typ, first, count = where[f"POINT:{key}"]
        b = bytearray(good)
        # The record is: type, ndim, ndim dimension bytes, data. Find ndim from the data's offset.
        ndim = next(k for k in range(8) if b[first - 1 - k] == k and b[first - 2 - k] == 255)
        p = first - 1 - ndim
        b[p - 1] = 1  # bytes instead of characters: the same size
        (tmp_path / f"{key}.c3d").write_bytes(bytes(b))
        with pytest.raises(FormatError, match=needle):
            read_c3d(tmp_path / f"{key}.c3d")


def test_duplicate_and_empty_labels_become_unique_names(tmp_path):
    """A file written by ezc3d with a label twice and an empty one (as some systems write them)."""
    import ezc3d

    c = ezc3d.c3d()
    c["parameters"]["POINT"]["RATE"]["value"] = np.array([100.0])
    c["parameters"]["POINT"]["LABELS"]["value"] = ["LASI", "LASI", "", "RASI"]
    c["data"]["points"] = np.ones((4, 4, 3))
    p = tmp_path / "dup.c3d"
    c.write(str(p))
    m = read_c3d(p)
    assert m.names == ("LASI", "LASI_2", "M003", "RASI") and m.n_frames == 3
    np.testing.assert_allclose(m.positions, 0.001)  # an empty POINT:UNITS: millimetres, as the standard says

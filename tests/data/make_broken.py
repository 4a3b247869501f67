# ruff: noqa: E501  (the case tables: one case per line)
"""Generate the corpus of broken (and a few valid-but-awkward) input files for the hardening tests.

    python tests/data/make_broken.py [--out DIR]        (default: tests/data/broken)

The corpus is deterministic (fixed seeds, no clocks): the same script gives the same bytes. The tests do
not rely on a committed copy: a session fixture calls `write_corpus` into a temporary folder, so the corpus
cannot drift from this script. Every case is a `Case`: the format it is read as, a file name, its bytes and
what must happen: ``"error"`` (a clean one-line `MocapError`), ``"ok"`` (read correctly: a UTF-8 byte
order mark, Windows line ends, ...) or ``"any"`` (either, but never a crash: huge-but-finite values).

Formats: ``bvh``, ``trc``, ``c3d``, ``calibration`` (calibration TOML), ``markerset`` (marker set TOML),
``session`` (a folder holding ``session.toml``), ``detections`` (CSV), ``npz`` (detections NPZ), ``image``
(PNG / JPEG frames).
"""

from __future__ import annotations

import argparse
import io
import random
import struct
import sys
import zipfile
from dataclasses import dataclass
from pathlib import Path

__all__ = ["Case", "valid_files", "broken_cases", "write_corpus", "EXTENSIONS", "HUGE_FRAMES", "mutate",
           "random_ops", "READERS", "TOKENS", "MUTATIONS"]

HUGE_FRAMES = 10**12
EXTENSIONS = {"bvh": ".bvh", "trc": ".trc", "c3d": ".c3d", "calibration": ".toml", "markerset": ".toml",
              "session": ".toml", "detections": ".csv", "npz": ".npz", "image": ".png", "wand": ".csv",
              "edit_script": ".toml"}
TEXT_FORMATS = ("bvh", "trc", "calibration", "markerset", "session", "detections", "wand", "edit_script")


@dataclass(frozen=True)
class Case:
    """fmt: the reader; name: file name (a session case is the folder name; its file is session.toml);
    data: the bytes; expect: 'error', 'ok' or 'any'; what: the input class, for docs/reliability.md."""

    fmt: str
    name: str
    data: bytes
    expect: str
    what: str


# ------------------------------------------------------------------------------------------- valid files

BVH = b"""HIERARCHY
ROOT Hips
{
\tOFFSET 0 95 0
\tCHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation
\tJOINT Spine
\t{
\t\tOFFSET 0 10 0
\t\tCHANNELS 3 Zrotation Xrotation Yrotation
\t\tJOINT Head
\t\t{
\t\t\tOFFSET 0 25 0
\t\t\tCHANNELS 3 Zrotation Xrotation Yrotation
\t\t\tEnd Site
\t\t\t{
\t\t\t\tOFFSET 0 15 0
\t\t\t}
\t\t}
\t}
}
MOTION
Frames: 3
Frame Time: 0.0333333
0 95 0 0 0 0 5 0 0 1 2 3
0 95 1 0 0 90 5 0 0 1 2 3
0 95 2 0 0 180 5 0 0 1 2 3
"""

CALIBRATION = b"""[cam_0]
name = "cam01"
size = [640, 480]
matrix = [[500.0, 0.0, 320.0], [0.0, 500.0, 240.0], [0.0, 0.0, 1.0]]
distortions = [0.01, -0.002, 0.0, 0.0, 0.0]
rotation = [1.2, -1.1, 1.0]
translation = [0.1, 1.2, 5.3]
fisheye = false

[cam_1]
name = "cam02"
size = [640, 480]
matrix = [[510.0, 0.0, 321.0], [0.0, 509.0, 239.0], [0.0, 0.0, 1.0]]
distortions = [0.0, 0.0, 0.0, 0.0]
rotation = [1.0, 1.1, -1.0]
translation = [-0.1, 1.1, 5.0]
fisheye = false

[metadata]
units = "m"
up = "z"
error = 0.25
"""

MARKERSET = b"""name = "tiny"
units = "mm"
up = "z"

[[markers]]
name = "HEAD"
joint = "Head"
offset = [0, 0, 100]

[[markers]]
name = "LASI"
joint = "Hips"
offset = [125, -70, 25]
weight = 0.5
"""

SESSION = b"""[session]
name = "take"
created_by = "make_broken.py"
seed = 0
fps = 120.0
frames = 3
units = "m"
up = "z"
motion = "preset walk"
cameras = ["cam01", "cam02"]
resolution = [640, 480]

[calibration]
board = "charuco:7x5:0.16:0.12:DICT_4X4_50"
images = "calibration/images"
floor = "calibration/floor"
wand = "calibration/wand.csv"
wand_spacing = [0.0, 0.2, 0.5]
wand_fps = 120.0

[capture]
detections = "capture/detections.csv"
labelled = false
noise_px = 0.2
ghost_rate = 0.05
dropout = 0.01
"""

DETECTIONS = b"""frame,camera,x,y,label
0,cam01,100.5,200.25,HEAD
0,cam01,110.0,210.0,
0,cam02,311.01,502.25,LASI
1,cam01,101.5,201.25,HEAD
1,cam02,312.0,503.0,
"""


WAND = b"""frame,camera,x,y,marker
0,cam01,1221.7009,445.7919,2
0,cam01,1224.3738,405.8126,1
0,cam01,1225.8196,379.9652,0
1,cam02,300.5,200.25,0
"""

EDIT_SCRIPT = b"""[[op]]
name = "cut"
start = 0
end = 1

[[op]]
name = "filter"
method = "butterworth"
cutoff = 6.0
"""


def _markers():
    import numpy as np

    from mocap.markerset import Markers

    pos = np.array([[[0.1, 0.2, 1.0], [0.3, -0.1, 0.9]],
                    [[0.11, 0.21, 1.01], [np.nan, np.nan, np.nan]],
                    [[0.12, 0.22, 1.02], [0.31, -0.11, 0.91]],
                    [[0.13, 0.23, 1.03], [0.32, -0.12, 0.92]]])
    return Markers(("HEAD", "LASI"), pos, 120.0)


def _trc() -> bytes:
    from mocap.io.trc import format_trc

    return format_trc(_markers(), filename="valid.trc")


def _c3d() -> bytes:
    import tempfile

    from mocap.io.c3d import write_c3d

    with tempfile.TemporaryDirectory() as d:
        p = Path(d) / "valid.c3d"
        write_c3d(p, _markers())
        return p.read_bytes()


def _npz(arrays: dict, *, pickle_ok: bool = False) -> bytes:
    import numpy as np

    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w", compression=zipfile.ZIP_DEFLATED) as zf:
        for name in sorted(arrays):
            info = zipfile.ZipInfo(f"{name}.npy", date_time=(1980, 1, 1, 0, 0, 0))
            member = io.BytesIO()
            np.lib.format.write_array(member, np.asarray(arrays[name]), allow_pickle=pickle_ok)
            zf.writestr(info, member.getvalue())
    return buf.getvalue()


def _npz_arrays() -> dict:
    import numpy as np

    return {"frame": np.array([0, 0, 1]), "camera": np.array([0, 1, 0]), "x": np.array([1.0, 2.0, 3.0]),
            "y": np.array([4.0, 5.0, 6.0]), "camera_names": np.array(["cam01", "cam02"])}


def _png(shape=(32, 48)) -> bytes:
    import cv2
    import numpy as np

    img = np.zeros(shape, np.uint8)
    img[10:14, 20:24] = 255
    ok, enc = cv2.imencode(".png", img, [cv2.IMWRITE_PNG_COMPRESSION, 1])
    assert ok
    return enc.tobytes()


def _jpeg() -> bytes:
    import cv2
    import numpy as np

    img = np.zeros((32, 48), np.uint8)
    img[10:14, 20:24] = 255
    ok, enc = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, 90])
    assert ok
    return enc.tobytes()


def valid_files() -> dict[str, bytes]:
    """One valid file per format (the seeds of the mutations and of the fuzzers)."""
    return {"bvh": BVH, "trc": _trc(), "c3d": _c3d(), "calibration": CALIBRATION, "markerset": MARKERSET,
            "session": SESSION, "detections": DETECTIONS, "npz": _npz(_npz_arrays()), "image": _png(),
            "wand": WAND, "edit_script": EDIT_SCRIPT}


# ------------------------------------------------------------------------------------------- mutations


def _junk(seed: int, n: int) -> bytes:
    """``n`` deterministic random bytes."""
    return random.Random(seed).randbytes(n)


def _sub(data: bytes, old: bytes, new: bytes, count: int = 1) -> bytes:
    assert old in data, (old, data[:80])
    return data.replace(old, new, count)


def _generic(fmt: str, data: bytes) -> list[Case]:
    """Classes every text format gets: empty, blank, truncations, junk, non-UTF-8, BOM, CRLF, CR."""
    rng = random.Random(f"junk-{fmt}")
    ext = EXTENSIONS[fmt]
    # An empty session.toml is a session without settings: load_session accepts it, the stages then
    # name what is missing.
    empty = "any" if fmt == "session" else "error"
    out = [Case(fmt, f"empty{ext}", b"", empty, "empty file (0 bytes)"),
           Case(fmt, f"blank{ext}", b"  \n\t\n\n", empty, "only whitespace")]
    for frac in (0.1, 0.33, 0.5, 0.8, 0.97):
        k = max(1, int(len(data) * frac))
        # A cut that falls inside the last value (TRC, CSV: '920.00' for '920.00000'), in a C3D file's
        # block padding, or between TOML tables leaves a valid file: undetectable, so 'any' there.
        undetectable = (fmt in ("trc", "c3d") and frac > 0.9) or (fmt == "detections" and frac > 0.3) or \
            fmt in ("calibration", "markerset", "session", "edit_script")
        out.append(Case(fmt, f"truncated_{int(frac * 100):02d}{ext}", data[:k], "any" if undetectable else "error",
                        f"truncated at {int(frac * 100)}% ({k} of {len(data)} bytes)"))
    out.append(Case(fmt, f"junk{ext}", rng.randbytes(3000), "error",
                    "3000 bytes of binary junk"))
    out.append(Case(fmt, f"junk_nul{ext}", b"\x00" * 1024, "error", "1024 NUL bytes"))
    if fmt in TEXT_FORMATS:
        cut = data.find(b"\n", len(data) // 3)
        out.append(Case(fmt, f"non_utf8{ext}", data[:cut] + b" \xff\xfe\xc3(" + data[cut:], "error",
                        "non-UTF-8 bytes (0xFF 0xFE, a broken 2-byte sequence) inside the text"))
        latin1 = data.replace(b"cam01", b"cam\xe901").replace(b"Hips", b"H\xefps").replace(
            b"HEAD", b"H\xc9AD").replace(b"take", b"t\xe4ke").replace(b"butterworth", b"b\xfctterworth")
        out.append(Case(fmt, f"latin1_name{ext}", latin1, "error", "a Latin-1 (not UTF-8) accented name"))
        out.append(Case(fmt, f"bom{ext}", b"\xef\xbb\xbf" + data, "ok", "UTF-8 byte order mark"))
        out.append(Case(fmt, f"crlf{ext}", data.replace(b"\n", b"\r\n"), "ok", "Windows line ends (CRLF)"))
        out.append(Case(fmt, f"bom_crlf{ext}", b"\xef\xbb\xbf" + data.replace(b"\n", b"\r\n"), "ok",
                        "byte order mark and CRLF"))
        out.append(Case(fmt, f"utf16{ext}", data.decode("utf-8").encode("utf-16"), "error",
                        "UTF-16 text (with its BOM)"))
        out.append(Case(fmt, f"long_line{ext}", data + b"#" * 0 + b"x" * 100_000 + b"\n", "error",
                        "a 100,000-character line of junk appended"))
    return out


def _bvh_cases() -> list[Case]:
    d = BVH
    e = "error"
    last = b"0 95 2 0 0 180 5 0 0 1 2 3\n"
    c = [
        ("no_hierarchy", d.replace(b"HIERARCHY\n", b""), e, "missing HIERARCHY"),
        ("no_motion", d[: d.index(b"MOTION")], e, "missing MOTION section"),
        ("unbalanced_open", _sub(d, b"\t\t\t}\n\t\t}\n", b"\t\t\t}\n"), e, "unbalanced braces: a '}' missing"),
        ("unbalanced_close", _sub(d, b"}\nMOTION", b"}\n}\nMOTION"), e, "unbalanced braces: an extra '}'"),
        ("brace_missing_open", _sub(d, b"ROOT Hips\n{\n", b"ROOT Hips\n"), e, "ROOT without '{'"),
        ("duplicate_joint", _sub(d, b"JOINT Head", b"JOINT Spine"), e, "duplicate joint names"),
        ("channels_count_high", _sub(d, b"CHANNELS 3 Zrotation Xrotation Yrotation\n\t\tJOINT",
                                     b"CHANNELS 4 Zrotation Xrotation Yrotation\n\t\tJOINT"), e,
         "CHANNELS count larger than the names listed"),
        ("channels_huge", _sub(d, b"CHANNELS 6", b"CHANNELS 99999999999999999999"), e,
         "CHANNELS count 10^20"),
        ("channel_unknown", _sub(d, b"Zrotation Xrotation Yrotation\n\t\tJOINT", b"Zrotation Wrotation "
                                 b"Yrotation\n\t\tJOINT"), e, "unknown channel name"),
        ("channel_twice", _sub(d, b"Zrotation Xrotation Yrotation\n\t\tJOINT", b"Zrotation Zrotation "
                               b"Yrotation\n\t\tJOINT"), e, "a channel listed twice"),
        ("offset_two", _sub(d, b"OFFSET 0 10 0", b"OFFSET 0 10"), e, "OFFSET with 2 numbers"),
        ("offset_word", _sub(d, b"OFFSET 0 10 0", b"OFFSET 0 ten 0"), e, "OFFSET with a non-number"),
        ("offset_nan", _sub(d, b"OFFSET 0 10 0", b"OFFSET 0 nan 0"), e, "OFFSET NaN"),
        ("offset_inf", _sub(d, b"OFFSET 0 10 0", b"OFFSET 0 inf 0"), e, "OFFSET infinity"),
        ("offset_1e400", _sub(d, b"OFFSET 0 10 0", b"OFFSET 0 1e400 0"), e, "OFFSET 1e400 (overflows)"),
        ("offset_1e308", _sub(d, b"OFFSET 0 10 0", b"OFFSET 0 1e308 0"), e, "OFFSET 1e308 (finite, huge)"),
        ("no_offset", _sub(d, b"\t\tOFFSET 0 10 0\n", b""), e, "a joint block without OFFSET"),
        ("frames_more", _sub(d, b"Frames: 3", b"Frames: 4"), e, "Frames: larger than the data (truncated)"),
        ("frames_fewer", _sub(d, b"Frames: 3", b"Frames: 2"), e, "Frames: smaller than the data"),
        ("frames_negative", _sub(d, b"Frames: 3", b"Frames: -3"), e, "Frames: negative"),
        ("frames_float", _sub(d, b"Frames: 3", b"Frames: 3.5"), e, "Frames: not a whole number"),
        ("frames_word", _sub(d, b"Frames: 3", b"Frames: three"), e, "Frames: a word"),
        ("frames_missing", _sub(d, b"Frames: 3\n", b""), e, "no Frames: line"),
        ("frames_huge", _sub(d, b"Frames: 3", b"Frames: %d" % HUGE_FRAMES), e, "Frames: 10^12 (lying header)"),
        ("frames_1e30", _sub(d, b"Frames: 3", b"Frames: " + b"9" * 30), e, "Frames: 10^30"),
        ("frame_time_zero", _sub(d, b"0.0333333", b"0"), e, "Frame Time: 0"),
        ("frame_time_negative", _sub(d, b"0.0333333", b"-0.0333333"), e, "Frame Time: negative"),
        ("frame_time_nan", _sub(d, b"0.0333333", b"nan"), e, "Frame Time: NaN"),
        ("frame_time_inf", _sub(d, b"0.0333333", b"inf"), e, "Frame Time: infinity"),
        ("frame_time_1e400", _sub(d, b"0.0333333", b"1e400"), e, "Frame Time: 1e400"),
        ("frame_time_tiny", _sub(d, b"0.0333333", b"1e-320"), e, "Frame Time: 1e-320 (subnormal: an infinite rate)"),
        ("frame_time_missing", _sub(d, b"Frame Time: 0.0333333\n", b""), e, "no Frame Time: line"),
        ("motion_word", _sub(d, last, b"0 95 2 0 zero 180 5 0 0 1 2 3\n"), e, "a word in the motion"),
        ("motion_comma", _sub(d, last, b"0 95 2 0 0 180 5,5 0 0 1 2 3\n"), e, "a decimal comma in the motion"),
        ("motion_nan", _sub(d, last, b"0 95 2 0 nan 180 5 0 0 1 2 3\n"), e, "NaN in the motion"),
        ("motion_inf", _sub(d, last, b"0 95 2 0 -inf 180 5 0 0 1 2 3\n"), e, "-inf in the motion"),
        ("motion_1e400", _sub(d, last, b"0 95 2 0 1e400 180 5 0 0 1 2 3\n"), e, "1e400 in the motion"),
        ("motion_1e308", _sub(d, last, b"1e308 95 2 0 0 180 5 0 0 1 2 3\n"), e,
         "1e308 (finite, huge) as a position"),
        ("motion_1e308_angle", _sub(d, last, b"0 95 2 0 0 1e308 5 0 0 1 2 3\n"), e,
         "1e308 degrees as a rotation"),
        ("motion_long_number", _sub(d, last, b"0 95 2 0 0 " + b"1" * 5000 + b" 5 0 0 1 2 3\n"), e,
         "a 5000-digit number"),
        ("motion_exp_huge", _sub(d, last, b"0 95 2 0 0 1e99999999999 5 0 0 1 2 3\n"), e,
         "an exponent of 10^11 digits' worth"),
        ("motion_control", _sub(d, last, b"0 95 2 0 0 180 5 0 0 1 2 \x013\n"), e, "a control byte in the motion"),
        ("motion_short_row", _sub(d, last, b"0 95 2 0 0 180 5 0\n"), e, "the last frame short (truncated)"),
        ("motion_extra", d + b"1 2 3\n", e, "extra numbers after the last frame"),
        ("root_inside", _sub(d, b"\t\tJOINT Head", b"\t\tROOT Head"), e, "ROOT inside a joint"),
        ("two_offsets", _sub(d, b"\t\tOFFSET 0 10 0\n", b"\t\tOFFSET 0 10 0\n\t\tOFFSET 0 10 0\n"), e,
         "two OFFSETs in a block"),
        ("keyword_unknown", _sub(d, b"\t\tOFFSET 0 10 0\n", b"\t\tOFFSET 0 10 0\n\t\tSCALE 2\n"), e,
         "an unknown keyword"),
        ("no_root", b"HIERARCHY\nMOTION\nFrames: 0\nFrame Time: 0.1\n", e, "a hierarchy without a ROOT"),
        ("zero_frames", _sub(d, d[d.index(b"Frames: 3"):], b"Frames: 0\nFrame Time: 0.0333333\n"), "ok",
         "Frames: 0 (valid, empty take)"),
        ("junk_with_header", b"HIERARCHY\n" + _junk(7, 2000),
         e, "HIERARCHY then binary junk"),
        ("junk_in_motion", d[: d.index(b"0 95 0")] + _junk(8, 500),
         e, "binary junk in place of the frames"),
        ("mixed_case_tabs", d.replace(b"JOINT", b"joint").replace(b"\t", b"  "), "ok",
         "keywords in lower case, spaces for tabs"),
        ("cr_only", d.replace(b"\n", b"\r"), "ok", "old Mac line ends (CR)"),
    ]
    return [Case("bvh", f"{n}.bvh", data, ex, what) for n, data, ex, what in c]


def _trc_cases() -> list[Case]:
    d = _trc()
    lines = d.split(b"\n")
    e = "error"

    def header(i, old, new):
        ls = list(lines)
        ls[i] = ls[i].replace(old, new, 1)
        assert ls[i] != lines[i], (i, old)
        return b"\n".join(ls)

    def row(i, col, new):
        ls = list(lines)
        cells = ls[6 + i].split(b"\t")
        cells[col] = new
        ls[6 + i] = b"\t".join(cells)
        return b"\n".join(ls)

    vals = lines[2].split(b"\t")
    rate = vals[0]

    def h3(k, new):
        v = list(vals)
        v[k] = new
        ls = list(lines)
        ls[2] = b"\t".join(v)
        return b"\n".join(ls)

    c = [
        ("no_pathfiletype", header(0, b"PathFileType", b"PathType"), e, "first line not PathFileType"),
        ("missing_key", header(1, b"NumFrames", b"NumFramez"), e, "header key NumFrames missing"),
        ("values_short", h3(7, b"").rstrip(b"\t"), e, "fewer header values than keys"),
        ("rate_zero", h3(0, b"0"), e, "DataRate 0"),
        ("rate_negative", h3(0, b"-" + rate), e, "DataRate negative"),
        ("rate_nan", h3(0, b"nan"), e, "DataRate NaN"),
        ("rate_inf", h3(0, b"inf"), e, "DataRate infinity"),
        ("rate_1e400", h3(0, b"1e400"), e, "DataRate 1e400"),
        ("rate_word", h3(0, b"fast"), e, "DataRate a word"),
        ("rate_1e308", h3(0, b"1e308"), "any", "DataRate 1e308 (finite, huge)"),
        ("frames_more", h3(2, b"5"), e, "NumFrames larger than the rows"),
        ("frames_fewer", h3(2, b"3"), e, "NumFrames smaller than the rows"),
        ("frames_negative", h3(2, b"-4"), e, "NumFrames negative"),
        ("frames_float", h3(2, b"4.5"), e, "NumFrames not whole"),
        ("frames_nan", h3(2, b"nan"), e, "NumFrames NaN"),
        ("frames_inf", h3(2, b"inf"), e, "NumFrames infinity"),
        ("frames_huge", h3(2, b"%d" % HUGE_FRAMES), e, "NumFrames 10^12 (lying header)"),
        ("markers_more", h3(3, b"3"), e, "NumMarkers larger than the names"),
        ("markers_huge", h3(3, b"%d" % HUGE_FRAMES), e, "NumMarkers 10^12 (lying header)"),
        ("markers_negative", h3(3, b"-2"), e, "NumMarkers negative"),
        ("units_bad", h3(4, b"furlong"), e, "Units unknown"),
        ("duplicate_marker", header(3, b"LASI", b"HEAD"), e, "duplicate marker names"),
        ("coord_labels_short", header(4, b"\tZ2", b""), e, "coordinate label line short"),
        ("cell_word", row(0, 3, b"abc"), e, "a word in a coordinate cell"),
        ("cell_two_tokens", row(0, 3, b"1 2"), e, "two numbers in one cell"),
        ("cell_comma", row(0, 3, b"1,5"), e, "a decimal comma"),
        ("cell_nan", row(0, 3, b"nan"), "ok", "NaN cell (OpenSim's missing value)"),
        ("cell_inf", row(0, 3, b"inf"), e, "infinite cell"),
        ("cell_1e400", row(0, 3, b"1e400"), e, "1e400 in a cell"),
        ("cell_1e308", row(0, 3, b"1e308"), "any", "1e308 in a cell (finite, huge)"),
        ("time_empty", row(0, 1, b""), e, "empty Time cell"),
        ("frame_float", row(0, 0, b"1.5"), e, "Frame# not whole"),
        ("frame_huge", row(0, 0, b"1e30"), e, "Frame# 1e30 (beyond 2^53)"),
        ("frame_nan", row(0, 0, b"nan"), e, "Frame# NaN"),
        ("row_extra", row(0, 8, b"1\t2\t3"), e, "more cells than the header's columns"),
        ("row_control", row(0, 3, b"1\x002"), e, "a NUL byte inside a cell"),
        ("header_only", b"\n".join(lines[:5]) + b"\n", e, "header only, NumFrames 4"),
        ("two_lines", b"\n".join(lines[:2]) + b"\n", e, "only two header lines"),
        ("time_nonmonotonic", row(1, 1, b"-5"), "any", "a time going backwards"),
    ]
    return [Case("trc", f"{n}.trc", data, ex, what) for n, data, ex, what in c]


def _c3d_set_param(data: bytes, group_param: str, values: list[float]) -> bytes:
    from mocap.io.c3d import _walk_parameters, parse_header

    h = parse_header(data)
    _, _, where = _walk_parameters(data, h, "x")
    typ, off, count = where[group_param]
    b = bytearray(data)
    for i, v in enumerate(values[:count]):
        if typ == 4:
            b[off + 4 * i: off + 4 * i + 4] = struct.pack("<f", v)
        elif typ == 2:
            b[off + 2 * i: off + 2 * i + 2] = struct.pack("<h", int(v))
    return bytes(b)


def _c3d_cases() -> list[Case]:
    d = _c3d()
    e = "error"
    from mocap.io.c3d import parse_header

    h = parse_header(d)
    pstart = (h.parameter_block - 1) * 512
    dstart = (h.data_start - 1) * 512

    def at(off, new: bytes, base: bytes = d):
        b = bytearray(base)
        b[off:off + len(new)] = new
        return bytes(b)

    c = [
        ("short_511", d[:511], e, "511 bytes (shorter than the header)"),
        ("header_only", d[:512], e, "the header block only"),
        ("cut_params", d[:pstart + 100], e, "cut inside the parameter section"),
        ("cut_before_data", d[:dstart], e, "cut where the data starts"),
        ("cut_in_data", d[:dstart + 40], e, "cut inside the data section"),
        ("bad_key", at(1, b"\x51"), e, "byte 2 not the 0x50 key"),
        ("param_ptr_0", at(0, b"\x00"), e, "parameter pointer 0"),
        ("param_ptr_255", at(0, b"\xff"), e, "parameter pointer past the end"),
        ("processor_99", at(pstart + 3, b"\x63"), e, "processor byte 99"),
        ("param_blocks_0", at(pstart + 2, b"\x00"), e, "parameter section of 0 blocks"),
        ("param_blocks_255", at(pstart + 2, b"\xff"), e, "parameter section of 255 blocks"),
        ("header_last_frame", at(8, struct.pack("<H", 65535)), e, "header last frame 65535 (lying header)"),
        ("long_frames_huge", _c3d_set_param(d, "TRIAL:ACTUAL_END_FIELD", [-1, 32767]), e,
         "TRIAL:ACTUAL_END_FIELD 2^31 frames (lying header)"),
        ("points_used_huge", _c3d_set_param(d, "POINT:USED", [32767]), e, "POINT:USED 32767 (lying)"),
        ("rate_zero", at(20, struct.pack("<f", 0.0), _c3d_set_param(d, "POINT:RATE", [0.0])), e, "rate 0"),
        ("rate_nan", at(20, struct.pack("<f", float("nan")), _c3d_set_param(d, "POINT:RATE", [float("nan")])), e,
         "rate NaN"),
        ("rate_negative", at(20, struct.pack("<f", -120.0), _c3d_set_param(d, "POINT:RATE", [-120.0])), e,
         "rate negative"),
        ("scale_nan", at(12, struct.pack("<f", float("nan"))), e, "header scale NaN"),
        ("coord_nan", at(dstart, struct.pack("<f", float("nan"))), "any", "a NaN coordinate in float storage"),
        ("coord_inf", at(dstart, struct.pack("<f", float("inf"))), "any", "an infinite coordinate"),
        ("coord_huge", at(dstart, struct.pack("<f", 3e38)), "any", "a 3e38 coordinate"),
        ("data_start_0", at(16, struct.pack("<H", 0), _c3d_set_param(d, "POINT:DATA_START", [0])), e,
         "data start 0"),
        ("data_start_past", at(16, struct.pack("<H", 900), _c3d_set_param(d, "POINT:DATA_START", [900])), e,
         "data start past the end"),
        ("param_junk", d[:pstart + 4] + _junk(3, dstart - pstart - 4)
         + d[dstart:], e, "parameter section of random bytes"),
        ("junk_with_key", b"\x02\x50" + _junk(4, 4000), e,
         "random bytes after a valid-looking key"),
        ("duplicate_labels", d.replace(b"LASI", b"HEAD", 1), "ok", "duplicate labels (renamed HEAD_2)"),
    ]
    return [Case("c3d", f"{n}.c3d", data, ex, what) for n, data, ex, what in c]


def _calibration_cases() -> list[Case]:
    d = CALIBRATION
    e = "error"
    c = [
        ("toml_syntax", _sub(d, b"size = [640, 480]", b"size = [640, 480"), e, "TOML syntax error"),
        ("missing_matrix", _sub(d, b"matrix = [[500.0, 0.0, 320.0], [0.0, 500.0, 240.0], [0.0, 0.0, 1.0]]\n",
                                b""), e, "a camera without matrix"),
        ("matrix_nan", _sub(d, b"500.0, 0.0, 320.0", b"nan, 0.0, 320.0"), e, "NaN in the matrix"),
        ("matrix_inf", _sub(d, b"500.0, 0.0, 320.0", b"inf, 0.0, 320.0"), e, "inf in the matrix"),
        ("matrix_1e400", _sub(d, b"500.0, 0.0, 320.0", b"1e400, 0.0, 320.0"), e, "1e400 in the matrix"),
        ("matrix_1e308", _sub(d, b"500.0, 0.0, 320.0", b"1e308, 0.0, 320.0"), "any", "fx 1e308"),
        ("matrix_shape", _sub(d, b", [0.0, 0.0, 1.0]]\ndistortions = [0.01", b"]\ndistortions = [0.01"), e,
         "a 2x3 matrix"),
        ("fx_negative", _sub(d, b"500.0, 0.0, 320.0", b"-500.0, 0.0, 320.0"), e, "fx negative"),
        ("matrix_string", _sub(d, b"[[500.0, 0.0, 320.0]", b"[[\"500\", 0.0, 320.0]"), e, "a string in K"),
        ("size_zero", _sub(d, b"size = [640, 480]", b"size = [0, 480]"), e, "size 0"),
        ("size_float", _sub(d, b"size = [640, 480]", b"size = [640.5, 480]"), e, "size not whole"),
        ("size_huge", _sub(d, b"size = [640, 480]", b"size = [99999999999999999999, 480]"), "any",
         "size 10^20 (TOML integer overflow)"),
        ("dist_count", _sub(d, b"[0.01, -0.002, 0.0, 0.0, 0.0]", b"[0.01, -0.002, 0.0]"), e, "3 distortions"),
        ("rotation_nan", _sub(d, b"rotation = [1.2, -1.1, 1.0]", b"rotation = [nan, -1.1, 1.0]"), e,
         "NaN rotation"),
        ("rotation_matrix_bad", _sub(d, b"rotation = [1.2, -1.1, 1.0]",
                                     b"rotation = [[2.0, 0, 0], [0, 1, 0], [0, 0, 1]]"), e,
         "a 3x3 rotation that is not a rotation"),
        ("translation_inf", _sub(d, b"translation = [0.1, 1.2, 5.3]", b"translation = [0.1, inf, 5.3]"), e,
         "infinite translation"),
        ("duplicate_names", _sub(d, b'name = "cam02"', b'name = "cam01"'), e, "duplicate camera names"),
        ("duplicate_table", d + b"\n[cam_0]\nname = \"x\"\n", e, "a table given twice (TOML error)"),
        ("fisheye", _sub(d, b"fisheye = false", b"fisheye = true"), e, "fisheye camera"),
        ("units_bad", _sub(d, b'units = "m"', b'units = "parsec"'), e, "unknown units"),
        ("up_bad", _sub(d, b'up = "z"', b'up = "x"'), e, "unknown up axis"),
        ("no_cameras", b'[metadata]\nunits = "m"\n', e, "no camera table"),
        ("name_empty", _sub(d, b'name = "cam01"', b'name = ""'), e, "empty camera name"),
        ("metadata_value", _sub(d, b"[metadata]\nunits", b"[metadata_]\nunits").replace(b"[cam_0]",
                                b"metadata = 3\n[cam_0]"), e, "metadata not a table"),
    ]
    return [Case("calibration", f"{n}.toml", data, ex, what) for n, data, ex, what in c]


def _markerset_cases() -> list[Case]:
    d = MARKERSET
    e = "error"
    c = [
        ("toml_syntax", _sub(d, b'name = "HEAD"', b'name = "HEAD'), e, "TOML syntax error"),
        ("duplicate_marker", _sub(d, b'name = "LASI"', b'name = "HEAD"'), e, "duplicate marker names"),
        ("offset_nan", _sub(d, b"[0, 0, 100]", b"[0, nan, 100]"), e, "NaN offset"),
        ("offset_inf", _sub(d, b"[0, 0, 100]", b"[0, -inf, 100]"), e, "infinite offset"),
        ("offset_1e400", _sub(d, b"[0, 0, 100]", b"[0, 1e400, 100]"), e, "1e400 offset"),
        ("offset_1e308", _sub(d, b"[0, 0, 100]", b"[0, 1e308, 100]"), "any", "1e308 offset"),
        ("offset_two", _sub(d, b"[0, 0, 100]", b"[0, 100]"), e, "offset of 2 numbers"),
        ("offset_bool", _sub(d, b"[0, 0, 100]", b"[0, true, 100]"), e, "a boolean in the offset"),
        ("offset_string", _sub(d, b"[0, 0, 100]", b'"0 0 100"'), e, "offset a string"),
        ("weight_negative", _sub(d, b"weight = 0.5", b"weight = -0.5"), e, "negative weight"),
        ("weight_nan", _sub(d, b"weight = 0.5", b"weight = nan"), e, "NaN weight"),
        ("weight_inf", _sub(d, b"weight = 0.5", b"weight = inf"), e, "infinite weight"),
        ("weight_typo", _sub(d, b"weight = 0.5", b"wieght = 0.5"), e, "misspelt key"),
        ("missing_joint", _sub(d, b'joint = "Head"\n', b""), e, "a marker without joint"),
        ("missing_units", _sub(d, b'units = "mm"\n', b""), e, "no units"),
        ("units_bad", _sub(d, b'units = "mm"', b'units = "ly"'), e, "unknown units"),
        ("up_bad", _sub(d, b'up = "z"', b'up = "x"'), e, "unknown up"),
        ("no_markers", d[: d.index(b"[[markers]]")], e, "no [[markers]]"),
        ("markers_not_tables", d[: d.index(b"[[markers]]")] + b"markers = [1, 2]\n", e, "markers = [1, 2]"),
        ("name_empty", _sub(d, b'name = "HEAD"', b'name = ""'), e, "empty marker name"),
        ("name_int", _sub(d, b'name = "HEAD"', b"name = 7"), e, "marker name a number"),
        ("integer_overflow", _sub(d, b"[0, 0, 100]", b"[0, 0, 99999999999999999999999]"), "any",
         "integer 10^23 (beyond 64 bits)"),
    ]
    return [Case("markerset", f"{n}.toml", data, ex, what) for n, data, ex, what in c]


def _session_cases() -> list[Case]:
    d = SESSION
    e = "error"
    c = [
        ("toml_syntax", _sub(d, b"fps = 120.0", b"fps = 120.0.0"), e, "TOML syntax error"),
        ("unknown_table", d + b"\n[captrue]\nx = 1\n", e, "unknown table (typo)"),
        ("unknown_key", _sub(d, b"noise_px", b"noise_pix"), e, "unknown key (typo)"),
        ("table_value", b"capture = 3\n" + d.replace(b"[capture]", b"[truth]"), e, "a table given as a value"),
        ("duplicate_key", _sub(d, b"fps = 120.0", b"fps = 120.0\nfps = 60.0"), e, "a key twice"),
        ("fps_zero", _sub(d, b"fps = 120.0", b"fps = 0.0"), "any", "fps 0"),
        ("fps_negative", _sub(d, b"fps = 120.0", b"fps = -120.0"), "any", "fps negative"),
        ("fps_nan", _sub(d, b"fps = 120.0", b"fps = nan"), "any", "fps NaN"),
        ("frames_huge", _sub(d, b"frames = 3", b"frames = %d" % HUGE_FRAMES), "any", "frames 10^12"),
    ]
    return [Case("session", n, data, ex, what) for n, data, ex, what in c]


def _detections_cases() -> list[Case]:
    d = DETECTIONS
    e = "error"
    c = [
        ("header_missing_col", _sub(d, b"frame,camera,x,y,label", b"frame,camera,x,label"), e,
         "header without y"),
        ("header_unknown_col", _sub(d, b"frame,camera,x,y,label", b"frame,camera,x,y,lable"), e,
         "unknown column"),
        ("header_repeated", _sub(d, b"frame,camera,x,y,label", b"frame,camera,x,y,x"), e, "repeated column"),
        ("no_header", d.split(b"\n", 1)[1], e, "no header line"),
        ("fields_short", _sub(d, b"0,cam02,311.01,502.25,LASI", b"0,cam02,311.01"), e, "a row of 3 fields"),
        ("fields_long", _sub(d, b"0,cam02,311.01,502.25,LASI", b"0,cam02,311.01,502.25,LASI,7"), e,
         "a row of 6 fields"),
        ("x_word", _sub(d, b"311.01", b"abc"), e, "x a word"),
        ("x_empty", _sub(d, b"311.01", b""), e, "x empty"),
        ("x_nan", _sub(d, b"311.01", b"nan"), e, "x NaN"),
        ("x_inf", _sub(d, b"311.01", b"-inf"), e, "x infinite"),
        ("x_1e400", _sub(d, b"311.01", b"1e400"), e, "x 1e400"),
        ("x_1e308", _sub(d, b"311.01", b"1e308"), "any", "x 1e308"),
        ("frame_negative", _sub(d, b"1,cam01,101.5", b"-1,cam01,101.5"), e, "negative frame"),
        ("frame_float", _sub(d, b"1,cam01,101.5", b"1.5,cam01,101.5"), e, "frame not whole"),
        ("frame_huge", _sub(d, b"1,cam01,101.5", b"%d,cam01,101.5" % HUGE_FRAMES), "any",
         "frame index 10^12 (a lying size for later stages)"),
        ("frame_overflow", _sub(d, b"1,cam01,101.5", b"99999999999999999999,cam01,101.5"), e,
         "frame index beyond 64 bits"),
        ("quote_unclosed", _sub(d, b"0,cam02,", b'0,"cam02,'), e, "an unclosed quote"),
        ("nul_byte", _sub(d, b"cam02,311", b"cam\x0002,311"), "any", "a NUL byte in a name"),
        ("header_only", d.split(b"\n", 1)[0] + b"\n", "any", "header only (no detections)"),
        ("lone_cr", d.replace(b"\n", b"\r\n").replace(b"311.01", b"311\r.01"), e,
         "CRLF file with a lone CR inside a field (found by fuzzing)"),
    ]
    return [Case("detections", f"{n}.csv", data, ex, what) for n, data, ex, what in c]


def _wand_cases() -> list[Case]:
    d = WAND
    e = "error"
    c = [("header_bad", _sub(d, b",marker", b",mark"), e, "unknown header"),
         ("x_word", _sub(d, b"1221.7009", b"abc"), e, "x a word"),
         ("x_nan", _sub(d, b"1221.7009", b"nan"), e, "x NaN"),
         ("x_inf", _sub(d, b"1221.7009", b"inf"), e, "x infinite"),
         ("frame_negative", _sub(d, b"1,cam02", b"-1,cam02"), e, "negative frame"),
         ("unknown_camera", _sub(d, b"cam02", b"cam09"), e, "a camera not in the calibration"),
         ("fields_short", _sub(d, b",300.5,200.25,0", b",300.5"), e, "a short row"),
         ("frame_overflow", _sub(d, b"1,cam02", b"99999999999999999999,cam02"), e,
          "frame beyond 64 bits (found by fuzzing)")]
    return [Case("wand", f"{n}.csv", data, ex, what) for n, data, ex, what in c]


def _edit_script_cases() -> list[Case]:
    d = EDIT_SCRIPT
    e = "error"
    c = [("unknown_op", _sub(d, b'"cut"', b'"cutt"'), e, "unknown operation"),
         ("unknown_option", _sub(d, b"cutoff", b"cutof"), e, "unknown option"),
         # Option values are checked when the operation runs (mocap edit --script), not by load_script.
         ("cutoff_nan", _sub(d, b"6.0", b"nan"), "any", "cutoff NaN"),
         ("cutoff_negative", _sub(d, b"6.0", b"-6.0"), "any", "cutoff negative"),
         ("start_huge", _sub(d, b"start = 0", b"start = %d" % HUGE_FRAMES), "any", "start 10^12 frames"),
         ("no_ops", b"# nothing\n", e, "no [[op]] tables"),
         ("op_not_table", b"op = 3\n", e, "op = 3")]
    return [Case("edit_script", f"{n}.toml", data, ex, what) for n, data, ex, what in c]


def _npz_cases() -> list[Case]:
    import numpy as np

    good = _npz_arrays()
    e = "error"
    valid = _npz(good)

    def without(k):
        return _npz({a: v for a, v in good.items() if a != k})

    def with_(**kw):
        return _npz({**good, **kw})

    c = [
        ("empty", b"", e, "empty file"),
        ("truncated_50", valid[: len(valid) // 2], e, "truncated zip (50%)"),
        ("truncated_end", valid[:-10], e, "zip cut before its directory end"),
        ("junk", _junk(5, 2000), e, "binary junk"),
        ("zip_not_npy", _zip({"frame.npy": b"not an npy"}), e, "a zip of a non-.npy member"),
        ("missing_x", without("x"), e, "missing array x"),
        ("missing_names", without("camera_names"), e, "camera indices without camera_names"),
        ("shape_mismatch", with_(x=np.array([1.0, 2.0])), e, "x shorter than frame"),
        ("two_dim", with_(x=np.ones((3, 2))), e, "x of two dimensions"),
        ("frame_float", with_(frame=np.array([0.0, 0.5, 1.0])), e, "frame floats"),
        ("frame_negative", with_(frame=np.array([0, -1, 1])), e, "a negative frame"),
        ("x_nan", with_(x=np.array([1.0, np.nan, 3.0])), e, "NaN x"),
        ("x_inf", with_(y=np.array([1.0, np.inf, 3.0])), e, "infinite y"),
        ("camera_out_of_range", with_(camera=np.array([0, 7, 0])), e, "a camera index out of range"),
        ("camera_float", with_(camera=np.array([0.0, 1.0, 0.0])), e, "camera floats"),
        ("pickled", _npz({**good, "x": np.array([1, "a", None], dtype=object)}, pickle_ok=True), e,
         "an object array (pickle: refused)"),
        ("complex_x", with_(x=np.array([1 + 1j, 2, 3])), "any", "complex x"),
        ("frame_huge", with_(frame=np.array([0, 0, HUGE_FRAMES])), "any", "frame index 10^12"),
        ("compression_unknown", _zip_method(valid, 99), e, "zip members with compression method 99"),
        ("npy_header_lies", _zip({"frame.npy": _npy_lying_header(), **{f"{k}.npy": _npy(v) for k, v in
                                                                      good.items() if k != "frame"}}), e,
         "an .npy header declaring 10^12 elements"),
    ]
    return [Case("npz", f"{n}.npz", data, ex, what) for n, data, ex, what in c]


def _zip_method(data: bytes, method: int) -> bytes:
    """``data`` (a zip) with every member's compression method set to ``method`` (local and central
    headers)."""
    b = bytearray(data)
    for sig, off in ((b"PK\x03\x04", 8), (b"PK\x01\x02", 10)):
        i = b.find(sig)
        while i >= 0:
            b[i + off:i + off + 2] = struct.pack("<H", method)
            i = b.find(sig, i + 4)
    return bytes(b)


def _npy(a) -> bytes:
    import numpy as np

    b = io.BytesIO()
    np.lib.format.write_array(b, np.asarray(a), allow_pickle=False)
    return b.getvalue()


def _npy_lying_header() -> bytes:
    header = f"{{'descr': '<i8', 'fortran_order': False, 'shape': ({HUGE_FRAMES},), }}"
    header = header + " " * (-(len(header) + 11) % 64) + "\n"
    return b"\x93NUMPY\x01\x00" + struct.pack("<H", len(header)) + header.encode("latin-1") + b"\0" * 64


def _zip(members: dict[str, bytes]) -> bytes:
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w", compression=zipfile.ZIP_DEFLATED) as zf:
        for name in sorted(members):
            zf.writestr(zipfile.ZipInfo(name, date_time=(1980, 1, 1, 0, 0, 0)), members[name])
    return buf.getvalue()


def _image_cases() -> list[Case]:
    png, jpg = _png(), _jpeg()
    e = "error"
    # A PNG header claiming a 10^5 x 10^5 image: a decoder must refuse it rather than allocate 10 GB.
    ihdr = struct.pack(">IIBBBBB", 100000, 100000, 8, 0, 0, 0, 0)
    import zlib

    chunk = b"IHDR" + ihdr
    big = png[:8] + struct.pack(">I", 13) + chunk + struct.pack(">I", zlib.crc32(chunk)) + png[33:]
    c = [
        ("zero_byte.png", b"", e, "zero-byte .png"),
        ("text.png", b"this is not an image\n", e, "a text file named .png"),
        ("truncated_header.png", png[:20], e, "a PNG cut inside its header"),
        ("truncated_half.png", png[: len(png) // 2], e, "a PNG cut in half"),
        ("junk.png", _junk(6, 2000), e, "binary junk"),
        ("signature_only.png", png[:8], e, "only the PNG signature"),
        ("huge_dims.png", big, e, "a PNG header declaring 100000 x 100000 pixels"),
        ("truncated.jpg", jpg[: len(jpg) // 3], "any", "a JPEG cut at a third"),
        ("zero_byte.jpg", b"", e, "zero-byte .jpg"),
    ]
    return [Case("image", n, data, ex, what) for n, data, ex, what in c]


def broken_cases() -> list[Case]:
    """Every case of the corpus, in a fixed order (unique (fmt, name) pairs)."""
    v = valid_files()
    cases: list[Case] = []
    for fmt in ("bvh", "trc", "c3d", "calibration", "markerset", "session", "detections", "wand",
                "edit_script"):
        cases += _generic(fmt, v[fmt])
    cases += _wand_cases() + _edit_script_cases()
    cases += _bvh_cases() + _trc_cases() + _c3d_cases() + _calibration_cases() + _markerset_cases()
    cases += _session_cases() + _detections_cases() + _npz_cases() + _image_cases()
    cases = [Case(c.fmt, c.name if c.fmt != "session" else c.name.removesuffix(".toml"), c.data, c.expect,
                  c.what) for c in cases]
    seen = set()
    for c in cases:
        key = (c.fmt, c.name)
        assert key not in seen, key
        seen.add(key)
    return cases


# ------------------------------------------------------------------------------ fuzzing: mutations, readers

# Tokens worth inserting: number edge cases, structure characters, line ends, bytes that are not UTF-8.
TOKENS = (b"nan", b"-inf", b"1e400", b"1e308", b"-0", b"99999999999999999999", b"1e-400", b".", b"-", b"+",
          b"e", b"{", b"}", b"[", b"]", b"=", b'"', b",", b"\t", b"\n", b"\r", b"\r\n", b" ", b"\x00", b"\xff",
          b"\xc3", b"\xef\xbb\xbf", b"%d" % HUGE_FRAMES, b"0", b"-1", b"JOINT", b"End Site", b"CHANNELS 3",
          b"MOTION", b"Frames:", b"[[markers]]", b"[metadata]", b"\x50", b"\xff\xff\xff\x7f")
MUTATIONS = ("flip", "set", "insert", "delete", "truncate", "duplicate", "token", "swap")


def mutate(data: bytes, ops) -> bytes:
    """Apply mutations ``ops`` = [(kind, position, value, length)] in turn (positions taken modulo the
    current size): flip a bit, set a byte, insert bytes, delete a run, truncate, duplicate a run,
    insert a token of `TOKENS`, swap two runs. Deterministic."""
    b = bytearray(data)
    for kind, pos, value, length in ops:
        n = len(b)
        i = pos % (n + 1)
        if kind == "flip" and n:
            b[i % n] ^= 1 << (value % 8)
        elif kind == "set" and n:
            b[i % n] = value % 256
        elif kind == "insert":
            b[i:i] = bytes((value + k * 131) % 256 for k in range(length % 8 + 1))
        elif kind == "delete":
            del b[i:i + length]
        elif kind == "truncate":
            del b[i:]
        elif kind == "duplicate":
            b[i:i] = b[i:i + length]
        elif kind == "token":
            b[i:i] = TOKENS[value % len(TOKENS)]
        elif kind == "swap" and n:
            j = value * 7919 % n
            a, c = bytes(b[i:i + length]), bytes(b[j:j + length])
            if i + length <= j:
                b[j:j + len(c)] = a
                b[i:i + len(a)] = c
    return bytes(b)


def random_ops(rng: random.Random, max_ops: int = 6) -> list[tuple[str, int, int, int]]:
    """Mutations drawn from ``rng`` (for the long fuzz runs; the tests draw them with hypothesis)."""
    return [(rng.choice(MUTATIONS), rng.randrange(1 << 20), rng.randrange(256), rng.randrange(1, 64))
            for _ in range(rng.randint(1, max_ops))]


def _write(tmp: Path, name: str, data: bytes) -> Path:
    p = tmp / name
    p.parent.mkdir(parents=True, exist_ok=True)
    p.write_bytes(data)
    return p


def _read_bvh(data: bytes, tmp: Path):
    from mocap.io.bvh import parse_bvh

    return parse_bvh(data, name="fuzz.bvh")


def _read_trc(data: bytes, tmp: Path):
    from mocap.io.trc import parse_trc

    return parse_trc(data, name="fuzz.trc")


def _read_c3d(data: bytes, tmp: Path):
    from mocap.io.c3d import parse_c3d_info

    return parse_c3d_info(data, name="fuzz.c3d")


def _read_calibration(data: bytes, tmp: Path):
    from mocap.io.calibration_toml import read_calibration

    return read_calibration(_write(tmp, "fuzz.toml", data))


def _read_markerset(data: bytes, tmp: Path):
    from mocap.io.markerset_toml import parse_markerset

    return parse_markerset(data, name="fuzz.toml")


def _read_session(data: bytes, tmp: Path):
    from mocap.pipeline.session import load_session

    _write(tmp, "session.toml", data)
    return load_session(tmp)


def _read_detections(data: bytes, tmp: Path):
    from mocap.io.detections import read_detections

    return read_detections(_write(tmp, "fuzz.csv", data))


def _read_npz(data: bytes, tmp: Path):
    from mocap.io.detections import read_detections

    return read_detections(_write(tmp, "fuzz.npz", data))


def _read_image(data: bytes, tmp: Path):
    from mocap.reconstruct.blobs import read_image_frames

    _write(tmp, "frames/cam01/frame_000000.png", data)
    return read_image_frames(tmp / "frames", ["cam01"])


def _read_wand(data: bytes, tmp: Path):
    from mocap.calibrate.wand import read_wand

    return read_wand(_write(tmp, "fuzz.csv", data), ["cam01", "cam02"])


def _read_edit_script(data: bytes, tmp: Path):
    from mocap.edit.script import load_script

    return load_script(_write(tmp, "fuzz.toml", data))


# name -> reader(bytes, scratch folder): the parsers the fuzzers drive (in-process, one file each).
READERS = {"bvh": _read_bvh, "trc": _read_trc, "c3d": _read_c3d, "calibration": _read_calibration,
           "markerset": _read_markerset, "session": _read_session, "detections": _read_detections,
           "npz": _read_npz, "image": _read_image, "wand": _read_wand, "edit_script": _read_edit_script}
# Readers whose messages this corpus holds to one line (the others are reported in docs/reliability.md).
ONE_LINE = ("bvh", "trc", "c3d", "markerset")


def case_path(root: Path, case: Case) -> Path:
    """Where `write_corpus` puts a case: ROOT/FMT/NAME (a session: ROOT/session/NAME/session.toml)."""
    if case.fmt == "session":
        return root / "session" / case.name / "session.toml"
    return root / case.fmt / case.name


def write_corpus(root: str | Path) -> list[tuple[Case, Path]]:
    """Write every case under ``root`` (see `case_path`); returns (case, path) pairs."""
    root = Path(root)
    out = []
    for case in broken_cases():
        p = case_path(root, case)
        p.parent.mkdir(parents=True, exist_ok=True)
        p.write_bytes(case.data)
        out.append((case, p))
    return out


def report(markdown_root: str = "tests/data/broken") -> str:
    """A markdown table: every case, its input class and what the reader does with it (docs/reliability.md)."""
    import re
    import tempfile

    from mocap.errors import MocapError

    rows = ["| format | file | input class | expected | behaviour |", "| --- | --- | --- | --- | --- |"]
    for case in broken_cases():
        with tempfile.TemporaryDirectory() as d:
            try:
                READERS[case.fmt](case.data, Path(d))
                got = "accepted"
            except MocapError as e:
                msg = re.sub(r"^(?:/\S*/)?(fuzz\.\w+|session\.toml|frame_000000\.png)", "FILE", str(e))
                got = "error: " + msg.replace(d + "/", "").replace("|", "\\|")
            except Exception as e:  # a crash: reported as such
                got = f"**CRASH** {type(e).__name__}: {str(e)[:100]}".replace("|", "\\|")
        got = got if len(got) <= 150 else got[:147] + "..."
        rows.append(f"| {case.fmt} | {case.name} | {case.what} | {case.expect} | {got} |")
    return "\n".join(rows) + "\n"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", default=str(Path(__file__).resolve().parent / "broken"))
    ap.add_argument("--report", action="store_true", help="print the markdown table of cases and behaviours")
    a = ap.parse_args(argv)
    if a.report:
        print(report(), end="")
        return 0
    pairs = write_corpus(a.out)
    total = sum(len(c.data) for c, _ in pairs)
    print(f"wrote {len(pairs)} files ({total / 1e6:.2f} MB) under {a.out}")
    return 0


if __name__ == "__main__":
    sys.path.insert(0, str(Path(__file__).resolve().parents[2]))
    sys.exit(main())

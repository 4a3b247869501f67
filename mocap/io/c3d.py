"""C3D marker files: written through ezc3d, read with a strict numpy decoder checked against ezc3d.

What we read: the 3D points (POINT:LABELS, LABELS2, ... continuation, the first POINT:USED of them), the
rate (POINT:RATE, else the header's), the units (POINT:UNITS: mm, cm, m or in; mm where absent, as the
standard says), the residuals (the 4th word of each point: sign bit = invalid sample, a NaN position; bits
8-14 the cameras; the low byte the residual / |POINT:SCALE|) and the first frame
(TRIAL:ACTUAL_START_FIELD, else the header's). Integer storage (POINT:SCALE > 0: coordinates are int16
times the scale) and float storage (POINT:SCALE < 0); Intel (processor byte 84), DEC (85, VAX F-floating)
and MIPS / SGI (86, big-endian) byte orders. Analog data, force plates and events are not read.

Why not ezc3d for reading: ezc3d 1.7.2 segfaults on some malformed parameter sections (a one-byte change
of a parameter name or of a description length is enough), refuses MIPS files, reads the residual from the
camera-mask byte, derives the frame layout from ANALOG:RATE (c3d.org's sample 28 has none: every frame
after the first comes out misaligned) and silently returns fewer frames from a truncated file. The reader
here checks the header (parameter block pointer, the 0x50 key, processor type 84..86), walks the parameter
section checking every record's bounds, types, dimensions and group before using it, and checks the data
section's size against the declared frame count: junk is a `FormatError` naming the file and the reason.
The tests compare it with ezc3d on every file where ezc3d gets the layout right. More than 65535 frames:
TRIAL:ACTUAL_START_FIELD / ACTUAL_END_FIELD or POINT:LONG_FRAMES, as Vicon writes them.

Inside the library positions are metres, Z-up; C3D files are Z-up by default (``up="y"`` for Y-up files,
converted as TRC / BVH are: file (x, y, z) -> (x, -z, y)).

Writing (`write_c3d`): ezc3d writes the header and parameter section (Intel byte order, float storage,
``units`` (mm by default), POINT:LABELS and LABELS2 ... past 255 markers, POINT:RATE, POINT:SCALE =
-(residual resolution), TRIAL:ACTUAL_START_FIELD / ACTUAL_END_FIELD, POINT:LONG_FRAMES past 65535 frames);
the point block is then written here as the standard has it (ezc3d would put the residual in the
camera-mask byte): x, y, z and the residual word (residual / scale in the low byte, 0 for a valid sample
without one, -1 with zero coordinates for NaN samples). Atomic: a temporary file in the target folder,
renamed into place.
"""

from __future__ import annotations

import math
import os
import tempfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from mocap.errors import FormatError, MocapError
from mocap.io.atomic import check_output_path, write_bytes_atomic
from mocap.markerset import Markers

__all__ = ["UNITS", "PROCESSORS", "C3DHeader", "parse_header", "read_c3d", "read_c3d_info", "write_c3d",
           "transcode", "decode_points", "residual_scale", "parse_c3d_info"]

UNITS = {"mm": 0.001, "cm": 0.01, "m": 1.0, "in": 0.0254}
_UNIT_NAMES = {"mm": "mm", "millimeter": "mm", "millimeters": "mm", "millimetre": "mm", "millimetres": "mm",
               "cm": "cm", "centimeter": "cm", "centimeters": "cm", "centimetre": "cm", "centimetres": "cm",
               "m": "m", "meter": "m", "meters": "m", "metre": "m", "metres": "m",
               "in": "in", "inch": "in", "inches": "in"}
PROCESSORS = {84: "Intel", 85: "DEC", 86: "MIPS"}
_RESIDUAL_RESOLUTION_M = 1e-5  # written residuals resolve 0.01 mm (when the largest fits in 255 steps)
_MAX_HEADER_FRAME = 65535


# ------------------------------------------------------------------------------------------ byte orders


def _f32(raw: bytes | np.ndarray, processor: int) -> np.ndarray:
    """float64 values of 4-byte floats in ``processor``'s format (Intel / MIPS IEEE, DEC F-floating)."""
    b = np.frombuffer(raw, np.uint8) if isinstance(raw, bytes | bytearray | memoryview) else raw
    b = b[: b.size // 4 * 4]
    if processor == 86:
        return b.view(">f4").astype(np.float64)
    if processor == 85:  # DEC: 16-bit words swapped, exponent bias 128 and 0.1f mantissa: IEEE bits / 4
        sw = b.reshape(-1, 2, 2)[:, ::-1].reshape(-1)
        return sw.view("<f4").astype(np.float64) / 4.0
    return b.view("<f4").astype(np.float64)


def _f32_bytes(values: np.ndarray, processor: int) -> np.ndarray:
    """4-byte floats of ``values`` in ``processor``'s format, as uint8 (inverse of `_f32`)."""
    v = np.asarray(values, np.float64)
    if processor == 86:
        return v.astype(">f4").view(np.uint8)
    if processor == 85:  # -0.0 has no DEC form (sign with exponent 0 is a reserved operand): write 0
        b = (np.where(v == 0, 0.0, v) * 4.0).astype("<f4").view(np.uint8)
        return b.reshape(-1, 2, 2)[:, ::-1].reshape(-1).copy()
    return v.astype("<f4").view(np.uint8)


def _i16(raw: bytes | np.ndarray, processor: int) -> np.ndarray:
    b = np.frombuffer(raw, np.uint8) if isinstance(raw, bytes | bytearray | memoryview) else raw
    b = b[: b.size // 2 * 2]
    return b.view(">i2" if processor == 86 else "<i2").astype(np.int64)


# ----------------------------------------------------------------------------------------------- header


@dataclass(frozen=True)
class C3DHeader:
    """The first 512-byte block of a C3D file, as checked by `parse_header`. Frames are the header's
    16-bit fields (1-based as written); ``storage`` is "float" (scale < 0) or "int"."""

    processor: int
    parameter_block: int
    parameter_blocks: int
    n_points: int
    analog_per_frame: int
    first_frame: int
    last_frame: int
    scale: float
    data_start: int
    rate: float

    @property
    def storage(self) -> str:
        return "float" if self.scale < 0 else "int"

    @property
    def processor_name(self) -> str:
        return PROCESSORS[self.processor]

    @property
    def byte_order(self) -> str:
        return {84: "little-endian (Intel)", 85: "little-endian (DEC floats)", 86: "big-endian (MIPS)"}[
            self.processor]


def parse_header(data: bytes, name: str = "<c3d>") -> C3DHeader:
    """Check and decode a C3D header (the first 512 bytes and the parameter section's 4-byte preamble);
    `FormatError` naming ``name`` and what is wrong."""
    size = len(data)
    if size == 0:
        raise FormatError(name, "empty file, expected a C3D file")
    if size < 512:
        raise FormatError(name, f"not a C3D file: {size} bytes, shorter than the 512-byte header")
    if data[1] != 0x50:
        raise FormatError(name, f"not a C3D file: byte 2 is 0x{data[1]:02X}, expected the C3D key 0x50")
    pblock = data[0]
    if pblock < 2:
        raise FormatError(name, f"bad C3D header: parameter section pointer is block {pblock}, expected 2 "
                                "or more")
    pstart = (pblock - 1) * 512
    if size < pstart + 4:
        raise FormatError(name, f"truncated C3D file: the parameter section starts at block {pblock} "
                                f"(byte {pstart}) but the file has {size} bytes")
    proc = data[pstart + 3]
    if proc not in PROCESSORS:
        raise FormatError(name, f"bad C3D parameter section: processor type byte is {proc}, expected 84 "
                                "(Intel), 85 (DEC) or 86 (MIPS)")
    nblocks = data[pstart + 2]
    words = _i16(data[:24], proc) & 0xFFFF  # header words 1..12 as unsigned 16-bit
    n_points, analog, first, last, data_start = (int(words[i]) for i in (1, 2, 3, 4, 8))
    scale = float(_f32(data[12:16], proc)[0])
    rate = float(_f32(data[20:24], proc)[0])
    if nblocks < 1:
        raise FormatError(name, "bad C3D parameter section: it declares 0 blocks")
    if size < pstart + nblocks * 512 - 511:
        raise FormatError(name, f"truncated C3D file: the parameter section declares {nblocks} blocks of 512 "
                                f"bytes from byte {pstart}, the file has {size} bytes")
    if not math.isfinite(scale) or not math.isfinite(rate):
        raise FormatError(name, f"bad C3D header: scale factor {scale!r} or frame rate {rate!r} is not a "
                                "finite number")
    return C3DHeader(proc, pblock, nblocks, n_points, analog, first, last, scale, data_start, rate)


# -------------------------------------------------------------------------------- parameters (own walk)


def _signed8(b: int) -> int:
    return b - 256 if b > 127 else b


def _text(b: bytes) -> str:
    """A C3D character field: UTF-8 (as ezc3d writes it) else Latin-1, padding spaces and NULs stripped."""
    try:
        t = b.decode("utf-8")
    except UnicodeDecodeError:
        t = b.decode("latin-1")
    return t.strip(" \x00")


def _walk_parameters(data: bytes, header: C3DHeader, name: str):
    """Check the parameter section's structure; return its numeric fields as (kind, offset, count) (kind
    "i2" for 16-bit integers, the 'next' offsets and INT data, "f4" for floats: used by `transcode`) and
    its values, {"GROUP:PARAM": value} (a list of str for characters, else a numpy array, C order of the
    file's dimensions reversed) and where they are, {"GROUP:PARAM": (type, byte offset, count)}.

    Every record must lie inside the section and before the next one, with a known data type (-1 char, 1
    byte, 2 int, 4 float), at most 7 dimensions, a non-zero group id, parameters only in groups that the
    section declares, no name twice: ezc3d 1.7 trusts these and crashes (segfaults) on some violations."""
    proc = header.processor
    start = (header.parameter_block - 1) * 512
    pos = start + 4
    end = min(len(data), start + header.parameter_blocks * 512)
    fields: list[tuple[str, int, int]] = []
    groups: dict[int, str] = {}
    params: list[tuple[int, str, int]] = []
    raw_values: list[tuple[int, str, int, list[int], int]] = []

    def bad(at: int, what: str) -> FormatError:
        return FormatError(name, f"bad C3D parameter section at byte {at}: {what}")

    while pos + 2 <= end:
        nlen = abs(_signed8(data[pos]))
        if nlen == 0:
            break
        gid = _signed8(data[pos + 1])
        off_at = pos + 2 + nlen
        if off_at + 2 > end:
            raise bad(pos, "a record runs past the end of the section")
        rec_name = data[pos + 2:off_at]
        if gid == 0 or any(c < 33 or c > 126 for c in rec_name):
            raise bad(pos, f"group id {gid}, name {rec_name[:40]!r}: expected a non-zero id and a "
                           "printable name")
        nxt = int(_i16(data[off_at:off_at + 2], proc)[0]) & 0xFFFF
        stop = off_at + nxt if nxt else end
        if stop > end:
            raise bad(pos, f"the next record is at byte {stop}, past the section's end ({end})")
        fields.append(("i2", off_at, 1))
        p = off_at + 2
        text = rec_name.decode("ascii").upper()
        if gid > 0:  # a parameter: type, dimensions, data, description
            if p + 2 > stop:
                raise bad(pos, f"parameter {text} is cut short")
            typ, ndim = _signed8(data[p]), data[p + 1]
            if typ not in (-1, 1, 2, 4):
                raise bad(pos, f"parameter {text} has data type {typ}, expected -1, 1, 2 or 4")
            if ndim > 7:
                raise bad(pos, f"parameter {text} has {ndim} dimensions, at most 7 are allowed")
            dims = list(data[p + 2:p + 2 + ndim])
            count = int(np.prod(dims)) if ndim else 1
            first = p + 2 + ndim
            after = first + count * abs(typ)
            if after + 1 > stop or after + 1 + data[after] > stop:
                raise bad(pos, f"parameter {text}: its {count} values and description run past the record")
            if data[after] > 127:
                raise bad(pos, f"parameter {text}: description length {data[after]}, expected 0..127")
            if typ == 2:
                fields.append(("i2", first, count))
            elif typ == 4:
                fields.append(("f4", first, count))
            params.append((gid, text, pos))
            raw_values.append((gid, text, typ, dims, first))
        else:
            if p + 1 > stop or p + 1 + data[p] > stop:
                raise bad(pos, f"group {text}: its description runs past the record")
            if data[p] > 127:
                raise bad(pos, f"group {text}: description length {data[p]}, expected 0..127")
            if -gid in groups or text in groups.values():
                raise bad(pos, f"group {text} (id {-gid}) is declared twice")
            groups[-gid] = text
        if nxt == 0:
            break
        pos = stop
    seen: set[tuple[int, str]] = set()
    for gid, text, at in params:
        if gid not in groups:
            raise bad(at, f"parameter {text} belongs to group id {gid}, which the section does not declare")
        if (gid, text) in seen:
            raise bad(at, f"parameter {groups[gid]}:{text} is given twice")
        seen.add((gid, text))
    values: dict[str, object] = {}
    where: dict[str, tuple[int, int, int]] = {}
    for gid, text, typ, dims, first in raw_values:
        count = int(np.prod(dims)) if dims else 1
        raw = data[first:first + count * abs(typ)]
        if typ == -1:
            width = dims[0] if dims else 1
            n = count // width if width else 0
            value = [_text(raw[i * width:(i + 1) * width]) for i in range(n)]
        elif typ == 1:
            value = np.frombuffer(raw, np.uint8).astype(np.int64)
        elif typ == 2:
            value = _i16(raw, proc)
        else:
            value = _f32(raw, proc)
        if typ != -1 and len(dims) > 1:
            value = value.reshape(dims[::-1])
        values[f"{groups[gid]}:{text}"] = value
        where[f"{groups[gid]}:{text}"] = (typ, first, count)
    return fields, values, where


def transcode(data: bytes, processor: int, name: str = "<c3d>") -> bytes:
    """The same C3D file in another processor's byte order and float format (84 Intel, 85 DEC, 86 MIPS):
    header words, parameter numbers and the data section are converted, characters and bytes kept.
    Exact both ways between Intel and MIPS (a byte swap); DEC floats hold the same 24-bit mantissas."""
    h = parse_header(data, name)
    src, dst = h.processor, processor
    if dst not in PROCESSORS:
        raise ValueError(f"processor must be one of {sorted(PROCESSORS)}, not {processor!r}")
    out = np.frombuffer(data, np.uint8).copy()

    def conv(kind: str, off: int, count: int) -> None:
        size = 2 if kind == "i2" else 4
        seg = out[off:off + size * count]
        seg = seg[: seg.size // size * size]  # whole values only (a file may end inside one)
        if kind == "i2":
            v = _i16(seg, src)
            out[off:off + seg.size] = v.astype(">i2" if dst == 86 else "<i2").view(np.uint8)
        else:
            out[off:off + seg.size] = _f32_bytes(_f32(seg, src), dst)

    # Header: words 2..6 and 9..10 integers, 7-8 scale, 11-12 rate; word 150.. events (times are floats).
    conv("i2", 2, 5)
    conv("f4", 12, 1)
    conv("i2", 16, 2)
    conv("f4", 20, 1)
    conv("i2", 298, 2)  # key (12345) and event count
    conv("f4", 304, 18)
    fields, _, _ = _walk_parameters(data, h, name)
    for kind, off, count in fields:
        conv(kind, off, count)
    out[(h.parameter_block - 1) * 512 + 3] = dst
    start = (h.data_start - 1) * 512
    if start < len(data):
        conv("f4" if h.scale < 0 else "i2", start, (len(data) - start) // (4 if h.scale < 0 else 2))
    return out.tobytes()


# --------------------------------------------------------------------------------------------- reading


def decode_points(data: bytes, header: C3DHeader, n_points: int, n_frames: int, scale: float,
                  data_start: int, analog_per_frame: int | None = None):
    """Points of the data section decoded with numpy (no loop over frames): (F, P, 3) coordinates in the
    file's units (NaN for invalid samples) and (F, P) residuals in the file's units (NaN where invalid).
    A frame is 4 words per point then ``analog_per_frame`` analog words (default: the header's count)."""
    proc = header.processor
    analog = header.analog_per_frame if analog_per_frame is None else analog_per_frame
    per_frame = 4 * n_points + analog
    elem = 4 if scale < 0 else 2
    start = (data_start - 1) * 512
    raw = np.frombuffer(data, np.uint8, count=n_frames * per_frame * elem, offset=start)
    # The point words only (analog samples are skipped before anything is converted), then decoded.
    points = np.ascontiguousarray(raw.reshape(n_frames, per_frame * elem)[:, :4 * n_points * elem])
    vals = _f32(points.reshape(-1), proc) if elem == 4 else _i16(points.reshape(-1), proc).astype(np.float64)
    block = vals.reshape(n_frames, n_points, 4)
    xyz = block[..., :3] * (1.0 if elem == 4 else scale)
    # The 4th word is a 16-bit integer (stored as a float in float storage): a value that is not one
    # (NaN, infinite, out of range: a corrupt file) marks the sample invalid, as do non-finite coordinates
    # (some writers store missing samples as NaN floats).
    w4 = block[..., 3]
    ok = np.isfinite(w4) & (np.abs(w4) < 32768.0) & np.isfinite(xyz).all(axis=-1)
    word = np.round(np.where(ok, w4, -1.0)).astype(np.int64)
    invalid = word < 0
    xyz[invalid] = np.nan
    res = (word & 0xFF) * abs(scale)
    return xyz, np.where(invalid, np.nan, res.astype(np.float64))


def _param(params: dict, group: str, key: str):
    return params.get(f"{group}:{key}")


def _first_number(v) -> float | None:
    """The first value of a numeric parameter, None where absent, empty, characters or not finite."""
    if v is None or isinstance(v, list):
        return None
    a = np.asarray(v, dtype=np.float64).reshape(-1)
    return float(a[0]) if a.size and math.isfinite(a[0]) else None


def _labels(params, n: int, name: str) -> list[str]:
    labels: list[str] = []
    for key in ["LABELS"] + [f"LABELS{i}" for i in range(2, 1000)]:
        v = _param(params, "POINT", key)
        if v is None:
            if key != "LABELS":
                break
            continue
        if not isinstance(v, list):
            raise FormatError(name, f"POINT:{key} holds numbers, expected the markers' names (characters)")
        labels += [str(x).strip() for x in v]
    labels = labels[:n] + [""] * (n - len(labels))
    out: list[str] = []
    seen: set[str] = set()
    for i, lab in enumerate(labels):  # empty labels get a number; duplicates a suffix (names must be unique)
        base = lab or f"M{i + 1:03d}"
        cand, k = base, 2
        while cand in seen:
            cand, k = f"{base}_{k}", k + 1
        seen.add(cand)
        out.append(cand)
    return out


def _text_param(params: dict, group: str, key: str) -> str:
    """The first string of a character parameter ('' where absent or not characters)."""
    v = _param(params, group, key)
    return str(v[0]).strip() if isinstance(v, list) and v else ""


def _two_words(v) -> int | None:
    """A 32-bit frame number stored as two 16-bit words (low, high), as TRIAL:ACTUAL_*_FIELD are."""
    if v is None or isinstance(v, list):
        return None
    f = np.asarray(v, dtype=np.float64).reshape(-1)
    if f.size == 0 or not np.isfinite(f[:2]).all():
        return None
    a = f[:2].astype(np.int64)
    return int(a[0] & 0xFFFF) + (int(a[1] & 0xFFFF) << 16 if a.size > 1 else 0)


def _units(params, name: str) -> str:
    v = _param(params, "POINT", "UNITS")
    if v is not None and not isinstance(v, list):
        raise FormatError(name, "POINT:UNITS holds numbers, expected characters (mm, cm, m or in)")
    text = (str(v[0]) if v else "").strip()
    if not text:
        return "mm"
    unit = _UNIT_NAMES.get(text.lower())
    if unit is None:
        raise FormatError(name, f"POINT:UNITS is {text!r}, expected mm, cm, m or in")
    return unit


def _read_file(path: Path) -> bytes:
    try:
        return path.read_bytes()
    except OSError as e:
        raise MocapError(f"{path}: cannot read ({e.strerror or e})") from None


def read_c3d_info(path: str | os.PathLike, *, up: str = "z") -> tuple[Markers, dict]:
    """`read_c3d` and what the file stores: units, rate, processor, storage, scale, first frame, counts."""
    path = Path(path)
    return parse_c3d_info(_read_file(path), name=str(path), up=up)


def parse_c3d_info(data: bytes, *, name: str = "<c3d>", up: str = "z") -> tuple[Markers, dict]:
    """`read_c3d_info` of a C3D file's bytes (``name`` for the messages)."""
    if up not in ("y", "z"):
        raise ValueError(f"up axis must be 'y' or 'z', not {up!r}")
    header = parse_header(data, name)
    _, params, _ = _walk_parameters(data, header, name)
    used = _first_number(_param(params, "POINT", "USED"))
    n_points = int(used) if used is not None else header.n_points
    n_points = n_points + 65536 if n_points < 0 else n_points  # a 16-bit count past 32767
    units = _units(params, name)
    rate = _first_number(_param(params, "POINT", "RATE"))
    if rate is None or not rate > 0:
        rate = header.rate
    if math.isfinite(rate):
        rate = float(str(np.float32(rate)))  # a 32-bit float: its shortest digits (29.97, not 29.969999)
    if not (math.isfinite(rate) and rate > 0):
        raise FormatError(name, f"no frame rate: POINT:RATE and the header's rate are {rate!r}, expected a "
                                "positive number of Hz")
    scale = _first_number(_param(params, "POINT", "SCALE"))
    scale = header.scale if scale is None or scale == 0 or not math.isfinite(scale) else scale
    if scale == 0:
        raise FormatError(name, "POINT:SCALE and the header's scale factor are 0, expected a negative number "
                                "(float storage) or a positive one (integer storage)")
    ds = _first_number(_param(params, "POINT", "DATA_START"))
    data_start = int(ds) if ds and ds > 0 else header.data_start
    data_start = data_start if data_start > 0 else data_start + 65536  # a 16-bit word past 32767
    start_field = _two_words(_param(params, "TRIAL", "ACTUAL_START_FIELD"))
    end_field = _two_words(_param(params, "TRIAL", "ACTUAL_END_FIELD"))
    first = start_field if start_field is not None else header.first_frame
    # Frames declared: the header's 16-bit range, or past 65535 TRIAL:ACTUAL_*_FIELD / POINT:LONG_FRAMES.
    declared = header.last_frame - header.first_frame + 1 if header.last_frame >= header.first_frame else 0
    long_frames = _first_number(_param(params, "POINT", "LONG_FRAMES"))
    if start_field is not None and end_field is not None and end_field >= start_field:
        declared = max(declared, end_field - start_field + 1)
    if long_frames is not None and math.isfinite(long_frames) and long_frames > 0:
        declared = max(declared, int(long_frames))
    point_frames = _first_number(_param(params, "POINT", "FRAMES"))
    if declared == 0 and point_frames:  # a header without a frame range: POINT:FRAMES (16 bits, unsigned)
        declared = int(point_frames) & 0xFFFF
    if data_start <= header.parameter_block or (data_start - 1) * 512 > len(data):
        raise FormatError(name, f"bad C3D file: data starts at block {data_start}, expected after the "
                                f"parameter section and within the file ({len(data)} bytes)")
    elem = 4 if scale < 0 else 2
    # A frame is 4 words per point and the header's analog samples per frame (the header's count, not
    # ANALOG:USED x ANALOG:RATE / POINT:RATE: files without ANALOG:RATE, such as c3d.org's sample 28, are
    # misaligned by readers that derive it, ezc3d 1.7 among them); the parameters' count only where the
    # header's does not match the size of the data section and theirs does.
    analog = header.analog_per_frame
    data_bytes = len(data) - (data_start - 1) * 512
    per_frame = (4 * n_points + analog) * elem

    def fits_exactly(words: int) -> bool:  # the declared frames fill the data section (to its last block)
        return 0 <= data_bytes - declared * (4 * n_points + words) * elem < 512

    if declared and not fits_exactly(analog):  # the header's analog count disagrees with the file's size:
        used = _first_number(_param(params, "ANALOG", "USED"))  # take the parameters' count if it agrees
        arate = _first_number(_param(params, "ANALOG", "RATE"))
        if used is not None and arate and arate > 0:
            alt = int(used) * max(1, int(round(arate / rate)))
            if fits_exactly(alt):
                analog, per_frame = alt, (4 * n_points + alt) * elem
    avail = data_bytes // per_frame if per_frame else declared
    if avail < declared:
        raise FormatError(name, f"truncated C3D file: {declared} frames declared, the data section holds "
                                f"{avail} ({len(data)} bytes)")
    n_frames = declared
    xyz, resid = decode_points(data, header, n_points, n_frames, scale, data_start, analog)
    k = UNITS[units]
    pos = xyz * k
    if up == "y":  # (x, y, z) file -> (x, -z, y): +90 degrees about x, exact
        pos = pos[..., [0, 2, 1]] * np.array([1.0, -1.0, 1.0])
    frames = first + np.arange(n_frames, dtype=np.int64)
    markers = Markers(tuple(_labels(params, n_points, name)), pos, rate, frames, residuals=resid * k)
    screen = [_text_param(params, "POINT", k) for k in ("X_SCREEN", "Y_SCREEN")]
    info = {
        "format": "c3d",
        "units": units,
        "rate_hz": rate,
        "processor": header.processor_name,
        "byte_order": header.byte_order,
        "storage": "float" if scale < 0 else "int",
        "scale": scale,
        "first_frame": int(first),
        "frames": n_frames,
        "points": n_points,
        "analog_per_frame": analog,
        "screen_axes": None if not any(screen) else {"x": screen[0], "y": screen[1]},
    }
    return markers, info


def read_c3d(path: str | os.PathLike, *, up: str = "z") -> Markers:
    """Read the points of a C3D file whose vertical axis is ``up``: positions in metres, Z-up, NaN where a
    sample is invalid; `Markers.residuals` in metres (NaN where invalid)."""
    return read_c3d_info(path, up=up)[0]


# --------------------------------------------------------------------------------------------- writing


def residual_scale(residuals_units: np.ndarray, units: str) -> float:
    """|POINT:SCALE| for writing: residuals are stored as 8 bits times it, so it resolves 1e-5 m unless the
    largest residual needs a coarser step to fit in 255 of them."""
    base = _RESIDUAL_RESOLUTION_M / UNITS[units]
    finite = residuals_units[np.isfinite(residuals_units)]
    top = float(finite.max()) if finite.size else 0.0
    step = max(base, top / 255.0)
    s = float(np.float32(step))
    while s * 255.0 < top:  # float32 rounding must not push the largest out of range
        s = float(np.nextafter(np.float32(s), np.float32(np.inf)))
    return s


def _int_param(value) -> dict:
    from ezc3d import ezc3d as ez

    return {"type": ez.INT, "description": "", "is_locked": False, "value": np.asarray(value, np.int64)}


def _float_param(value) -> dict:
    from ezc3d import ezc3d as ez

    return {"type": ez.FLOAT, "description": "", "is_locked": False, "value": np.asarray(value, np.float64)}


def _char_param(values) -> dict:
    from ezc3d import ezc3d as ez

    return {"type": ez.CHAR, "description": "", "is_locked": False, "value": list(values)}


def _words(n: int) -> list[int]:
    lo, hi = n & 0xFFFF, (n >> 16) & 0xFFFF
    return [lo - 65536 if lo > 32767 else lo, hi - 65536 if hi > 32767 else hi]


def write_c3d(path: str | os.PathLike, markers: Markers, *, units: str = "mm", up: str = "z",
              overwrite: bool = True) -> Path:
    """Write ``markers`` (metres, Z-up) as a C3D file (Intel, float storage) in ``units`` with ``up``
    vertical, atomically. NaN samples are written invalid (residual -1); `Markers.residuals` (metres) are
    written where known, else 0. Frames must be consecutive (C3D stores a first frame and a rate)."""
    import ezc3d

    if units not in UNITS:
        raise ValueError(f"units must be one of {', '.join(UNITS)}, not {units!r}")
    if up not in ("y", "z"):
        raise ValueError(f"up axis must be 'y' or 'z', not {up!r}")
    f, m = markers.n_frames, markers.n_markers
    frames = markers.frames
    if f > 1 and not (np.diff(frames) == 1).all():
        raise ValueError("C3D stores consecutive frames from a first frame; these frame numbers are not "
                         "consecutive (resample or renumber first)")
    first = int(frames[0]) if f else 1
    if first < 0:
        raise ValueError(f"C3D frame numbers are 0 or more, not {first}")
    for n in markers.names:
        b = n.encode("utf-8")
        if len(b) > 255 or any(c < 32 for c in b) or n != n.strip():
            raise ValueError(f"marker name {n!r}: C3D labels are at most 255 bytes, without control "
                             "characters or surrounding spaces")
    pos = markers.positions
    if up == "y":  # (x, y, z) library -> (x, z, -y) in the file
        pos = pos[..., [0, 2, 1]] * np.array([1.0, 1.0, -1.0])
    vals = pos / UNITS[units]
    invalid = np.isnan(vals).any(axis=-1)
    finite = np.where(invalid[..., None], 0.0, vals)
    if not (np.isfinite(finite).all() and (np.abs(finite) < 3e38).all()):
        raise ValueError("marker coordinates must be NaN (missing) or finite numbers that fit a 32-bit float")
    res = (np.zeros((f, m)) if markers.residuals is None else
           np.where(np.isfinite(markers.residuals), markers.residuals, 0.0) / UNITS[units])
    if (res < 0).any():
        raise ValueError("residuals must be >= 0 (invalid samples are the NaN positions)")
    res = np.where(invalid, np.nan, res)
    scale = residual_scale(res, units)
    # The point block as the standard has it (float storage): x, y, z and a 4th float holding the 16-bit
    # word 'camera mask << 8 | residual / scale'; invalid samples: coordinates 0 and the word -1. A known
    # positive residual is at least 1 step (0 means modelled data: filled samples, or no residual known).
    steps = np.clip(np.round(np.where(invalid, 0.0, res) / scale), 0, 255)
    if markers.residuals is not None:
        known = np.isfinite(markers.residuals) & (markers.residuals > 0)
        steps = np.where(known, np.maximum(steps, 1), steps)
    if markers.filled is not None:
        steps = np.where(markers.filled, 0, steps)
    block = np.empty((f, m, 4), "<f4")
    block[..., :3] = finite
    block[..., 3] = np.where(invalid, -1.0, steps)
    path = check_output_path(path, overwrite=overwrite)
    c = ezc3d.c3d()
    p = c["parameters"]
    p["POINT"]["RATE"]["value"] = np.array([markers.rate])
    p["POINT"]["LABELS"]["value"] = list(markers.names)
    p["POINT"]["DESCRIPTIONS"] = _char_param([""] * m)
    p["POINT"]["UNITS"] = _char_param([units])
    p["POINT"]["SCALE"] = _float_param([-scale])
    p["POINT"]["X_SCREEN"] = _char_param(["+X"])
    p["POINT"]["Y_SCREEN"] = _char_param(["+Z" if up == "z" else "+Y"])
    if f > _MAX_HEADER_FRAME:
        p["POINT"]["LONG_FRAMES"] = _float_param([float(f)])
    p.create_group_if_needed("TRIAL")
    if f:  # an empty take has no frame range (header: first 1, last 0)
        p["TRIAL"]["ACTUAL_START_FIELD"] = _int_param(_words(first))
        p["TRIAL"]["ACTUAL_END_FIELD"] = _int_param(_words(first + f - 1))
    else:
        first = 1
    p["TRIAL"]["CAMERA_RATE"] = _float_param([markers.rate])
    c["header"]["points"]["first_frame"] = max(min(first, _MAX_HEADER_FRAME) - 1, 0)  # ezc3d counts from 0
    # ezc3d writes the header and parameters of a take without frames; the frame counts and the point
    # block (as the standard has it) are written below: quicker than handing ezc3d the frames.
    c["data"]["points"] = np.zeros((4, m, 0))
    if "rotations" in c["data"]:
        del c["data"]["rotations"]  # none; and ezc3d's check of their frame count divides by the frames
    # ezc3d writes into a private temporary folder (it wants a .c3d name; nothing named *.c3d may be left
    # in the target folder by a kill); the finished bytes then go through write_bytes_atomic (a hidden
    # '.NAME.XXXX.part' file in the target folder, fsynced, renamed into place).
    with tempfile.TemporaryDirectory(prefix="mocap-c3d-") as d:
        tmp = os.path.join(d, "header.c3d")
        c.write(tmp)
        with open(tmp, "rb") as fh:
            written = fh.read()
    header = parse_header(written, str(path))
    start = (header.data_start - 1) * 512
    _, _, where = _walk_parameters(written, header, str(path))
    if len(written) > start + 512 or "POINT:FRAMES" not in where or where["POINT:FRAMES"][0] != 2:
        raise MocapError(f"{path}: ezc3d wrote an unexpected layout ({len(written)} bytes, data at "
                         f"byte {start}, POINT:FRAMES at {where.get('POINT:FRAMES')})")
    head = bytearray(written[:start].ljust(start, b"\0"))
    at = where["POINT:FRAMES"][1]  # 16 bits, read unsigned past 32767; LONG_FRAMES past 65535
    head[at:at + 2] = np.array([min(f, _MAX_HEADER_FRAME)], "<u2").tobytes()
    # header words 4-5: first and last frame (16-bit; the TRIAL fields hold the rest)
    head[6:10] = np.array([min(first, _MAX_HEADER_FRAME), min(first + f - 1, _MAX_HEADER_FRAME)],
                          "<u2").tobytes()
    head[12:16] = np.array([-scale], "<f4").tobytes()  # the header's scale factor, as POINT:SCALE
    # The data section fills whole 512-byte blocks.
    data = b"".join((bytes(head), block.tobytes(), bytes(-block.nbytes % 512)))
    write_bytes_atomic(path, data, overwrite=overwrite)
    return path

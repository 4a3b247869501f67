"""2D detection files: CSV (``frame,camera,x,y[,label][,confidence]``) and the same columns as ``.npz``.

``frame`` is the 0-based frame index, ``camera`` the camera's name in the calibration, ``x,y`` raw
(distorted) pixels, OpenCV's convention (origin at the centre of the top-left pixel), ``label`` a marker
name (empty: unlabelled), ``confidence`` a number. Parsing is vectorised (numpy's C ``loadtxt``; names are
mapped to indices by hashing their bytes), so a million rows read in about a second; a bad file is then
re-scanned line by line only to name the offending line.
"""

from __future__ import annotations

import csv
import io
import math
import os
import re
import warnings
import zipfile
import zlib
from pathlib import Path

import numpy as np

from mocap.detections import Detections
from mocap.errors import FormatError
from mocap.io._numparse import quote_found
from mocap.io.atomic import write_bytes_atomic

__all__ = ["read_detections", "write_detections", "format_detections_csv"]

_REQUIRED = ("frame", "camera", "x", "y")
_OPTIONAL = ("label", "confidence")
_EXPECTED = "expected frame,camera,x,y[,label][,confidence]"
_DTYPES = {"frame": "i8", "x": "f8", "y": "f8", "confidence": "f8"}
_ZIP_DATE = (1980, 1, 1, 0, 0, 0)
_HASH_MUL = np.uint64(1000003)
_MAX_LINE = 1024
_INT64 = (-(2**63), 2**63 - 1)
_ZIP_MAGIC = (b"PK\x03\x04", b"PK\x05\x06")  # a member first; an empty archive
_DEFLATE_RATIO = 1100  # deflate cannot expand more than ~1032:1


# ---------------------------------------------------------------------------------------------- reading


def _unique_strings(col: np.ndarray):
    """(unique values sorted, inverse index) of a fixed-width string array, fast: hash its 8-byte words,
    unique the hashes, verify; falls back to ``np.unique`` on a hash collision."""
    n = col.shape[0]
    width = col.dtype.itemsize
    if n == 0:
        return col[:0], np.zeros(0, np.int64)
    words = -(-width // 8)
    buf = np.zeros((n, words * 8), np.uint8)
    buf[:, :width] = np.ascontiguousarray(col).view(np.uint8).reshape(n, width)
    w = buf.view(np.uint64)
    h = np.zeros(n, np.uint64)
    for k in range(words):  # a loop over 8-byte words of the name, not over rows
        h = (h * _HASH_MUL) ^ w[:, k]
    _, first, inv = np.unique(h, return_index=True, return_inverse=True)
    reps = col[first]
    if not np.array_equal(reps[inv], col):
        return np.unique(col, return_inverse=True)
    order = np.argsort(reps, kind="stable")
    rank = np.empty_like(order)
    rank[order] = np.arange(order.size)
    return reps[order], rank[inv.reshape(-1)]


def _data_line_numbers(text: bytes) -> np.ndarray:
    """1-based line numbers of the non-blank lines after the header (error path only)."""
    lines = text.split(b"\n")
    return np.array([i + 1 for i, ln in enumerate(lines) if i > 0 and ln.strip()], np.int64)


def _diagnose(path: str, text: bytes, columns: list[str], fallback: str) -> bool:
    """Find and raise the first bad line of a CSV that loadtxt refused (error path: a Python loop).
    Returns True (instead of raising) when the only problem is lines of nothing but spaces or tabs."""
    lines = text.decode("utf-8", "replace").split("\n")
    spaces = False
    for i, raw in enumerate(lines[1:], 2):
        line = raw.rstrip("\r")
        if not line:
            continue
        if not line.strip():
            spaces = True
            continue
        if "\r" in line:
            raise FormatError(path, "a carriage return (CR) inside the line, expected one line end (LF or "
                              "CRLF) per row", i)
        try:
            fields = next(csv.reader([line]))
        except csv.Error as e:
            raise FormatError(path, f"cannot split the fields ({e})", i) from None
        if len(fields) != len(columns):
            raise FormatError(path, f"expected {len(columns)} fields ({','.join(columns)}), "
                              f"found {len(fields)}", i)
        for name, value in zip(columns, fields, strict=True):
            v = value.strip()
            if not v and name in _DTYPES:
                what = "a whole number" if name == "frame" else "a number"
                raise FormatError(path, f"{name}: expected {what}, found '' (an empty field)", i)
            if name == "frame":
                try:
                    f = int(v)
                except ValueError:
                    raise FormatError(path, f"frame: expected a whole number, found {quote_found(value)}",
                                      i) from None
                if not _INT64[0] <= f <= _INT64[1]:
                    raise FormatError(path, f"frame: {quote_found(v)} is beyond the 64-bit integer range", i)
            elif name in _DTYPES:
                try:
                    float(v)
                except ValueError:
                    raise FormatError(path, f"{name}: expected a number, found {quote_found(value)}",
                                      i) from None
    if spaces:
        return True
    raise FormatError(path, f"cannot parse: {quote_found(_without_row(fallback), 200)}")


def _without_row(message: str) -> str:
    """numpy's loadtxt message without its 0-based data-row position (not the file's line number)."""
    return re.sub(r",? at row \d+, column \d+\.?", "", message)


def _drop_space_lines(data: bytes) -> bytes:
    """``data`` without the lines that hold only spaces or tabs (blank lines, as the format allows)."""
    return b"\n".join(ln for ln in data.split(b"\n") if ln.strip() or not ln)


def _check(path, text, ok: np.ndarray, message: str):
    """Raise naming the line of the first row where ``ok`` is False (``text`` None: no line numbers)."""
    bad = np.flatnonzero(~ok)
    if bad.size:
        raise FormatError(path, message, None if text is None else int(_data_line_numbers(text)[bad[0]]))


def _latin1_to_utf8(s: str) -> str:
    return s.encode("latin-1").decode("utf-8")


def _names_to_index(path, text, col, given, what: str, allow_empty: bool, decode=_latin1_to_utf8):
    """Map a string column to indices into ``given`` names (or into its sorted unique names); -1 for empty
    where allowed. CSV columns are read as latin-1 (one character per byte) and ``decode``d to UTF-8 only
    for the few unique names."""
    col = np.strings.strip(col)
    uniq, inv = _unique_strings(col)
    try:
        names = [decode(u) for u in uniq.tolist()]
    except UnicodeDecodeError:
        raise FormatError(path, f"{what} names are not UTF-8") from None
    empty = [i for i, n in enumerate(names) if n == ""]
    if empty and not allow_empty:
        _check(path, text, inv != empty[0], f"{what}: empty name")
    if given is None:
        out_names = tuple(n for n in names if n != "")
        lookup = {n: i for i, n in enumerate(out_names)}
    else:
        out_names = tuple(str(n) for n in given)
        lookup = {n: i for i, n in enumerate(out_names)}
        for i, n in enumerate(names):
            if n != "" and n not in lookup:
                expected = ", ".join(out_names[:8]) + (" ..." if len(out_names) > 8 else "")
                _check(path, text, inv != i, f"{what}: unknown name {n!r} (expected one of {expected})")
    table = np.array([lookup.get(n, -1) for n in names], np.int64)  # per unique name, not per row
    return table[inv], out_names


def _read_csv(path: str, data: bytes, camera_names, label_names) -> Detections:
    if data.startswith(b"\xef\xbb\xbf"):
        data = data[3:]
    end = data.find(b"\n")
    raw_header = (data if end < 0 else data[:end]).strip()
    header = raw_header.decode("utf-8", "replace")
    columns = [c.strip().lower() for c in header.split(",")]
    for c in _REQUIRED:
        if c not in columns:
            raise FormatError(path, f"header {quote_found(raw_header)}: missing column {c!r} ({_EXPECTED})",
                              1)
    for c in columns:
        if c not in _REQUIRED + _OPTIONAL or columns.count(c) > 1:
            what = "repeated" if columns.count(c) > 1 else "unknown"
            raise FormatError(path, f"header: {what} column {quote_found(c)} ({_EXPECTED})", 1)
    u = np.frombuffer(data, np.uint8)
    lengths = np.diff(np.concatenate([[-1], np.flatnonzero(u == 10), [u.size]])) - 1
    longest = int(lengths.argmax())
    if lengths[longest] > _MAX_LINE:  # also bounds the fixed-width name columns
        raise FormatError(path, f"line of {lengths[longest]} characters (at most {_MAX_LINE} expected)",
                          longest + 1)
    width = int(lengths.max()) + 1
    dtype = [(c, _DTYPES.get(c, f"U{width}")) for c in columns]
    arr = None
    for attempt in range(2):
        try:
            with warnings.catch_warnings():
                warnings.filterwarnings("ignore", "loadtxt: input contained no data", UserWarning)
                arr = np.loadtxt(io.BytesIO(data if attempt == 0 else _drop_space_lines(data)), delimiter=",",
                                 skiprows=1, dtype=dtype, quotechar='"', comments=None, encoding="latin-1",
                                 ndmin=1)
            break
        except ValueError as e:
            if attempt or not _diagnose(path, data, columns, str(e)):
                raise FormatError(path, f"cannot parse: {quote_found(_without_row(str(e)), 200)}") from None
    _check(path, data, arr["frame"] >= 0, "frame: expected a whole number >= 0")
    for c in ("x", "y", "confidence"):
        if c in columns:
            _check(path, data, np.isfinite(arr[c]), f"{c}: expected a finite number")
    camera, cam_names = _names_to_index(path, data, arr["camera"], camera_names, "camera", False)
    if "label" in columns:
        label, lab_names = _names_to_index(path, data, arr["label"], label_names, "label", True)
    else:
        label, lab_names = None, () if label_names is None else tuple(label_names)
    xy = np.column_stack([arr["x"], arr["y"]])
    conf = arr["confidence"] if "confidence" in columns else None
    return Detections(arr["frame"], camera, xy, cam_names, label, lab_names, conf)


def _npz_member(path: str, zf: zipfile.ZipFile, info: zipfile.ZipInfo) -> np.ndarray:
    """One ``.npy`` member, its header checked before anything is allocated: no object (pickled) arrays,
    and the data it declares (shape x itemsize) must fit in the member's uncompressed size (and in what
    its compressed size can expand to)."""
    key = info.filename[:-4]
    with zf.open(info) as f:
        version = np.lib.format.read_magic(f)
        if version == (1, 0):
            shape, fortran, dtype = np.lib.format.read_array_header_1_0(f)
        elif version in ((2, 0), (3, 0)):
            shape, fortran, dtype = np.lib.format.read_array_header_2_0(f)
        else:
            raise FormatError(path, f"array {key!r}: .npy format version {version} not supported")
        if dtype.hasobject:
            raise FormatError(path, f"array {key!r}: an object (pickled) array, expected numbers or names")
        need = math.prod(shape) * dtype.itemsize
        bound = info.file_size
        if info.compress_type == zipfile.ZIP_STORED:
            bound = min(bound, info.compress_size)
        elif info.compress_type == zipfile.ZIP_DEFLATED:
            bound = min(bound, _DEFLATE_RATIO * info.compress_size + 1024)
        if need > bound:
            raise FormatError(path, f"array {key!r}: the header declares shape {shape} of {dtype} ({need} "
                              f"bytes), the member holds at most {bound} bytes")
        if info.compress_type in (zipfile.ZIP_STORED, zipfile.ZIP_DEFLATED):
            arr = np.empty(math.prod(shape), dtype)  # bounded by the compressed size above
            got = f.readinto(memoryview(arr.view(np.uint8))) if need else 0
        else:  # bzip2 / lzma: no useful ratio bound, so read what the stream really holds first
            raw = f.read(need)
            got = len(raw)
            arr = np.frombuffer(bytearray(raw), dtype, count=math.prod(shape)) if got >= need else None
        if got < need:
            raise FormatError(path, f"array {key!r}: truncated ({got} of {need} bytes)")
        return arr.reshape(shape[::-1]).transpose() if fortran else arr.reshape(shape)


def _npz_arrays(path: str, data: bytes) -> dict[str, np.ndarray]:
    if not data.startswith(_ZIP_MAGIC):
        what = "an empty file" if not data else f"starts with {quote_found(data[:8])}"
        raise FormatError(path, f"not an .npz (zip) file: {what}, expected the zip signature 'PK\\x03\\x04'")
    try:
        with zipfile.ZipFile(io.BytesIO(data)) as zf:
            return {info.filename[:-4]: _npz_member(path, zf, info) for info in zf.infolist()
                    if info.filename.endswith(".npy")}
    except FormatError:
        raise
    except (OSError, ValueError, EOFError, NotImplementedError, RuntimeError, zipfile.BadZipFile, zlib.error,
            KeyError, OverflowError, MemoryError) as e:
        raise FormatError(path, f"not a readable .npz: {quote_found(str(e), 200)}") from None


def _read_npz(path: str, data: bytes, camera_names, label_names) -> Detections:
    d = _npz_arrays(path, data)
    for k in _REQUIRED:
        if k not in d:
            raise FormatError(path, f"missing array {k!r} ({_EXPECTED})")
    n = d["frame"].shape[0] if d["frame"].ndim == 1 else -1
    for k in ("frame", "camera", "x", "y", "label", "confidence"):
        if k in d and (d[k].ndim != 1 or d[k].shape[0] != n):
            raise FormatError(path, f"array {k!r}: expected shape ({max(n, 0)},), found {d[k].shape}")

    def names(key, given, what, allow_empty):
        col = d[key]
        if col.dtype.kind in "US":
            decode = str if col.dtype.kind == "U" else (lambda b: b.decode("utf-8"))
            return _names_to_index(path, None, col, given, what, allow_empty, decode)
        if col.dtype.kind not in "iu":
            raise FormatError(path, f"array {key!r}: expected names or integer indices, found {col.dtype}")
        table = d.get(f"{key}_names")
        if table is None:
            raise FormatError(path, f"array {key!r} holds indices but there is no {key}_names array")
        table = tuple(str(s) for s in table.tolist())
        idx = col.astype(np.int64)
        lo = -1 if allow_empty else 0
        if idx.size and (idx.min() < lo or idx.max() >= len(table)):
            raise FormatError(path, f"array {key!r}: index out of range for {len(table)} {key}_names")
        if given is not None:
            given = tuple(str(s) for s in given)
            missing = [t for t in table if t not in given]
            if missing:
                raise FormatError(path, f"{what}: unknown name {missing[0]!r}")
            remap = np.array([given.index(t) for t in table] + [-1], np.int64)
            return remap[idx], given
        return idx, table

    camera, cam_names = names("camera", camera_names, "camera", False)
    if "label" in d:
        label, lab_names = names("label", label_names, "label", True)
    else:
        label, lab_names = None, () if label_names is None else tuple(label_names)
    frame = d["frame"]
    if frame.dtype.kind not in "iu":
        raise FormatError(path, f"array 'frame': expected integers, found {frame.dtype}")
    if frame.dtype.kind == "u" and frame.size and frame.max() > _INT64[1]:
        raise FormatError(path, "array 'frame': a frame index beyond the 64-bit integer range")
    for k in ("x", "y", "confidence"):
        if k in d and d[k].dtype.kind not in "iuf":
            raise FormatError(path, f"array {k!r}: expected real numbers, found {d[k].dtype}")
    xy = np.column_stack([d["x"], d["y"]]).astype(np.float64)
    conf = d["confidence"].astype(np.float64) if "confidence" in d else None
    if frame.size and frame.min() < 0:
        raise FormatError(path, "array 'frame': negative frame index")
    if not np.all(np.isfinite(xy)) or (conf is not None and not np.all(np.isfinite(conf))):
        raise FormatError(path, "non-finite x, y or confidence")
    return Detections(frame.astype(np.int64), camera, xy, cam_names, label, lab_names, conf)


def read_detections(path: str | os.PathLike, camera_names=None, label_names=None) -> Detections:
    """Read a detections CSV or ``.npz``. ``camera_names`` (e.g. ``rig.names``) fixes the camera order (a
    camera not in it is an error naming its first line); otherwise the file's names sorted. Likewise
    ``label_names``. Raises `FormatError` naming the line."""
    path = str(path)
    try:
        data = Path(path).read_bytes()
    except OSError as e:
        raise FormatError(path, f"cannot read: {e.strerror or e}") from None
    if path.lower().endswith(".npz") or data.startswith(b"PK\x03\x04"):
        return _read_npz(path, data, camera_names, label_names)
    return _read_csv(path, data, camera_names, label_names)


# ---------------------------------------------------------------------------------------------- writing


def _csv_name(name: str) -> str:
    if "\n" in name or "\r" in name:
        raise ValueError(f"name {name!r} contains a line break")
    if any(ch in name for ch in ',"') or name != name.strip():
        return '"' + name.replace('"', '""') + '"'
    return name


def format_detections_csv(det: Detections) -> bytes:
    """CSV bytes of ``det``: header ``frame,camera,x,y`` (+ ``label`` if any detection is labelled, +
    ``confidence`` if present), one row per detection, floats as Python's repr (exact round trip), ``\\n``."""
    cols = ["frame", "camera", "x", "y"]
    values = [det.frame.tolist(), np.array([_csv_name(n) for n in det.camera_names] + [""],
                                           dtype=object)[det.camera].tolist(),
              det.xy[:, 0].tolist(), det.xy[:, 1].tolist()]
    fmt = ["{}", "{}", "{!r}", "{!r}"]
    if det.labelled:
        names = np.array([_csv_name(n) for n in det.label_names] + [""], dtype=object)  # -1 -> ""
        cols.append("label")
        values.append(names[det.label].tolist())
        fmt.append("{}")
    if det.confidence is not None:
        cols.append("confidence")
        values.append(det.confidence.tolist())
        fmt.append("{!r}")
    row = ",".join(fmt) + "\n"
    body = "".join(map(row.format, *values))
    return (",".join(cols) + "\n" + body).encode("utf-8")


def _npz_bytes(arrays: dict[str, np.ndarray]) -> bytes:
    """A deterministic .npz (fixed timestamps, sorted members, deflate)."""
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w", compression=zipfile.ZIP_DEFLATED) as zf:
        for name in sorted(arrays):
            info = zipfile.ZipInfo(f"{name}.npy", date_time=_ZIP_DATE)
            info.compress_type = zipfile.ZIP_DEFLATED
            member = io.BytesIO()
            np.lib.format.write_array(member, np.ascontiguousarray(arrays[name]), allow_pickle=False)
            zf.writestr(info, member.getvalue())
    return buf.getvalue()


def write_detections(path: str | os.PathLike, det: Detections, overwrite: bool = True) -> Path:
    """Write ``det`` as CSV, or as ``.npz`` when the name ends in .npz (arrays frame, camera (indices),
    camera_names, x, y, label and label_names when labelled, confidence when present); atomic,
    deterministic bytes."""
    if str(path).lower().endswith(".npz"):
        arrays = {"frame": det.frame, "camera": det.camera, "x": det.xy[:, 0], "y": det.xy[:, 1],
                  "camera_names": np.array(det.camera_names, dtype=str)}
        if det.labelled:
            arrays["label"] = det.label
            arrays["label_names"] = np.array(det.label_names, dtype=str)
        if det.confidence is not None:
            arrays["confidence"] = det.confidence
        data = _npz_bytes(arrays)
    else:
        data = format_detections_csv(det)
    return write_bytes_atomic(path, data, overwrite=overwrite)


"""TRC marker trajectories (OpenSim / SIMM "PathFileType 4"), read and written as OpenSim does.

Layout (tab-separated; line numbers as in errors):

    1  PathFileType  4  (X/Y/Z)  walk.trc
    2  DataRate  CameraRate  NumFrames  NumMarkers  Units  OrigDataRate  OrigDataStartFrame  OrigNumFrames
    3  120  120  1201  39  mm  120  1  1201
    4  Frame#  Time  LFHD  <tab><tab>  RFHD ...          (one name, then two empty cells, per marker)
    5  <tab><tab>  X1  Y1  Z1  X2  Y2  Z2 ...
    6  (empty line)
    7  1  0.00000000  12.34567  ...                    (one row per frame; empty cells = missing)

Files are Y-up by default (OpenSim's convention): inside the library positions are metres, Z-up, and the
conversion is the BVH one (Y-up to Z-up is +90 degrees about x). ``up="z"`` reads or writes the axes as is.

Reader leniency (real-world files): CR, LF or CRLF line ends, a UTF-8 byte order mark, header keys and
values separated by any whitespace, the keys in any order (DataRate, NumFrames, NumMarkers and Units are
required), with or without the empty 6th line, blank lines anywhere in the data, rows with or without the
trailing tab, short rows (missing trailing cells are missing samples), ``nan`` cells (as OpenSim writes
missing values), units m / cm / mm (any case). A marker with any empty coordinate is missing in that frame.
Errors name the line (and column): a NumFrames that does not match the rows, a non-numeric cell, more cells
than 2 + 3 x NumMarkers, marker names that do not match NumMarkers, a missing Frame# or Time.
The numeric block is parsed with numpy (no Python loop over cells).
"""

from __future__ import annotations

import math
import os
import re
from pathlib import Path

import numpy as np

from mocap.errors import FormatError, MocapError
from mocap.io._numformat import format_fixed_rows
from mocap.io._numparse import NumberSyntaxError, parse_floats, quote_found
from mocap.io.atomic import write_bytes_atomic
from mocap.markerset import Markers

__all__ = ["UNITS", "read_trc", "parse_trc", "write_trc", "format_trc", "default_decimals"]

UNITS = {"m": 1.0, "cm": 0.01, "mm": 0.001}
_REQUIRED = ("DataRate", "NumFrames", "NumMarkers", "Units")
_KEYS = ("DataRate", "CameraRate", "NumFrames", "NumMarkers", "Units", "OrigDataRate", "OrigDataStartFrame",
         "OrigNumFrames")
_NAN_CELL = re.compile(rb"(?i)(?<![^\t\n])[ ]*[-+]?nan(?:\([a-z0-9_]*\))?[ ]*(?![^\t\n])")
_TIME_DECIMALS = 8
_RESOLUTION_M = 1e-8  # default written resolution: 10 nm
_MAX_ABS = 1e13  # file units; keeps the missing-value placeholder below unambiguous
_MISSING = -99999999999999.0  # formats with 14 integer digits: no real value's text contains it


def default_decimals(units: str) -> int:
    """Decimals that resolve 1e-8 m in ``units``: 5 for mm, 6 for cm, 8 for m."""
    return max(0, math.ceil(-math.log10(_RESOLUTION_M / UNITS[units]) - 1e-9))


# ----------------------------------------------------------------------------------------------- reading


def read_trc(path: str | os.PathLike, *, up: str = "y") -> Markers:
    """Read a TRC file whose vertical axis is ``up``; positions come back in metres, Z-up, NaN = missing."""
    path = Path(path)
    try:
        data = path.read_bytes()
    except OSError as e:
        raise MocapError(f"{path}: cannot read ({e.strerror or e})") from None
    return parse_trc(data, name=str(path), up=up)


def _header_line(raw: bytes, name: str, line: int) -> str:
    try:
        return raw.decode("utf-8")
    except UnicodeDecodeError:
        raise FormatError(name, "bytes that are not UTF-8 text", line=line) from None


def parse_trc(data: bytes | str, *, name: str = "<trc>", up: str = "y") -> Markers:
    """Parse TRC text (see `read_trc`)."""
    if up not in ("y", "z"):
        raise ValueError(f"up axis must be 'y' or 'z', not {up!r}")
    if isinstance(data, str):
        data = data.encode("utf-8")
    if data.startswith(b"\xef\xbb\xbf"):
        data = data[3:]
    data = data.replace(b"\r\n", b"\n").replace(b"\r", b"\n")
    if not data.strip():
        raise FormatError(name, "empty file, expected a TRC file starting with PathFileType")
    parts = data.split(b"\n", 5)
    if len(parts) < 5:
        raise FormatError(name, f"truncated header: a TRC file has 5 header lines, found {len(parts)}",
                          line=len(parts))
    head = [_header_line(parts[i], name, i + 1) for i in range(5)]
    if not head[0].split() or head[0].split()[0] != "PathFileType":
        raise FormatError(name, f"expected 'PathFileType' at the start, found {quote_found(head[0])}", line=1)
    keys, values = head[1].split(), head[2].split()
    for k in _REQUIRED:
        if k not in keys:
            raise FormatError(name, f"header key {k!r} missing (expected {' '.join(_KEYS)})", line=2)
    if len(values) != len(keys):
        raise FormatError(name, f"{len(keys)} header keys on line 2 but {len(values)} values", line=3)
    meta = dict(zip(keys, values, strict=True))
    rate = _header_number(meta["DataRate"], "DataRate", name, float)
    if not (math.isfinite(rate) and rate > 0):
        raise FormatError(name, "DataRate must be a positive number of Hz, found "
                                f"{quote_found(meta['DataRate'])}",
                          line=3)
    n_frames = _header_number(meta["NumFrames"], "NumFrames", name, int)
    n_markers = _header_number(meta["NumMarkers"], "NumMarkers", name, int)
    units = meta["Units"].lower()
    if units not in UNITS:
        raise FormatError(name, f"Units must be one of {', '.join(UNITS)}, found "
                                f"{quote_found(meta['Units'])}", line=3)
    labels = [c.strip() for c in head[3].split("\t") if c.strip()]
    if labels[:2] != ["Frame#", "Time"]:
        raise FormatError(name, "expected 'Frame#' and 'Time' column labels, found "
                                f"{quote_found(' '.join(labels[:2]))}",
                          line=4)
    names = labels[2:]
    if len(names) != n_markers:
        raise FormatError(name, f"NumMarkers is {n_markers} but line 4 names {len(names)} markers", line=4)
    if len(set(names)) != len(names):
        dup = next(n for n in names if names.count(n) > 1)
        raise FormatError(name, f"marker {quote_found(dup)} is named twice", line=4)
    if len(head[4].split()) != 3 * n_markers:
        raise FormatError(name, f"expected {3 * n_markers} coordinate labels (X1 Y1 Z1 ...), "
                                f"found {len(head[4].split())}", line=5)
    body = parts[5] if len(parts) > 5 else b""
    grid, rows_line = _parse_rows(body, 2 + 3 * n_markers, first_line=6, name=name)
    if grid.shape[0] != n_frames:
        raise FormatError(name, f"NumFrames is {n_frames} but the file has {grid.shape[0]} rows of data "
                                f"(last at line {int(rows_line[-1]) if rows_line.size else 5})", line=3)
    for col, label in ((0, "Frame#"), (1, "Time")):
        miss = np.flatnonzero(np.isnan(grid[:, col]))
        if miss.size:
            raise FormatError(name, f"column {col + 1} ({label}) is empty", line=int(rows_line[miss[0]]))
    frames = grid[:, 0]
    bad = np.flatnonzero((frames != np.round(frames)) | ~(np.abs(frames) <= 2.0**53))
    if bad.size:
        raise FormatError(name, "column 1 (Frame#): expected a whole number (|n| <= 2^53), found "
                                f"{float(frames[bad[0]]):.10g}",
                          line=int(rows_line[bad[0]]))
    pos = grid[:, 2:].reshape(grid.shape[0], n_markers, 3) * UNITS[units]
    pos[np.isnan(pos).any(axis=-1)] = np.nan
    if up == "y":  # (x, y, z) file -> (x, -z, y): +90 degrees about x, exact (a signed permutation)
        pos = pos[..., [0, 2, 1]] * np.array([1.0, -1.0, 1.0])
    return Markers(tuple(names), pos, rate, frames.astype(np.int64), grid[:, 1].copy())


def _header_number(text: str, key: str, name: str, kind):
    try:
        v = float(text)
        if kind is int:
            if v != int(v) or v < 0:
                raise ValueError
            return int(v)
        return v
    except (ValueError, OverflowError):
        what = "a whole number >= 0" if kind is int else "a number"
        raise FormatError(name, f"{key} must be {what}, found {quote_found(text)}", line=3) from None


def _parse_rows(body: bytes, ncol: int, first_line: int, name: str):
    """(R, ncol) values (NaN = empty cell) of the non-blank lines of ``body``, and each row's line number."""
    if _NAN_CELL.search(body):
        body = _NAN_CELL.sub(b"", body)
    u = np.frombuffer(body, np.uint8)
    n = u.size
    nl = np.flatnonzero(u == 10)
    line_starts = np.concatenate(([0], nl + 1))
    line_ends = np.concatenate((nl, [n]))
    nonws = u > 32
    cnw = np.concatenate(([0], np.cumsum(nonws)))
    keep = (cnw[line_ends] - cnw[line_starts]) > 0
    kept = np.flatnonzero(keep)
    rows_line = first_line + kept
    n_rows = kept.size
    if n_rows == 0:
        return np.zeros((0, ncol)), rows_line
    row_of_line = np.cumsum(keep) - 1
    tabs = np.flatnonzero(u == 9)
    tab_line = np.searchsorted(line_starts, tabs, side="right") - 1
    tabs = tabs[keep[tab_line]]
    tab_line = tab_line[keep[tab_line]]
    # Cells: each kept line starts one, each tab starts the next; positions are distinct and sorted.
    cell_start = np.concatenate((line_starts[kept], tabs + 1))
    cell_row = np.concatenate((row_of_line[kept], row_of_line[tab_line]))
    order = np.argsort(cell_start, kind="stable")
    cell_start, cell_row = cell_start[order], cell_row[order]
    first_cell = np.searchsorted(cell_row, np.arange(n_rows))
    cell_col = np.arange(cell_start.size) - first_cell[cell_row]
    tok = np.flatnonzero(nonws & ~np.concatenate(([False], nonws[:-1])))
    tok_cell = np.searchsorted(cell_start, tok, side="right") - 1

    def where(cell: int) -> tuple[int, str]:
        r, c = int(cell_row[cell]), int(cell_col[cell])
        return int(rows_line[r]), f"column {c + 1}" + (_column_label(c) if c < ncol else "")

    counts = np.bincount(tok_cell, minlength=cell_start.size)
    if (counts > 1).any():
        cell = int(np.argmax(counts > 1))
        line, col = where(cell)
        end = line_ends[kept[cell_row[cell]]]
        nxt = cell_start[cell + 1] - 1 if cell + 1 < cell_start.size else end
        text = body[cell_start[cell]:min(nxt, end)].strip()
        raise FormatError(name, f"{col}: expected a number, found {quote_found(text)}", line=line)
    try:
        values = parse_floats(body)
    except NumberSyntaxError as e:
        cell = int(tok_cell[np.searchsorted(tok, e.offset, side="right") - 1])
        line, col = where(cell)
        raise FormatError(name, f"{col}: expected a number, found {quote_found(e.token)}",
                          line=line) from None
    cols = cell_col[tok_cell]
    extra = np.flatnonzero(cols >= ncol)
    if extra.size:
        line, col = where(int(tok_cell[extra[0]]))
        raise FormatError(name, f"{col}: more values than the {ncol} columns of the header "
                                f"(Frame#, Time and 3 per marker)", line=line)
    bad = np.flatnonzero(~np.isfinite(values))
    if bad.size:
        line, col = where(int(tok_cell[bad[0]]))
        raise FormatError(name, f"{col}: number out of range (not finite)", line=line)
    grid = np.full((n_rows, ncol), np.nan)
    grid[cell_row[tok_cell], cols] = values
    return grid, rows_line


def _column_label(c: int) -> str:
    if c == 0:
        return " (Frame#)"
    if c == 1:
        return " (Time)"
    return f" ({'XYZ'[(c - 2) % 3]}{(c - 2) // 3 + 1})"


# ----------------------------------------------------------------------------------------------- writing


def _rate_text(rate: float) -> str:
    s = repr(float(rate))
    return s[:-2] if s.endswith(".0") else s


def _join_rows(parts: list[bytes], terminators: list[int], n_rows: int) -> bytes:
    """Row r of the result is row r of each part in turn; a part's rows end with its terminator byte."""
    arrays = [np.frombuffer(p, np.uint8) for p in parts]
    lengths = []
    for a, t in zip(arrays, terminators, strict=True):
        ends = np.flatnonzero(a == t) + 1
        lengths.append(np.diff(np.concatenate(([0], ends))))
    total = np.sum(lengths, axis=0)
    row_start = np.concatenate(([0], np.cumsum(total)[:-1]))
    out = np.empty(int(total.sum()), np.uint8)
    before = np.zeros(n_rows, np.int64)
    for a, length in zip(arrays, lengths, strict=True):
        src_start = np.concatenate(([0], np.cumsum(length)[:-1]))
        shift = np.repeat(row_start + before - src_start, length)
        out[np.arange(a.size) + shift] = a
        before += length
    return out.tobytes()


def format_trc(markers: Markers, *, units: str = "mm", up: str = "y", decimals: int | None = None,
               filename: str = "markers.trc") -> bytes:
    """TRC text of ``markers`` (positions metres, Z-up) in ``units`` with ``up`` vertical.

    Coordinates have ``decimals`` decimals (default `default_decimals`: 1e-8 m), times 8; missing
    samples (NaN) are empty cells. ``filename`` goes on line 1, as OpenSim writes it. Deterministic."""
    if units not in UNITS:
        raise ValueError(f"units must be one of {', '.join(UNITS)}, not {units!r}")
    if up not in ("y", "z"):
        raise ValueError(f"up axis must be 'y' or 'z', not {up!r}")
    decimals = default_decimals(units) if decimals is None else int(decimals)
    for n in markers.names:
        if any(c in n for c in "\t\r\n") or n != n.strip():
            raise ValueError(f"marker name {n!r}: no tabs, line breaks or surrounding spaces in a TRC file")
    if any(c in filename for c in "\t\r\n"):
        raise ValueError(f"file name {filename!r} contains a tab or line break")
    f, m = markers.n_frames, markers.n_markers
    pos = markers.positions
    if up == "y":  # (x, y, z) library -> (x, z, -y) in the file
        pos = pos[..., [0, 2, 1]] * np.array([1.0, 1.0, -1.0])
    vals = pos.reshape(f, 3 * m) / UNITS[units]
    missing = np.repeat(np.isnan(vals).reshape(f, m, 3).any(axis=-1), 3, axis=1)
    if not (np.abs(np.where(missing, 0.0, vals)) < _MAX_ABS).all():
        raise ValueError(f"marker coordinates must be NaN (missing) or finite, |x| < {_MAX_ABS:g} {units}")
    vals = np.where(missing, _MISSING, vals)
    rate = _rate_text(markers.rate)
    first = int(markers.frames[0]) if f else 1
    head = [
        f"PathFileType\t4\t(X/Y/Z)\t{filename}",
        "\t".join(_KEYS),
        "\t".join([rate, rate, str(f), str(m), units, rate, str(first), str(f)]),
        "Frame#\tTime\t" + "".join(f"{n}\t\t\t" for n in markers.names),
        "\t\t" + "".join(f"X{i}\tY{i}\tZ{i}\t" for i in range(1, m + 1)),
        "",
        "",
    ]
    text = "\n".join(head).encode("utf-8")
    if f == 0:
        return text
    frames = format_fixed_rows(markers.frames.astype(np.float64)[:, None], 0, newline=b"\t")
    times = format_fixed_rows(markers.times[:, None], _TIME_DECIMALS, newline=b"\t")
    if m:
        coords = format_fixed_rows(vals, decimals, sep=b"\t", newline=b"\t\n")
        placeholder = format_fixed_rows(np.array([[_MISSING]]), decimals, newline=b"").strip()
        coords = coords.replace(placeholder, b"")
    else:
        coords = b"\n" * f
    return text + _join_rows([frames, times, coords], [9, 9, 10], f)


def write_trc(path: str | os.PathLike, markers: Markers, *, units: str = "mm", up: str = "y",
              decimals: int | None = None, overwrite: bool = True) -> Path:
    """Write ``markers`` as a TRC file atomically (see `format_trc`); line 1 names the file."""
    data = format_trc(markers, units=units, up=up, decimals=decimals, filename=Path(path).name)
    return write_bytes_atomic(path, data, overwrite=overwrite)

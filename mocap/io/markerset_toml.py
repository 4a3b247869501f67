"""Marker set files (TOML): read with tomllib, written by hand (deterministic text, atomic).

    name = "Plug-in Gait full body"
    units = "mm"                  # of the offsets: "m", "cm", "mm" or "in"
    up = "z"                      # optional: axes of the offsets, "z" (library frame, default) or "y"

    [[markers]]
    name = "LASI"
    joint = "Hips"                # the skeleton joint whose segment carries the marker
    offset = [125, -70, 25]       # in that joint's local frame (see mocap.markerset)
    weight = 1.0                  # optional, default 1

Offsets are along the joint's local axes of the skeleton as the library holds it (metres inside, Z-up:
what ``read_bvh`` returns); ``up = "y"`` says they are along the axes of a Y-up file instead (converted
as BVH is: +90 degrees about x). Malformed files raise FormatError naming the marker and field (and the
line where it can be found); unknown keys are errors (a typo must not silently drop a weight).
"""

from __future__ import annotations

import math
import os
import re
import tomllib
from pathlib import Path

import numpy as np

from mocap.errors import FormatError, MocapError
from mocap.io._numformat import format_fixed
from mocap.io._numparse import quote_found
from mocap.io.atomic import write_bytes_atomic
from mocap.markerset import MarkerSet
from mocap.motion import _Y_TO_Z

__all__ = ["UNITS", "read_markerset", "parse_markerset", "write_markerset", "format_markerset"]

UNITS = {"m": 1.0, "cm": 0.01, "mm": 0.001, "in": 0.0254}
_TOP_KEYS = ("name", "units", "up", "markers")
_MARKER_KEYS = ("name", "joint", "offset", "weight")
_HEADER_RE = re.compile(r"^[ \t]*\[\[[ \t]*markers[ \t]*\]\][ \t]*(?:#.*)?$")
_TOML_LINE_RE = re.compile(r"at line (\d+)")


def read_markerset(path: str | os.PathLike) -> MarkerSet:
    """Read a marker set TOML file (see module doc); offsets are returned in metres, library frame."""
    path = Path(path)
    try:
        data = path.read_bytes()
    except OSError as e:
        raise MocapError(f"{path}: cannot read ({e.strerror or e})") from None
    return parse_markerset(data, name=str(path))


def _show(v) -> str:
    """A found value for a message: strings quoted with escapes, anything else its repr; both cut short."""
    if isinstance(v, str):
        return quote_found(v)
    r = repr(v)
    return r if len(r) <= 60 else r[:60] + "..."


def _is_number(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool)


def parse_markerset(data: bytes | str, *, name: str = "<markerset>") -> MarkerSet:
    """Parse marker set TOML text (see `read_markerset`)."""
    if isinstance(data, bytes):
        if data.startswith(b"\xef\xbb\xbf"):
            data = data[3:]
        try:
            text = data.decode("utf-8")
        except UnicodeDecodeError as e:
            raise FormatError(name, "bytes that are not UTF-8 text",
                              line=data[: e.start].count(b"\n") + 1) from None
    else:
        text = data
    try:
        doc = tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        m = _TOML_LINE_RE.search(str(e))
        msg = re.sub(r"\s*\(at line \d+, column \d+\)", "", str(e)) or "invalid TOML"
        raise FormatError(name, f"not valid TOML: {msg}", line=int(m.group(1)) if m else None) from None
    starts = [i + 1 for i, ln in enumerate(text.splitlines()) if _HEADER_RE.match(ln)]
    lines = text.splitlines()

    def line_of(k: int | None, key: str | None) -> int | None:
        """Line of marker k's table (or of its ``key`` inside it); of a top-level key when k is None."""
        if k is None:
            lo, hi = 0, (starts[0] - 1 if starts else len(lines))
        elif k < len(starts):
            lo, hi = starts[k] - 1, (starts[k + 1] - 1 if k + 1 < len(starts) else len(lines))
        else:
            return None
        if key is not None:
            pat = re.compile(rf"^[ \t]*(?:{re.escape(key)}|\"{re.escape(key)}\")[ \t]*=")
            for i in range(lo, hi):
                if pat.match(lines[i]):
                    return i + 1
        return lo + 1 if k is not None else None

    def fail(msg: str, k: int | None = None, key: str | None = None):
        raise FormatError(name, msg, line=line_of(k, key))

    for key in doc:
        if key not in _TOP_KEYS:
            fail(f"unknown top-level key {_show(key)}, expected {', '.join(_TOP_KEYS)}", None, key)
    for key in ("name", "units"):
        if key not in doc:
            fail(f"missing top-level key {key!r}")
    set_name = doc["name"]
    if not isinstance(set_name, str):
        fail(f"'name' must be a string, not {type(set_name).__name__}", None, "name")
    units = doc["units"]
    if not isinstance(units, str) or units not in UNITS:
        fail(f"units must be one of {', '.join(map(repr, UNITS))}, not {_show(units)}", None, "units")
    up = doc.get("up", "z")
    if not isinstance(up, str) or up not in ("y", "z"):
        fail(f"up must be 'z' or 'y', not {_show(up)}", None, "up")
    markers = doc.get("markers")
    if markers is None:
        fail("no markers: expected one [[markers]] table per marker")
    if not isinstance(markers, list) or not all(isinstance(m, dict) for m in markers):
        fail("'markers' must be an array of tables ([[markers]])", None, "markers")
    if not markers:
        fail("no markers: expected one [[markers]] table per marker")

    names, joints, offsets, weights = [], [], [], []
    first_seen: dict[str, int] = {}
    for k, m in enumerate(markers):
        label = f"marker {k + 1}" + (f" ({_show(m['name'])})" if isinstance(m.get("name"), str) else "")
        for key in m:
            if key not in _MARKER_KEYS:
                fail(f"{label}: unknown key {_show(key)}, expected {', '.join(_MARKER_KEYS)}", k, key)
        for key in ("name", "joint", "offset"):
            if key not in m:
                fail(f"{label}: missing {_show(key)}", k)
        for key in ("name", "joint"):
            if not isinstance(m[key], str) or not m[key]:
                fail(f"{label}: {_show(key)} must be a non-empty string, not {_show(m[key])}", k, key)
        off = m["offset"]
        if not (isinstance(off, list) and len(off) == 3 and all(_is_number(v) for v in off)):
            fail(f"{label}: 'offset' must be an array of 3 numbers [x, y, z], not {_show(off)}", k, "offset")
        if not all(math.isfinite(v) for v in off):
            fail(f"{label}: 'offset' must be finite, found {_show(off)}", k, "offset")
        w = m.get("weight", 1.0)
        if not _is_number(w) or not math.isfinite(w) or w < 0:
            fail(f"{label}: 'weight' must be a finite number >= 0, not {_show(w)}", k, "weight")
        if m["name"] in first_seen:
            first = first_seen[m["name"]] + 1
            fail(f"{label}: duplicate marker name {_show(m['name'])} (first is marker {first})", k, "name")
        first_seen[m["name"]] = k
        names.append(m["name"])
        joints.append(m["joint"])
        offsets.append([float(v) for v in off])
        weights.append(float(w))
    off = np.array(offsets, dtype=np.float64) * UNITS[units]
    if up == "y":
        off = off @ _Y_TO_Z.T
    return MarkerSet(tuple(names), tuple(joints), off, np.array(weights), set_name)


# ----------------------------------------------------------------------------------------------- writing


_SHORT_ESCAPES = {"\b": "\\b", "\t": "\\t", "\n": "\\n", "\f": "\\f", "\r": "\\r"}


def _toml_string(s: str) -> str:
    out = ['"']
    for ch in s:
        o = ord(ch)
        if ch == '"':
            out.append('\\"')
        elif ch == "\\":
            out.append("\\\\")
        elif o < 0x20 or o == 0x7F:
            out.append(_SHORT_ESCAPES.get(ch, f"\\u{o:04X}"))
        else:
            out.append(ch)
    out.append('"')
    return "".join(out)


def _toml_number(x: float, decimals: int | None) -> str:
    if decimals is None:
        s = repr(float(x))  # shortest text that reads back as the same double
        return "0.0" if s == "-0.0" else s
    s = format_fixed(float(x), decimals)
    if "." in s:
        s = s.rstrip("0").rstrip(".")
    return "0" if s in ("", "-0") else s


def format_markerset(markerset: MarkerSet, *, units: str = "mm", decimals: int | None = None) -> bytes:
    """TOML text of ``markerset`` with offsets in ``units``; ``decimals=None`` writes each number with
    the shortest digits that read back exactly (in the file's units), an int rounds to that many decimals
    (trailing zeros trimmed). Weights are written only where they are not 1. Deterministic."""
    if units not in UNITS:
        raise ValueError(f"units must be one of {', '.join(UNITS)}, not {units!r}")
    off = markerset.offsets / UNITS[units]
    out = [
        "# mocap marker set: offsets in each joint's local frame at rest (library axes, Z up)",
        f"name = {_toml_string(markerset.name)}",
        f"units = {_toml_string(units)}",
    ]
    for m, (mname, joint) in enumerate(zip(markerset.names, markerset.joints, strict=True)):
        out += ["", "[[markers]]", f"name = {_toml_string(mname)}", f"joint = {_toml_string(joint)}",
                "offset = [" + ", ".join(_toml_number(v, decimals) for v in off[m]) + "]"]
        if markerset.weights[m] != 1.0:
            out.append(f"weight = {_toml_number(markerset.weights[m], None)}")
    return ("\n".join(out) + "\n").encode("utf-8")


def write_markerset(markerset: MarkerSet, path: str | os.PathLike, *, units: str = "mm",
                    decimals: int | None = None, overwrite: bool = True) -> Path:
    """Write ``markerset`` as TOML atomically (see `format_markerset`)."""
    return write_bytes_atomic(path, format_markerset(markerset, units=units, decimals=decimals),
                              overwrite=overwrite)

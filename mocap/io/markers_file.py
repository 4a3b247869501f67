"""Marker-trajectory files by extension: TRC (`mocap.io.trc`) or C3D (`mocap.io.c3d`).

Inside the library positions are metres, Z-up. Each format has its own default vertical axis, as the
field's tools write it: TRC files are Y-up (OpenSim), C3D files Z-up (Vicon, Qualisys, ezc3d). ``up=``
overrides it. The extension decides the format (``.trc`` / ``.c3d``, any case); any other extension is a
`UsageError` naming it.
"""

from __future__ import annotations

import os
from pathlib import Path

from mocap.errors import MocapError, UsageError
from mocap.markerset import Markers

__all__ = ["FORMATS", "DEFAULT_UP", "marker_format", "read_markers", "read_markers_info", "write_markers"]

FORMATS = ("trc", "c3d")
DEFAULT_UP = {"trc": "y", "c3d": "z"}


def marker_format(path: str | os.PathLike) -> str:
    """'trc' or 'c3d' from the file's extension (any case); UsageError naming any other extension."""
    suffix = Path(path).suffix
    fmt = suffix[1:].lower()
    if fmt not in FORMATS:
        found = repr(suffix) if suffix else "no extension"
        raise UsageError(f"{path}: marker files must end in .trc or .c3d, found {found}")
    return fmt


def _up(fmt: str, up: str | None) -> str:
    up = DEFAULT_UP[fmt] if up is None else str(up).lower()
    if up not in ("y", "z"):
        raise UsageError(f"up axis must be 'y' or 'z', not {up!r}")
    return up


def read_markers(path: str | os.PathLike, *, up: str | None = None) -> Markers:
    """Read a TRC or C3D file; positions in metres, Z-up, NaN = missing (``up``: the file's vertical axis,
    default Y for TRC, Z for C3D). C3D residuals come back in `Markers.residuals` (metres)."""
    fmt = marker_format(path)
    if fmt == "trc":
        from mocap.io.trc import read_trc

        return read_trc(path, up=_up(fmt, up))
    from mocap.io.c3d import read_c3d

    return read_c3d(path, up=_up(fmt, up))


def read_markers_info(path: str | os.PathLike, *, up: str | None = None) -> tuple[Markers, dict]:
    """`read_markers` and what the file stores: {"format", "units" (as stored), "up", ...}; C3D adds the
    processor, storage, scale, first frame and point counts (`mocap.io.c3d.read_c3d_info`)."""
    fmt = marker_format(path)
    up = _up(fmt, up)
    if fmt == "c3d":
        from mocap.io.c3d import read_c3d_info

        markers, info = read_c3d_info(path, up=up)
    else:
        from mocap.io.trc import read_trc

        markers = read_trc(path, up=up)
        info = {"format": "trc", "units": _trc_units(path)}
    info["up"] = up
    return markers, info


def _trc_units(path) -> str:
    """The Units value of a TRC header (already validated by the reader)."""
    with open(path, "rb") as f:
        head = f.read(4096).decode("utf-8", "replace").lstrip("\ufeff")
    lines = head.replace("\r\n", "\n").replace("\r", "\n").split("\n")
    keys, values = lines[1].split(), lines[2].split()
    return dict(zip(keys, values, strict=False)).get("Units", "?").lower()


def write_markers(path: str | os.PathLike, markers: Markers, *, units: str = "mm", overwrite: bool = False,
                  up: str | None = None) -> Path:
    """Write ``markers`` (metres, Z-up) as TRC or C3D by extension, atomically, in ``units`` with ``up``
    vertical (default Y for TRC, Z for C3D). An existing file is kept unless ``overwrite``
    (`MocapError`). What the format cannot store (a tab in a TRC marker name, non-consecutive frames in a
    C3D file, an infinite coordinate) is a `MocapError` naming the file. Returns the path."""
    fmt = marker_format(path)
    up = _up(fmt, up)
    if fmt == "trc":
        from mocap.io.trc import UNITS, write_trc

        if units not in UNITS:
            raise UsageError(f"TRC units must be one of {', '.join(UNITS)}, not {units!r}")
        writer = write_trc
    else:
        from mocap.io.c3d import UNITS
        from mocap.io.c3d import write_c3d as writer

        if units not in UNITS:
            raise UsageError(f"C3D units must be one of {', '.join(UNITS)}, not {units!r}")
    try:
        return writer(path, markers, units=units, up=up, overwrite=overwrite)
    except ValueError as e:
        raise MocapError(f"{path}: cannot write this take as {fmt.upper()}: {e}") from None

"""Wand detection files (``calibration/wand.csv``): ``frame,camera,x,y[,marker]``, one row per 2D
detection of a wand marker.

``frame`` is the 0-based frame index, ``camera`` the camera's name in the calibration, ``x,y`` raw
(distorted) pixels, OpenCV's convention (origin at the centre of the top-left pixel), ``marker`` (optional)
the marker's index along the wand (ground truth; real systems do not give it: -1 when absent). See
``docs/formats.md``.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from mocap.io._numformat import format_fixed_rows
from mocap.io.atomic import write_bytes_atomic

__all__ = ["WandDetections", "format_wand_csv", "write_wand_csv", "read_wand_csv"]


@dataclass(frozen=True, eq=False)
class WandDetections:
    """Rows sorted by (frame, camera, x). frame: (N,) int64; camera: (N,) int64 camera index; xy: (N, 2)
    float64 raw (distorted) pixels, OpenCV convention (origin at the centre of the top-left pixel); marker:
    (N,) int64 index 0..M-1 along the wand (ground truth; real systems do not give it)."""

    frame: np.ndarray
    camera: np.ndarray
    xy: np.ndarray
    marker: np.ndarray

    def __len__(self) -> int:
        return int(self.frame.shape[0])


def format_wand_csv(det: WandDetections, camera_names, *, marker: bool = True, decimals: int = 4) -> bytes:
    """CSV text: header ``frame,camera,x,y`` (``,marker`` when ``marker``), one row per detection, camera
    by name, x and y with ``decimals`` decimals, ``\\n`` line ends."""
    names = [str(n) for n in camera_names]
    if any("," in n or "\n" in n for n in names):
        raise ValueError("camera names for CSV must not contain ',' or newlines")
    head = b"frame,camera,x,y,marker\n" if marker else b"frame,camera,x,y\n"
    if len(det) == 0:
        return head
    xy = format_fixed_rows(det.xy, decimals, sep=b",", newline=b"\n").split(b"\n")[:-1]
    name_b = [n.encode() for n in names]
    frames, cams = det.frame.tolist(), det.camera.tolist()
    if marker:  # a list comprehension over rows: the numbers themselves are formatted vectorised above
        rows = [b"%d,%s,%s,%d" % r for r in zip(frames, [name_b[c] for c in cams], xy, det.marker.tolist(),
                                                       strict=True)]
    else:
        rows = [b"%d,%s,%s" % r for r in zip(frames, [name_b[c] for c in cams], xy, strict=True)]
    return head + b"\n".join(rows) + b"\n"


def write_wand_csv(path: str | os.PathLike, det: WandDetections, camera_names, *, marker: bool = True,
                   decimals: int = 4, overwrite: bool = True) -> Path:
    """Write `format_wand_csv` atomically (``calibration/wand.csv``). Returns the path."""
    return write_bytes_atomic(path, format_wand_csv(det, camera_names, marker=marker, decimals=decimals),
                              overwrite=overwrite)


def _wand_field_error(path, lineno, cols, has_marker) -> str:
    """The message for the first field of ``cols`` (object array of bytes, one row a data line) that is
    not a number of its column (error path only: a loop over rows)."""
    from mocap.io._numparse import quote_found

    names = ("frame", "x", "y") + (("marker",) if has_marker else ())
    for k in range(cols.shape[0]):
        for name, j in zip(names, (0, 2, 3, 4), strict=False):
            v = cols[k, j]
            try:
                n = int(v) if name in ("frame", "marker") else float(v)
            except ValueError:
                what = "a whole number" if name in ("frame", "marker") else "a number"
                return f"{path}: line {lineno[k]}: {name}: expected {what}, found {quote_found(v.strip())}"
            if isinstance(n, int) and not -(2**63) <= n < 2**63:
                return (f"{path}: line {lineno[k]}: {name}: {quote_found(v.strip())} is beyond the 64-bit "
                        "range")
    return f"{path}: a frame, x, y or marker value is not a number"


def read_wand_csv(path: str | os.PathLike, camera_names) -> WandDetections:
    """Read a wand CSV (with or without the ``marker`` column: -1 when absent); cameras by name in
    ``camera_names``. A UTF-8 byte order mark and CRLF line ends are accepted. ValueError naming the file
    and the line on a bad header, row, number (frames whole and >= 0, pixels finite) or an unknown
    camera."""
    from mocap.io._numparse import quote_found

    text = Path(path).read_bytes()
    if text.startswith(b"\xef\xbb\xbf"):
        text = text[3:]
    lines = text.splitlines()
    raw_head = lines[0].strip() if lines else b""
    head = raw_head.decode("utf-8", "replace")
    if head not in ("frame,camera,x,y", "frame,camera,x,y,marker"):
        raise ValueError(f"{path}: line 1: header {quote_found(raw_head)}, expected "
                         "frame,camera,x,y[,marker]")
    has_marker = head.endswith(",marker")
    ncol = 5 if has_marker else 4
    numbered = [(i, ln) for i, ln in enumerate(lines[1:], 2) if ln.strip()]
    if not numbered:
        z = np.zeros(0, np.int64)
        return WandDetections(z, z, np.zeros((0, 2)), z)
    lineno = np.array([i for i, _ in numbered], np.int64)
    rows = [ln.split(b",") for _, ln in numbered]
    width = np.array([len(r) for r in rows])
    if np.any(width != ncol):
        k = int(np.flatnonzero(width != ncol)[0])
        raise ValueError(f"{path}: line {lineno[k]}: expected {ncol} fields ({head}), found {width[k]}")
    cols = np.empty((len(rows), ncol), dtype=object)
    cols[:] = rows
    index = {n.encode(): i for i, n in enumerate(camera_names)}
    unknown = set(cols[:, 1].tolist()) - set(index)
    if unknown:
        k = next(k for k in range(cols.shape[0]) if cols[k, 1] in unknown)
        raise ValueError(f"{path}: line {lineno[k]}: unknown camera {quote_found(cols[k, 1])} (expected one "
                         f"of {', '.join(camera_names)})")
    cam = np.array([index[n] for n in cols[:, 1].tolist()], np.int64)
    try:
        frame = cols[:, 0].astype(np.int64)
        xy = cols[:, 2:4].astype(np.float64)
        marker = cols[:, 4].astype(np.int64) if has_marker else np.full(len(frame), -1, np.int64)
    except (ValueError, OverflowError, TypeError):
        raise ValueError(_wand_field_error(path, lineno, cols, has_marker)) from None
    for ok, what in ((frame >= 0, "frame: expected a whole number >= 0"),
                     (np.isfinite(xy).all(axis=1), "x, y: expected finite pixel coordinates"),
                     (marker >= -1, "marker: expected an index >= 0 (or -1: unknown)")):
        if not ok.all():
            k = int(np.flatnonzero(~ok)[0])
            found = b",".join(cols[k]).decode("utf-8", "replace")
            raise ValueError(f"{path}: line {lineno[k]}: {what}, found {quote_found(found)}")
    return WandDetections(frame, cam, xy, marker)

"""Camera calibration files in the TOML layout of anipose and Pose2Sim.

    [cam_0]
    name = "cam01"
    size = [2048, 1088]
    matrix = [[1500.0, 0.0, 1023.5], [0.0, 1501.2, 543.5], [0.0, 0.0, 1.0]]
    distortions = [-0.12, 0.03, 0.0002, -0.0004, 0.001]
    rotation = [1.2, -1.1, 1.0]
    translation = [0.1, 1.2, 5.3]
    fisheye = false

    [metadata]
    units = "m"
    up = "z"
    error = 0.0

One table per camera, in file order: ``size`` (width, height) px, ``matrix`` K, ``distortions`` (k1 k2 p1 p2
[k3]), ``rotation`` the world-to-camera Rodrigues vector, ``translation`` t (x_cam = R X + t). See
docs/formats.md (Calibration TOML) for what the reader accepts and checks.
"""

from __future__ import annotations

import json
import math
import os
import re
import tomllib
from collections.abc import Mapping
from pathlib import Path

import numpy as np

from mocap.cameras import CameraRig
from mocap.errors import FormatError
from mocap.io.atomic import write_bytes_atomic
from mocap.skeleton import UNITS_TO_METRES

__all__ = ["read_calibration", "write_calibration", "format_calibration"]

_MAX_SIZE_PX = 1_000_000  # image width / height bound (pixels)
_CAMERA_KEYS = frozenset({"size", "matrix", "distortions", "rotation", "translation"})
_HEADER = re.compile(r'^\s*\[\s*(?:"((?:[^"\\]|\\.)*)"|([A-Za-z0-9_.-]+))\s*\]\s*(?:#.*)?$')
_KEY = re.compile(r'^\s*(?:"((?:[^"\\]|\\.)*)"|([A-Za-z0-9_-]+))\s*=')
_LINE = re.compile(r"at line (\d+)")
_BARE = re.compile(r"^[A-Za-z0-9_-]+$")
# Y-up to Z-up: a +90 degree turn about x (y -> z, z -> -y), as mocap.motion.change_up
_Y_TO_Z = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])


class _Lines:
    """Line numbers (1-based) of table headers and keys, for error messages."""

    def __init__(self, text: str):
        self.sections: dict[str, int] = {}
        self.keys: dict[tuple[str | None, str], int] = {}
        section = None
        for i, line in enumerate(text.splitlines(), 1):
            m = _HEADER.match(line)
            if m:
                section = m.group(1) if m.group(1) is not None else m.group(2)
                self.sections.setdefault(section, i)
                continue
            m = _KEY.match(line)
            if m:
                self.keys.setdefault((section, m.group(1) if m.group(1) is not None else m.group(2)), i)

    def of(self, section: str, key: str | None = None) -> int | None:
        if key is not None and (section, key) in self.keys:
            return self.keys[(section, key)]
        return self.sections.get(section)


def _is_number(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool)


def _shape_of(v):
    """Shape of a nested list of numbers, or None if ragged or not numbers."""
    if _is_number(v):
        return ()
    if not isinstance(v, list) or not v:
        return None
    shapes = [_shape_of(x) for x in v]
    if any(s is None for s in shapes) or any(s != shapes[0] for s in shapes):
        return None
    return (len(v),) + shapes[0]


def _array(path, lines, section, sec, key, shapes, what) -> np.ndarray:
    where = f"[{section}] {key}"
    if key not in sec:
        raise FormatError(path, f"{where}: missing (expected {what})", lines.of(section))
    v = sec[key]
    shape = _shape_of(v)
    line = lines.of(section, key)
    if shape is None or shape not in shapes:
        found = "a list with non-numbers or uneven rows" if shape is None else f"shape {shape}"
        raise FormatError(path, f"{where}: expected {what}, found {found}", line)
    a = np.array(v, dtype=np.float64)
    if not np.all(np.isfinite(a)):
        raise FormatError(path, f"{where}: non-finite value (expected {what})", line)
    return a


def _camera(path, lines, section, sec, up_y, scale):
    """(name, size, K, dist (5,), rvec, tvec in metres, Z-up) of one camera table."""
    name = sec.get("name", section)
    if not isinstance(name, str) or not name:
        raise FormatError(path, f"[{section}] name: expected a non-empty string, found {name!r}",
                          lines.of(section, "name"))
    fisheye = sec.get("fisheye", False)
    if not isinstance(fisheye, bool):
        raise FormatError(path, f"[{section}] fisheye: expected true or false, found {fisheye!r}",
                          lines.of(section, "fisheye"))
    if fisheye:
        raise FormatError(path, f"camera {name!r} ([{section}]): fisheye cameras are not supported yet",
                          lines.of(section, "fisheye"))
    size = _array(path, lines, section, sec, "size", {(2,)}, "[width, height] in pixels")
    if np.any(size <= 0) or np.any(size != np.round(size)):
        raise FormatError(path, f"[{section}] size: expected two positive whole numbers, found {sec['size']}",
                          lines.of(section, "size"))
    if np.any(size > _MAX_SIZE_PX):  # also keeps the int64 cast below exact
        raise FormatError(path, f"[{section}] size: expected at most {_MAX_SIZE_PX} pixels a side, found "
                          f"{sec['size']}", lines.of(section, "size"))
    K = _array(path, lines, section, sec, "matrix", {(3, 3)}, "a 3x3 matrix [[fx,0,cx],[0,fy,cy],[0,0,1]]")
    if K[1, 0] != 0 or K[2, 0] != 0 or K[2, 1] != 0 or K[2, 2] != 1 or K[0, 0] <= 0 or K[1, 1] <= 0:
        raise FormatError(path, f"[{section}] matrix: expected [[fx,s,cx],[0,fy,cy],[0,0,1]] with fx, fy > 0,"
                          f" found {K.tolist()}", lines.of(section, "matrix"))
    dist = _array(path, lines, section, sec, "distortions", {(4,), (5,)}, "4 or 5 numbers k1 k2 p1 p2 [k3]")
    rot = _array(path, lines, section, sec, "rotation", {(3,), (3, 3)},
                 "a Rodrigues vector of 3 numbers (or a 3x3 rotation matrix)")
    t = _array(path, lines, section, sec, "translation", {(3,)}, "3 numbers") * scale
    from mocap.rotations import quat_from_matrix, quat_from_rotvec, quat_to_matrix, quat_to_rotvec

    if rot.shape == (3, 3):
        if not (np.allclose(rot @ rot.T, np.eye(3), atol=1e-6) and np.linalg.det(rot) > 0):
            raise FormatError(path, f"[{section}] rotation: the 3x3 matrix is not a rotation",
                              lines.of(section, "rotation"))
        R = rot
    else:
        R = None
    if up_y:  # x_cam = R X_y + t with X_y = C^T X_z
        R = (quat_to_matrix(quat_from_rotvec(rot)) if R is None else R) @ _Y_TO_Z.T
    rvec = rot if R is None else quat_to_rotvec(quat_from_matrix(R))
    return name, size.astype(np.int64), K, np.concatenate([dist, np.zeros(5 - dist.size)]), rvec, t


def read_calibration(path: str | os.PathLike) -> tuple[CameraRig, dict]:
    """Read a calibration TOML: (`CameraRig` in metres, Z-up; the ``[metadata]`` table as a dict, as read).

    Camera tables are those with any of size / matrix / distortions / rotation / translation, in file order;
    other tables are skipped. ``name`` defaults to the table name. Translations are converted from
    ``metadata.units`` (default metres) and the world from ``metadata.up`` ("y" or "z", default "z").
    Raises `FormatError` naming the table, the field and the line.
    """
    path = str(path)
    try:
        data = Path(path).read_bytes()
    except OSError as e:
        raise FormatError(path, f"cannot read: {e.strerror or e}") from None
    try:
        text = data.decode("utf-8-sig")
    except UnicodeDecodeError as e:
        raise FormatError(path, f"not UTF-8 text (byte {e.start})") from None
    try:
        doc = tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        m = _LINE.search(str(e))
        raise FormatError(path, f"not valid TOML: {e}", int(m.group(1)) if m else None) from None
    lines = _Lines(text)
    meta = doc.get("metadata", {})
    if not isinstance(meta, dict):
        raise FormatError(path, "metadata: expected a table [metadata]", lines.keys.get((None, "metadata")))
    units = meta.get("units", "m")
    if units not in UNITS_TO_METRES:
        raise FormatError(path, f"[metadata] units: expected one of {', '.join(UNITS_TO_METRES)}, "
                          f"found {units!r}", lines.of("metadata", "units"))
    up = meta.get("up", "z")
    if up not in ("y", "z"):
        raise FormatError(path, f"[metadata] up: expected \"y\" or \"z\", found {up!r}",
                          lines.of("metadata", "up"))
    scale = UNITS_TO_METRES[units]
    cams = []
    for section, sec in doc.items():
        if section == "metadata" or not isinstance(sec, dict) or not (_CAMERA_KEYS & sec.keys()):
            continue
        cams.append(_camera(path, lines, section, sec, up == "y", scale))
    if not cams:
        raise FormatError(path, "no camera tables (expected [cam_0] ... with size, matrix, distortions, "
                          "rotation, translation)")
    names = [c[0] for c in cams]
    for i, n in enumerate(names):
        if n in names[:i]:
            raise FormatError(path, f"camera name {n!r} is used twice")
    rig = CameraRig(tuple(names), np.stack([c[1] for c in cams]), np.stack([c[2] for c in cams]),
                    np.stack([c[3] for c in cams]), np.stack([c[4] for c in cams]),
                    np.stack([c[5] for c in cams]))
    return rig, dict(meta)


def _key(k: str) -> str:
    return k if _BARE.match(k) else _string(k)


def _string(s: str) -> str:
    return json.dumps(s, ensure_ascii=False).replace("\x7f", "\\u007f")


def _value(v) -> str:
    """A TOML value: floats with repr (exact round trip), ints, bools, strings, lists, inline tables."""
    if isinstance(v, np.ndarray):
        v = v.tolist()
    elif isinstance(v, np.generic):
        v = v.item()
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        return repr(v) if math.isfinite(v) else ("nan" if math.isnan(v) else ("inf" if v > 0 else "-inf"))
    if isinstance(v, str):
        return _string(v)
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_value(x) for x in v) + "]"
    if isinstance(v, Mapping):
        return "{" + ", ".join(f"{_key(str(k))} = {_value(x)}" for k, x in v.items()) + "}"
    raise TypeError(f"cannot write {type(v).__name__} value {v!r} to TOML")


def format_calibration(rig: CameraRig, metadata: Mapping | None = None) -> str:
    """The TOML text of ``rig`` (see the module docstring); ``metadata`` extra [metadata] keys (its units /
    up are replaced: we always write metres, Z-up)."""
    out = []
    for i, name in enumerate(rig.names):
        out += [
            f"[cam_{i}]",
            f"name = {_string(name)}",
            f"size = [{int(rig.sizes[i, 0])}, {int(rig.sizes[i, 1])}]",
            f"matrix = {_value(rig.K[i])}",
            f"distortions = {_value(rig.dist[i])}",
            f"rotation = {_value(rig.rvec[i])}",
            f"translation = {_value(rig.tvec[i])}",
            "fisheye = false",
            "",
        ]
    meta = {"units": "m", "up": "z"}
    for k, v in (metadata or {}).items():
        if k not in ("units", "up"):
            meta[str(k)] = v
    out.append("[metadata]")
    out += [f"{_key(k)} = {_value(v)}" for k, v in meta.items()]
    return "\n".join(out) + "\n"


def write_calibration(path: str | os.PathLike, rig: CameraRig, metadata: Mapping | None = None,
                      overwrite: bool = True) -> Path:
    """Write ``rig`` as a calibration TOML, atomically; deterministic bytes; floats round-trip exactly."""
    return write_bytes_atomic(path, format_calibration(rig, metadata).encode("utf-8"), overwrite=overwrite)

"""The edit operations as the command line and edit scripts see them: names, options, and how option values
(strings from the command line, or TOML values from a script) become library calls.

Each option has one name: ``--clip-start`` on the command line, ``clip_start`` (or ``clip-start``) in a
script. Times are frames (``120``) or seconds (``"2.5s"``); lengths, axes and points are in the library's
frame (metres, Z-up), except the joint values of ``warp --rotation / --position``, which are channel values
as the BVH file writes them (degrees in the joint's channel order; the file's units and up axis).
This module imports only the standard library at import time (``mocap --help`` stays fast).
"""

from __future__ import annotations

import math
import re
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from mocap.errors import UsageError

__all__ = ["Option", "Op", "Context", "OPS", "apply_op", "option_flag"]


@dataclass(frozen=True)
class Option:
    """One option of an operation. kind: time (whole frames), ftime (fractional frames), span (START:END),
    float, int, choice, flag, vector (x,y,z), axis (x|y|z|up|ax,ay,az), pivot (origin|root|x,y,z), path,
    paths (positional, one or more), names (comma-separated), text (repeatable specs such as 2s=3s)."""

    name: str
    kind: str
    help: str
    default: Any = None
    required: bool = False
    choices: tuple = ()
    repeat: bool = False
    metavar: str | None = None


@dataclass(frozen=True)
class Op:
    name: str
    help: str
    options: tuple[Option, ...]
    run: Callable = field(repr=False)


@dataclass
class Context:
    """How to read the other files an operation names (clips, poses): ``read(path) -> Motion``; relative
    paths are taken from ``base`` (a script's folder); ``bvh_units`` / ``bvh_up`` are the files' frame."""

    read: Callable
    base: Path | None = None
    bvh_units: str = "cm"
    bvh_up: str = "y"

    def path(self, p) -> Path:
        p = Path(p)
        return p if self.base is None or p.is_absolute() else self.base / p


def option_flag(name: str) -> str:
    return "--" + name.replace("_", "-")


class _Values:
    """Typed access to the raw option values of one call."""

    def __init__(self, op: Op, values: dict, motion, ctx: Context):
        self.op, self.raw, self.motion, self.ctx = op, values, motion, ctx
        self.spec = {o.name: o for o in op.options}

    def get(self, name):
        v = self.raw.get(name)
        return self.spec[name].default if v is None else v

    def given(self, name) -> bool:
        return self.raw.get(name) is not None

    def time(self, name, motion=None, fractional=False):
        from mocap.edit.times import parse_time

        v = self.get(name)
        if v is None:
            return None
        m = self.motion if motion is None else motion
        return parse_time(v, m.frame_time, option_flag(name), fractional=fractional)

    def span(self, name):
        v = self.get(name)
        if v is None:
            return None
        if isinstance(v, str):
            parts = v.split(":")
        elif isinstance(v, (list, tuple)):
            parts = list(v)
        else:
            parts = []
        if len(parts) != 2:
            raise UsageError(f"{option_flag(name)} must be START:END (frames or seconds, e.g. 60:2.5s), "
                             f"not {v!r}")
        from mocap.edit.times import parse_time

        return tuple(parse_time(p, self.motion.frame_time, option_flag(name)) for p in parts)

    def number(self, name, integer=False):
        v = self.get(name)
        if v is None:
            return None
        flag = option_flag(name)
        try:
            if isinstance(v, bool):
                raise ValueError
            x = int(v) if integer and not isinstance(v, float) else float(v)
        except (TypeError, ValueError):
            what = "a whole number" if integer else "a number"
            raise UsageError(f"{flag} must be {what}, not {v!r}") from None
        if not integer and not math.isfinite(x):
            raise UsageError(f"{flag} must be a finite number, not {v!r}")
        return x

    def choice(self, name):
        v = self.get(name)
        o = self.spec[name]
        if v not in o.choices:
            raise UsageError(f"{option_flag(name)} must be one of {', '.join(o.choices)}, not {v!r}")
        return v

    def flag(self, name) -> bool:
        v = self.get(name)
        if not isinstance(v, bool) and v is not None:
            raise UsageError(f"{option_flag(name)} must be true or false, not {v!r}")
        return bool(v)

    def vector(self, name, words=()):
        v = self.get(name)
        if v is None or (isinstance(v, str) and v in words):
            return v
        parts = v.split(",") if isinstance(v, str) else v
        try:
            if isinstance(parts, (str, bytes)) or len(parts) != 3 or any(isinstance(p, bool) for p in parts):
                raise ValueError
            vec = [float(p) for p in parts]
        except (TypeError, ValueError):
            allowed = (", ".join(words) + " or ") if words else ""
            raise UsageError(f"{option_flag(name)} must be {allowed}three numbers x,y,z, not {v!r}") from None
        if not all(math.isfinite(c) for c in vec):
            raise UsageError(f"{option_flag(name)} must be finite numbers, not {v!r}")
        return vec

    def names(self, name):
        v = self.get(name)
        if v is None:
            return None
        if isinstance(v, str):
            return [s.strip() for s in v.split(",") if s.strip()]
        if isinstance(v, (list, tuple)) and all(isinstance(s, str) for s in v):
            return list(v)
        raise UsageError(f"{option_flag(name)} must be joint names separated by commas, not {v!r}")

    def texts(self, name):
        v = self.get(name)
        if v is None:
            return []
        items = [v] if isinstance(v, str) else v
        if not isinstance(items, (list, tuple)) or not all(isinstance(s, str) for s in items):
            raise UsageError(f"{option_flag(name)} must be text like {self.spec[name].metavar}, not {v!r}")
        return list(items)

    def paths(self, name):
        v = self.get(name)
        if v is None:
            return []
        items = [v] if isinstance(v, str) else v
        if not isinstance(items, (list, tuple)) or not all(isinstance(s, str) for s in items):
            raise UsageError(f"{option_flag(name)} must be file names, not {v!r}")
        return [self.ctx.path(p) for p in items]


def _read_clip(vals: _Values, path):
    return vals.ctx.read(vals.ctx.path(path))


# --------------------------------------------------------------------------------------------- operations


def _blend(vals, motion=None):
    b = vals.time("blend", motion)
    return 0 if b is None else b


def _cut(m, v):
    from mocap.edit.timeline import cut

    return cut(m, v.time("start") or 0, v.time("end"))


def _copy(m, v):
    from mocap.edit.timeline import copy

    return copy(m, v.time("start") or 0, v.time("end"), at=v.time("at"), replace=v.span("replace"),
                blend=_blend(v), align=not v.flag("no_align"))


def _paste(m, v):
    from mocap.edit.timeline import cut, paste
    from mocap.edit.times import check_range

    clip = _read_clip(v, v.get("clip"))
    a, b = check_range(v.time("clip_start", clip) or 0, v.time("clip_end", clip), clip.n_frames,
                       clip.frame_time, ("--clip-start", "--clip-end"))
    clip = cut(clip, a, b)
    return paste(m, clip, at=v.time("at"), replace=v.span("replace"), blend=_blend(v),
                 align=not v.flag("no_align"))


def _concat(m, v):
    from mocap.edit.timeline import concat

    clips = [v.ctx.read(p) for p in v.paths("clips")]
    if not clips:
        raise UsageError("concat needs at least one clip to append (CLIP.bvh ...)")
    return concat(m, *clips, blend=_blend(v), align=not v.flag("no_align"))


def _loop(m, v):
    from mocap.edit.timeline import loop

    return loop(m, v.time("blend"))


def _speed(m, v):
    from mocap.edit.timing import speed

    fps = v.get("fps")
    if fps is None and (v.given("method") or v.flag("no_lowpass")):
        raise UsageError("--method and --no-lowpass apply only with --fps (without it speed keeps every "
                         "frame and changes the frame rate: nothing is interpolated)")
    if fps is not None and not (isinstance(fps, str) and fps.strip().lower() == "same"):
        try:
            fps = v.number("fps")
        except UsageError:
            raise UsageError(f"--fps must be a frame rate in frames per second, or same, not {fps!r}") \
                from None
    return speed(m, v.number("factor"), v.choice("method"), lowpass=not v.flag("no_lowpass"), fps=fps)


def _resample(m, v):
    from mocap.edit.timing import resample

    return resample(m, v.number("fps"), v.choice("method"), lowpass=not v.flag("no_lowpass"))


def _timewarp(m, v):
    from mocap.edit.times import parse_time
    from mocap.edit.timing import timewarp

    keys = []
    for text in v.texts("key"):
        src, sep, dst = text.partition("=")
        if not sep:
            raise UsageError(f"--key must be SOURCE=TARGET (frames or seconds, e.g. 2s=3s), not {text!r}")
        keys.append((parse_time(src, m.frame_time, "--key", fractional=True),
                     parse_time(dst, m.frame_time, "--key", fractional=True)))
    return timewarp(m, keys, v.choice("method"), lowpass=v.flag("lowpass"))


def _reverse(m, v):
    from mocap.edit.timing import reverse

    return reverse(m)


def _axis(m, vec):
    if vec is None or vec == "up":
        return None
    if isinstance(vec, str):
        return [1.0 if a == vec else 0.0 for a in "xyz"]
    return vec


def _rotate(m, v):
    from mocap.edit.spatial import rotate

    return rotate(m, v.number("angle"), _axis(m, v.vector("axis", ("x", "y", "z", "up"))),
                  v.vector("pivot", ("origin", "root")))


def _translate(m, v):
    from mocap.edit.spatial import translate

    return translate(m, v.vector("offset"))


def _scale(m, v):
    from mocap.edit.spatial import scale

    return scale(m, v.number("factor"), v.vector("pivot", ("origin", "root")))


def _mirror(m, v):
    from mocap.edit.mirroring import mirror

    pairs = []
    for text in v.texts("pair"):
        a, sep, b = text.partition("=")
        if not sep or not a or not b:
            raise UsageError(f"--pair must be LEFT=RIGHT (two joint names), not {text!r}")
        pairs.append((a, b))
    return mirror(m, _axis(m, v.vector("normal", ("x", "y", "z"))), v.vector("pivot", ("origin", "root")),
                  pairs)


_NUMS = re.compile(r"^\s*[^,]+(\s*,\s*[^,]+)*\s*$")


def _key_spec(text: str, option: str, motion):
    """(frame, joint name, numbers) of 'TIME:JOINT=a,b,c'."""
    from mocap.edit.times import parse_time

    time, sep, rest = text.partition(":")
    joint, sep2, nums = rest.rpartition("=")
    if not sep or not sep2 or not joint or not _NUMS.match(nums):
        raise UsageError(f"{option} must be TIME:JOINT=A,B,C (e.g. 120:Hips=0,0,30), not {text!r}")
    try:
        values = [float(x) for x in nums.split(",")]
    except ValueError:
        raise UsageError(f"{option} {text!r}: the values must be numbers") from None
    if joint not in motion.skeleton.names:
        raise UsageError(f"{option} {text!r}: no joint named {joint!r}; the joints are "
                         f"{', '.join(motion.skeleton.names)}")
    return parse_time(time, motion.frame_time, option), motion.skeleton.index(joint), values


def _warp(m, v):
    import numpy as np

    from mocap.edit.warping import Key, pose_keys, warp
    from mocap.rotations import quat_from_axis_angle, quat_from_euler, quat_identity, quat_mul
    from mocap.skeleton import length_scale

    sk = m.skeleton
    # The file's axes -> the library's: a +90 degree turn about x when the file is Y-up and we are Z-up.
    turn = np.eye(3) if v.ctx.bvh_up == sk.up else (
        np.array([[1.0, 0, 0], [0, 0, -1.0], [0, 1.0, 0]]) if sk.up == "z" else
        np.array([[1.0, 0, 0], [0, 0, 1.0], [0, -1.0, 0]]))
    keys = []
    for text in v.texts("rotation"):
        frame, j, values = _key_spec(text, "--rotation", m)
        order = sk.rotation_order(j)
        if len(values) != len(order) or not order:
            raise UsageError(f"--rotation {text!r}: joint {sk.names[j]!r} has {len(order)} rotation channels "
                             f"({order or 'none'}); give {len(order)} angles in degrees in that order")
        if len(order) == 3 and order[0] != order[1] != order[2]:
            q = quat_from_euler(np.array(values), order, degrees=True)
        else:
            q = quat_identity()
            for letter, angle in zip(order, values, strict=True):
                q = quat_mul(q, quat_from_axis_angle(np.eye(3)["XYZ".index(letter)], angle, degrees=True))
        q = np.concatenate([q[:1], turn @ q[1:]])
        keys.append(Key(frame, j, rotation=q))
    for text in v.texts("position"):
        frame, j, values = _key_spec(text, "--position", m)
        if len(values) != 3:
            raise UsageError(f"--position {text!r}: give three numbers x,y,z (the file's units and axes)")
        p = turn @ np.array(values) * length_scale(v.ctx.bvh_units, sk.units)
        keys.append(Key(frame, j, position=p))
    from mocap.edit.times import parse_time

    for text in v.texts("pose"):
        time, sep, rest = text.partition("=")
        path, at, pose_time = rest.rpartition("@")
        if not at:
            path, pose_time = rest, "0"
        if not sep or not path:
            raise UsageError(f"--pose must be TIME=FILE.bvh or TIME=FILE.bvh@FRAME, not {text!r}")
        pose = v.ctx.read(v.ctx.path(path))
        keys += pose_keys(m, parse_time(time, m.frame_time, "--pose"), pose,
                          parse_time(pose_time, pose.frame_time, "--pose"),
                          keep_ground=not v.flag("pose_placement"))
    return warp(m, keys, v.time("window", fractional=True))


def _filter(m, v):
    from mocap.edit import filters

    method = v.choice("method")
    joints, channels = v.names("joints"), v.choice("channels")
    if method == "butterworth":
        if not v.given("cutoff"):
            raise UsageError("--cutoff is required for the Butterworth filter (Hz, below half the frame rate "
                             f"{m.fps / 2:.6g})")
        return filters.butterworth(m, v.number("cutoff"), v.number("order", integer=True), joints, channels)
    if method == "savgol":
        return filters.savgol(m, v.time("window"), v.number("polyorder", integer=True), joints, channels)
    if method == "gaussian":
        if not v.given("sigma"):
            raise UsageError("--sigma is required for the Gaussian filter (frames, or seconds such as 0.02s)")
        return filters.gaussian(m, v.time("sigma", fractional=True), joints, channels)
    return filters.median(m, v.time("window"), v.number("threshold"), joints, channels)


_BLEND = Option("blend", "time", "frames (or seconds) of cross-fade at each seam (default 0: a hard cut)")
_NO_ALIGN = Option("no_align", "flag", "keep clips where they are (no ground alignment at the seams)")
_AT = Option("at", "time", "insert at this frame (the motion continues after the clip)")
_REPLACE = Option("replace", "span", "replace the span START:END with the clip", metavar="START:END")
_METHOD = Option("method", "choice", "rotation interpolation (default cubic)", "cubic",
                 choices=("cubic", "slerp"))
_NO_LOWPASS = Option("no_lowpass", "flag", "do not low-pass before reading the motion faster than its rate")
_PIVOT = Option("pivot", "pivot", "origin (default), root (the root on the ground at the first frame) or "
                "x,y,z")

OPS: dict[str, Op] = {op.name: op for op in [
    Op("cut", "keep a range of frames", (
        Option("start", "time", "first frame kept (default 0)"),
        Option("end", "time", "last frame kept, inclusive (default: the last)"),
    ), _cut),
    Op("copy", "copy a range of the motion into it, at a time or over a span", (
        Option("start", "time", "first frame copied (default 0)"),
        Option("end", "time", "last frame copied, inclusive (default: the last)"),
        _AT, _REPLACE, _BLEND, _NO_ALIGN,
    ), _copy),
    Op("paste", "insert a clip from another file, at a time or over a span", (
        Option("clip", "path", "BVH file with the clip (same skeleton and frame rate)", required=True),
        Option("clip_start", "time", "first frame of the clip used (default 0)"),
        Option("clip_end", "time", "last frame of the clip used, inclusive (default: its last)"),
        _AT, _REPLACE, _BLEND, _NO_ALIGN,
    ), _paste),
    Op("concat", "append clips, each aligned on the ground where the motion so far ends", (
        Option("clips", "paths", "BVH files appended in order", required=True, metavar="CLIP.bvh"),
        _BLEND, _NO_ALIGN,
    ), _concat),
    Op("loop", "make the clip cyclic: its end cross-faded into its start", (
        Option("blend", "time", "frames (or seconds) of cross-fade (default 0.5 s, at most (frames - 1) "
               "/ 2)"),
    ), _loop),
    Op("speed", "play faster or slower: every frame kept, the frame rate times the factor (or --fps)", (
        Option("factor", "float", "2 plays twice as fast, 0.5 half as fast (> 0)", required=True),
        Option("fps", "text", "sample the result at this frame rate instead (same: the input's; low-passed "
               "where that reads the input faster than its rate)", metavar="RATE|same"),
        _METHOD, _NO_LOWPASS,
    ), _speed),
    Op("resample", "change the frame rate (same duration)", (
        Option("fps", "float", "new frame rate in frames per second (> 0)", required=True),
        _METHOD, _NO_LOWPASS,
    ), _resample),
    Op("timewarp", "retime through key-time pairs (monotone piecewise-cubic map)", (
        Option("key", "text", "source time SOURCE plays at output time TARGET (repeat)", repeat=True,
               metavar="SOURCE=TARGET", required=True),
        _METHOD,
        Option("lowpass", "flag", "low-pass where the map runs faster than real time (anti-alias; key poses "
               "there become the low-passed poses)"),
    ), _timewarp),
    Op("reverse", "play backwards", (), _reverse),
    Op("rotate", "turn the whole take about an axis through a pivot", (
        Option("angle", "float", "degrees, right-handed about the axis", required=True),
        Option("axis", "axis", "up (default), x, y, z or ax,ay,az"),
        _PIVOT,
    ), _rotate),
    Op("translate", "move the whole take", (
        Option("offset", "vector", "x,y,z in metres (Z-up)", required=True, metavar="X,Y,Z"),
    ), _translate),
    Op("scale", "scale every length (bones and translations)", (
        Option("factor", "float", "length factor (> 0)", required=True),
        _PIVOT,
    ), _scale),
    Op("mirror", "mirror left to right (joints paired by name)", (
        Option("normal", "axis", "normal of the vertical mirror plane: x (default), y or ax,ay,0"),
        _PIVOT,
        Option("pair", "text", "pair two joints explicitly (repeat)", repeat=True, metavar="LEFT=RIGHT"),
    ), _mirror),
    Op("warp", "motion warping: pass exactly through key poses or joint values", (
        Option("rotation", "text", "joint rotation at a time: angles in degrees in the joint's channel "
               "order, as the file writes them (repeat)", repeat=True, metavar="TIME:JOINT=A,B,C"),
        Option("position", "text", "joint position channels at a time, in the file's units and axes (repeat)",
               repeat=True, metavar="TIME:JOINT=X,Y,Z"),
        Option("pose", "text", "every joint as in a frame of another file (repeat)", repeat=True,
               metavar="TIME=FILE.bvh[@FRAME]"),
        Option("pose_placement", "flag", "keep the pose file's own ground position and heading"),
        Option("window", "ftime", "frames (or seconds) over which the change eases in and out (default 0.5s)",
               "0.5s"),
    ), _warp),
    Op("filter", "smooth or despike rotations and positions", (
        Option("method", "choice", "butterworth (default), savgol, gaussian, median", "butterworth",
               choices=("butterworth", "savgol", "gaussian", "median")),
        Option("cutoff", "float", "butterworth: cutoff frequency in Hz (below half the frame rate)"),
        Option("order", "int", "butterworth: order 1..8 (default 4; zero phase doubles it)", 4),
        Option("window", "time", "savgol, median: window in frames, odd (default 5 for median)"),
        Option("polyorder", "int", "savgol: polynomial order (default 3)", 3),
        Option("sigma", "ftime", "gaussian: standard deviation in frames or seconds"),
        Option("threshold", "float", "median: robust standard deviations that make a spike (default 3; "
               "0: plain median)", 3.0),
        Option("joints", "names", "only these joints (comma-separated; default all)", metavar="A,B"),
        Option("channels", "choice", "all (default), rotations or positions", "all",
               choices=("all", "rotations", "positions")),
    ), _filter),
]}


def _check_required(op: Op, values: dict) -> None:
    for o in op.options:
        if o.required and values.get(o.name) in (None, [], ()):
            what = option_flag(o.name) if o.kind != "paths" else o.metavar
            raise UsageError(f"{op.name}: {what} is required")
    if op.name == "filter" and values.get("method") in ("savgol",) and values.get("window") is None:
        raise UsageError("--window is required for the Savitzky-Golay filter (odd number of frames)")
    if op.name == "filter" and values.get("method") == "median" and values.get("window") is None:
        values["window"] = 5


def apply_op(name: str, motion, values: dict, ctx: Context):
    """Run operation ``name`` on ``motion`` with raw option ``values`` (name -> value; None = not given)."""
    if name not in OPS:
        raise UsageError(f"unknown edit operation {name!r}; the operations are {', '.join(OPS)}")
    op = OPS[name]
    unknown = set(values) - {o.name for o in op.options}
    if unknown:
        bad = sorted(unknown)[0]
        allowed = ", ".join(o.name for o in op.options) or "none"
        raise UsageError(f"{name}: unknown option {bad!r}; allowed: {allowed}")
    values = dict(values)
    _check_required(op, values)
    return op.run(motion, _Values(op, values, motion, ctx))

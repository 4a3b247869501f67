"""Times given by users: whole frames (``120``) or seconds (``"2.5s"``), turned into frame indices.

Frames count from 0 at the first frame; a time in seconds is measured from the first frame and rounded to
the nearest frame (``frame = round(seconds / frame_time)``). Ranges are inclusive: ``start=0, end=120``
keeps 121 frames and lasts ``120 * frame_time`` seconds (see ``docs/editing.md``).
"""

from __future__ import annotations

import math
import re

from mocap.errors import UsageError

__all__ = ["parse_time", "check_frame", "check_range", "describe_frames"]

_SECONDS = re.compile(r"^\s*([+-]?(?:\d+\.?\d*|\.\d+)(?:[eE][+-]?\d+)?)\s*s\s*$")
_FRAMES = re.compile(r"^\s*([+-]?\d+)\s*f?\s*$")
_FRACTIONAL_FRAMES = re.compile(r"^\s*([+-]?(?:\d+\.?\d*|\.\d+)(?:[eE][+-]?\d+)?)\s*f?\s*$")


def parse_time(value, frame_time: float, option: str, *, fractional: bool = False) -> float | int:
    """Frame index of ``value``: an int (frames), or a string ``"120"`` / ``"120f"`` (frames) or ``"2.5s"``
    (seconds). With ``fractional`` a fraction of a frame is kept (``"12.5"``, ``"0.21s"``), otherwise
    seconds are rounded to the nearest frame. Raises UsageError naming ``option`` otherwise."""
    t = _parse(value, frame_time, option, fractional)
    if abs(t) > MAX_FRAMES:
        raise UsageError(f"{option} {value!r} is {abs(t):,.0f} frames away: at most {MAX_FRAMES:,} frames")
    return t


MAX_FRAMES = 10_000_000_000  # a time further than this from frame 0 is an error (not an overflow later)


def _parse(value, frame_time: float, option: str, fractional: bool) -> float | int:
    if isinstance(value, bool):
        raise UsageError(f"{option} must be frames (120) or seconds ('2.5s'), not {value!r}")
    if isinstance(value, int):
        return value
    if isinstance(value, float):
        if fractional and math.isfinite(value):
            return value
        raise UsageError(f"{option} must be whole frames (120) or seconds written with an 's' ('2.5s'), "
                         f"not {value!r}")
    if isinstance(value, str):
        m = _SECONDS.match(value)
        if m:
            frames = float(m.group(1)) / frame_time
            if not math.isfinite(frames):
                raise UsageError(f"{option} must be a finite time, not {value!r}")
            return frames if fractional else int(round(frames))
        m = _FRAMES.match(value)
        if m:
            return int(m.group(1))
        m = _FRACTIONAL_FRAMES.match(value) if fractional else None
        if m:
            return float(m.group(1))
    raise UsageError(f"{option} must be frames (120) or seconds ('2.5s'), not {value!r}")


def describe_frames(n_frames: int, frame_time: float) -> str:
    """'0..194 (0..6.467s)': the valid frame indices of a motion, for error messages."""
    last = max(n_frames - 1, 0)
    return f"0..{last} ({0:g}..{last * frame_time:.4g}s)"


def check_frame(frame, n_frames: int, frame_time: float, option: str) -> int:
    """``frame`` as an int after checking it is a frame of an ``n_frames``-frame motion."""
    if not (0 <= frame <= n_frames - 1):
        raise UsageError(f"{option} must be a frame in {describe_frames(n_frames, frame_time)}, "
                         f"got {_fmt(frame)}")
    return int(frame)


def check_range(start, end, n_frames: int, frame_time: float,
                options=("--start", "--end")) -> tuple[int, int]:
    """(start, end) inclusive frame range of an ``n_frames``-frame motion; ``end=None`` is the last frame."""
    start = 0 if start is None else start
    end = n_frames - 1 if end is None else end
    a = check_frame(start, n_frames, frame_time, options[0])
    b = check_frame(end, n_frames, frame_time, options[1])
    if b < a:
        raise UsageError(f"{options[1]} ({b}) must not be before {options[0]} ({a}); allowed: "
                         f"{a}..{n_frames - 1}")
    return a, b


def _fmt(frame) -> str:
    return f"{frame:g}" if isinstance(frame, float) else str(frame)

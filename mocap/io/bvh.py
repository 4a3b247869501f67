"""BVH (Biovision Hierarchy) reading and writing.

Conventions (see docs/formats.md):
- Rotation channels are Euler angles in degrees, intrinsic, applied in the listed order: ``Zrotation
  Xrotation Yrotation`` means R = Rz(z) Rx(x) Ry(y). A joint may have 0 to 3 rotation channels.
- Position channels replace the joint's OFFSET (for the root and for non-root joints alike), as Blender
  and bvhio read them; missing position components keep the OFFSET's. Translation applies before rotation.
- Files are in ``units`` (default centimetres) with ``up`` as the vertical axis (default Y). The reader
  returns metres and Z-up (``to_units`` / ``to_up``); the writer converts back.
- The grammar as real files use it: keywords in any case, tabs, CRLF / CR / LF line ends, braces on their
  own lines or not, several ROOTs, joint names with spaces, ``:``, ``.`` or ``-``, numbers with a leading
  ``+`` or an exponent, frames wrapped over several lines, a UTF-8 byte order mark.
"""

from __future__ import annotations

import codecs
import os
import re
from pathlib import Path

import numpy as np

from mocap.errors import FormatError, MocapError, MocapWarning
from mocap.io._numformat import format_fixed, format_fixed_rows
from mocap.io._numparse import NumberSyntaxError, parse_floats, quote_found
from mocap.io.atomic import write_bytes_atomic
from mocap.motion import Motion, change_units, change_up
from mocap.skeleton import POSITION_CHANNELS, ROTATION_CHANNELS, Skeleton, length_scale

__all__ = ["read_bvh", "parse_bvh", "write_bvh", "format_bvh", "channel_values"]

_CHANNEL_CANON = {c.upper(): c for c in POSITION_CHANNELS + ROTATION_CHANNELS}
_AXIS = {"X": 0, "Y": 1, "Z": 2}
_MOTION_RE = re.compile(rb"(?i)(?:\A|\n|\r)[ \t]*MOTION[ \t]*(?=\r|\n|\Z)")
_BLANK_RE = re.compile(rb"(?:[ \t]*(?:\r\n|\r|\n))+")
_FRAMES_RE = re.compile(rb"(?i)[ \t]*frames[ \t]*:[ \t]*(\S*)[ \t]*(?:\r\n|\r|\n|\Z)")
_FRAME_TIME_RE = re.compile(rb"(?i)[ \t]*frame[ \t]+time[ \t]*:[ \t]*(\S*)[ \t]*(?:\r\n|\r|\n|\Z)")
_LINE_SPLIT = re.compile(r"\r\n|\r|\n")
# Largest magnitude read or written (lengths, angles): fixed-point text's bound, far beyond any real take.
_MAX_CHANNEL = 1e15


def _count_lines(b: bytes) -> int:
    """Number of line breaks in ``b`` (CRLF, CR and LF each count once)."""
    return b.count(b"\n") + b.count(b"\r") - b.count(b"\r\n")


# ----------------------------------------------------------------------------------------------- reading


def read_bvh(path: str | os.PathLike, *, units: str = "cm", up: str = "y", to_units: str = "m",
             to_up: str = "z") -> Motion:
    """Read a BVH file whose lengths are in ``units`` with ``up`` vertical; return a Motion in ``to_units``
    and ``to_up`` (metres, Z-up by default). Raises FormatError naming the line for malformed files."""
    path = Path(path)
    try:
        data = path.read_bytes()
    except OSError as e:
        raise MocapError(f"{path}: cannot read ({e.strerror or e})") from None
    return parse_bvh(data, name=str(path), units=units, up=up, to_units=to_units, to_up=to_up)


def parse_bvh(data: bytes | str, *, name: str = "<bvh>", units: str = "cm", up: str = "y",
              to_units: str = "m", to_up: str = "z") -> Motion:
    """Parse BVH text (see `read_bvh`)."""
    length_scale(units, to_units)
    if isinstance(data, str):
        data = data.encode("utf-8")
    if data.startswith(codecs.BOM_UTF8):
        data = data[len(codecs.BOM_UTF8):]
    m = _MOTION_RE.search(data)
    if m is None:
        if not data.strip():
            raise FormatError(name, "empty file, expected a BVH file starting with HIERARCHY")
        # Report an earlier problem of the hierarchy first (e.g. not a BVH file at all).
        _parse_hierarchy(data.decode("utf-8", "surrogateescape"), name, units, up)
        raise FormatError(name, "no MOTION section, expected a line 'MOTION' after the hierarchy",
                          line=_count_lines(data) + 1)
    head = data[: m.start() + (1 if m.group(0)[:1] in (b"\n", b"\r") else 0)]
    try:
        text = head.decode("utf-8")
    except UnicodeDecodeError as e:
        raise FormatError(name, f"bytes that are not UTF-8 text ({quote_found(head[e.start:e.start + 4])})",
                          line=_count_lines(head[: e.start]) + 1) from None
    skeleton, channel_lines = _parse_hierarchy(text, name, units, up)
    motion_line = _count_lines(data[: m.end()]) + 1  # line number of 'MOTION'
    rot, pos, frame_time = _parse_motion(data, m.end(), motion_line, skeleton, name)
    motion = Motion(skeleton, rot, pos, frame_time)
    return change_up(change_units(motion, to_units), to_up)


def _parse_hierarchy(text: str, name: str, units: str, up: str):
    names: list[str] = []
    name_line: dict[str, int] = {}
    parents: list[int] = []
    offsets: list[list[float] | None] = []
    channels: list[tuple[str, ...]] = []
    end_parents: list[int] = []
    end_offsets: list[list[float] | None] = []
    stack: list[tuple[str, int, int]] = []  # (kind 'joint' | 'end', index, line opened)
    pending: tuple | None = None
    seen_hierarchy = False

    def fail(line, msg):
        raise FormatError(name, msg, line=line)

    lineno = 0
    for lineno, line in enumerate(_LINE_SPLIT.split(text), 1):
        for piece in re.split(r"([{}])", line):
            st = piece.strip()
            if not st:
                continue
            if pending is not None:
                if st != "{":
                    fail(lineno, f"expected '{{' to open {pending[0]}, found {quote_found(st)}")
                kind, label, parent, opened = pending
                pending = None
                if kind == "End Site":
                    end_parents.append(parent)
                    end_offsets.append(None)
                    stack.append(("end", len(end_parents) - 1, opened))
                else:
                    if label in name_line:
                        fail(opened, f"duplicate joint name {quote_found(label)} "
                                     f"(first at line {name_line[label]})")
                    name_line[label] = opened
                    names.append(label)
                    parents.append(parent)
                    offsets.append(None)
                    channels.append(())
                    stack.append(("joint", len(names) - 1, opened))
                continue
            parts = st.split(None, 1)
            word, rest = parts[0], (parts[1] if len(parts) > 1 else "")
            kw = word.upper()
            if not seen_hierarchy:
                if kw != "HIERARCHY" or rest:
                    fail(lineno, f"expected HIERARCHY at the start of the file, found {quote_found(st)}")
                seen_hierarchy = True
                continue
            in_joint = bool(stack) and stack[-1][0] == "joint"
            if kw in ("ROOT", "JOINT"):
                label = rest.strip()
                if not label:
                    fail(lineno, f"{word} without a joint name")
                if kw == "ROOT" and stack:
                    fail(lineno, f"ROOT {quote_found(label)} inside the block of another joint "
                                 "(missing '}'?)")
                if kw == "JOINT" and not in_joint:
                    fail(lineno, f"JOINT {quote_found(label)} outside a ROOT or JOINT block")
                pending = (f"{word} {quote_found(label)}", label, stack[-1][1] if kw == "JOINT" else -1,
                           lineno)
            elif kw == "END":
                if rest.strip().upper() != "SITE":
                    fail(lineno, f"expected 'End Site', found {quote_found(st)}")
                if not in_joint:
                    fail(lineno, "End Site outside a ROOT or JOINT block")
                pending = ("End Site", None, stack[-1][1], lineno)
            elif kw == "OFFSET":
                if not stack:
                    fail(lineno, "OFFSET outside a ROOT, JOINT or End Site block")
                vals = rest.split()
                if len(vals) != 3:
                    fail(lineno, f"OFFSET needs 3 numbers, found {len(vals)}")
                xyz = [_number(v, lineno, name, "OFFSET") for v in vals]
                kind, idx, _ = stack[-1]
                target = offsets if kind == "joint" else end_offsets
                if target[idx] is not None:
                    fail(lineno, "second OFFSET in the same block")
                target[idx] = xyz
            elif kw == "CHANNELS":
                if not in_joint:
                    fail(lineno, "CHANNELS outside a ROOT or JOINT block")
                toks = rest.split()
                if not toks or not toks[0].isdigit():
                    found = quote_found(toks[0]) if toks else "nothing"
                    fail(lineno, f"CHANNELS needs a count, found {found}")
                count = int(toks[0])
                listed = toks[1:]
                if len(listed) != count:
                    fail(lineno, f"CHANNELS declares {count} channels but lists {len(listed)}")
                canon = []
                for c in listed:
                    cc = _CHANNEL_CANON.get(c.upper())
                    if cc is None:
                        fail(lineno, f"unknown channel {quote_found(c)}, expected one of "
                                     f"{' '.join(POSITION_CHANNELS + ROTATION_CHANNELS)}")
                    if cc in canon:
                        fail(lineno, f"channel {cc} listed twice")
                    canon.append(cc)
                j = stack[-1][1]
                if channels[j]:
                    fail(lineno, "second CHANNELS line in the same joint")
                channels[j] = tuple(canon)
            elif st == "}":
                if not stack:
                    fail(lineno, "unbalanced '}' (no open block)")
                kind, idx, opened = stack.pop()
                if (offsets if kind == "joint" else end_offsets)[idx] is None:
                    what = f"joint {quote_found(names[idx])}" if kind == "joint" else "End Site"
                    fail(opened, f"{what} has no OFFSET")
            elif st == "{":
                fail(lineno, "unexpected '{' (expected ROOT, JOINT or End Site before it)")
            else:
                fail(lineno, f"unknown keyword {quote_found(word)}, expected ROOT, JOINT, End Site, OFFSET, "
                             "CHANNELS or '}'")
    if not seen_hierarchy:
        fail(1, "expected HIERARCHY at the start of the file")
    if pending is not None:
        fail(pending[3], f"{pending[0]} is not followed by '{{'")
    if stack:
        kind, idx, opened = stack[-1]
        what = f"joint {quote_found(names[idx])}" if kind == "joint" else "End Site"
        fail(opened, f"unbalanced braces: the block of {what} opened here is not closed before MOTION")
    if not names:
        fail(lineno, "no ROOT in the hierarchy")
    skeleton = Skeleton(tuple(names), parents, offsets, tuple(channels), end_parents,
                        np.array(end_offsets, dtype=np.float64).reshape(-1, 3), units=units, up=up)
    return skeleton, name_line


def _number(tok: str, line: int, name: str, what: str) -> float:
    try:
        v = float(tok)
    except ValueError:
        raise FormatError(name, f"{what}: expected a number, found {quote_found(tok)}", line=line) from None
    if not abs(v) < _MAX_CHANNEL:
        raise FormatError(name, f"{what}: expected a finite number below {_MAX_CHANNEL:g}, found "
                                f"{quote_found(tok)}", line=line)
    return v


def _parse_motion(data: bytes, pos: int, motion_line: int, sk: Skeleton, name: str):
    # Work with offsets into ``data``: slicing a large file's bytes would copy it.
    def skip_blank(pos, line):
        m = _BLANK_RE.match(data, pos)
        return (m.end(), line + _count_lines(m.group(0))) if m else (pos, line)

    pos, line = skip_blank(pos, motion_line)
    m = _FRAMES_RE.match(data, pos)
    if m is None:
        raise FormatError(name, "expected 'Frames: N' after MOTION", line=line)
    try:
        n_frames = int(m.group(1))
    except ValueError:
        n_frames = -1
    if n_frames < 0:
        raise FormatError(name, f"Frames: expected a whole number >= 0, found {quote_found(m.group(1))}",
                          line=line)
    pos, line = skip_blank(m.end(), line + 1)
    m = _FRAME_TIME_RE.match(data, pos)
    if m is None:
        raise FormatError(name, "expected 'Frame Time: SECONDS' after 'Frames:'", line=line)
    tok = m.group(1).decode("utf-8", "surrogateescape")
    try:
        frame_time = float(tok)
    except ValueError:
        frame_time = float("nan")
    # 1 / frame_time must be finite too: a subnormal frame time (1e-320 s) is an infinite frame rate.
    if not (np.isfinite(frame_time) and frame_time > 0 and np.isfinite(1.0 / frame_time)):
        raise FormatError(name, "Frame Time: expected a positive number of seconds, found "
                                f"{quote_found(tok)}",
                          line=line)
    body = memoryview(data)[m.end():]
    first_line = line + 1
    n_ch = sk.n_channels
    expected = n_frames * n_ch
    # A lying header cannot make us allocate: everything below is bounded by the size of the text.
    try:
        values = parse_floats(body)
    except NumberSyntaxError as e:
        raise FormatError(name, f"expected a number, found {quote_found(e.token)}",
                          line=first_line + _count_lines(bytes(body[: e.offset]))) from None
    if values.size != expected:
        text = bytes(body)
        if values.size < expected:
            done = values.size // n_ch if n_ch else 0
            raise FormatError(
                name, f"truncated MOTION: Frames: {n_frames} x {n_ch} channels needs {expected} numbers, "
                      f"found {values.size} (frame {done + 1} incomplete or missing)",
                line=first_line + _count_lines(text.rstrip()))
        raise FormatError(
            name, f"MOTION has more numbers than Frames: {n_frames} x {n_ch} channels = {expected} "
                  f"(found {values.size})",
            line=first_line + _count_lines(text[: _token_offset(text, expected)]))
    bad = np.flatnonzero(~(np.abs(values) < _MAX_CHANNEL))  # NaN and inf included
    if bad.size:
        text = bytes(body)
        raise FormatError(name, f"number out of range (not finite, or {_MAX_CHANNEL:g} or more)",
                          line=first_line + _count_lines(text[: _token_offset(text, int(bad[0]))]))
    return _channels_to_motion(values.reshape(n_frames, n_ch), sk) + (frame_time,)


def _token_offset(body: bytes, k: int) -> int:
    """Byte offset of the k-th whitespace-separated token (error reporting only)."""
    for i, m in enumerate(re.finditer(rb"\S+", body)):
        if i == k:
            return m.start()
    return len(body)


def _channel_columns(channels) -> tuple[dict[str, list], list, list, list]:
    """Column bookkeeping: rotation groups {order: [(joint, cols)]} and position (k, axis, col) triples."""
    groups: dict[str, list] = {}
    pk, pa, pc = [], [], []
    col = 0
    k = 0
    for j, ch in enumerate(channels):
        rcols = [col + i for i, c in enumerate(ch) if c in ROTATION_CHANNELS]
        order = "".join(c[0] for c in ch if c in ROTATION_CHANNELS)
        if order:
            groups.setdefault(order, []).append((j, rcols))
        has_pos = False
        for i, c in enumerate(ch):
            if c in POSITION_CHANNELS:
                pk.append(k)
                pa.append(_AXIS[c[0]])
                pc.append(col + i)
                has_pos = True
        k += has_pos
        col += len(ch)
    return groups, pk, pa, pc


def _is_euler_sequence(order: str) -> bool:
    return len(order) == 3 and order[0] != order[1] and order[1] != order[2]


def _channels_to_motion(values: np.ndarray, sk: Skeleton):
    from mocap.rotations import quat_from_axis_angle, quat_from_euler, quat_identity, quat_mul

    n_frames = values.shape[0]
    rot = np.broadcast_to(quat_identity(), (n_frames, sk.n_joints, 4)).copy()
    groups, pk, pa, pc = _channel_columns(sk.channels)
    for order, items in groups.items():
        joints = [j for j, _ in items]
        angles = values[:, [c for _, c in items]]  # (F, n, len(order)) degrees
        if _is_euler_sequence(order):
            q = quat_from_euler(angles, order, degrees=True)
        else:  # one or two rotation channels (or a repeated axis): compose the elementary rotations
            q = quat_identity((n_frames, len(joints)))
            for i, letter in enumerate(order):
                axis = np.eye(3)[_AXIS[letter]]
                q = quat_mul(q, quat_from_axis_angle(axis, np.deg2rad(angles[..., i])))
        rot[:, joints] = q
    pj = sk.position_joints
    pos = np.broadcast_to(sk.offsets[pj], (n_frames, pj.size, 3)).copy()
    if pk:
        pos[:, pk, pa] = values[:, pc]
    return rot, pos


# ----------------------------------------------------------------------------------------------- writing


def write_bvh(motion: Motion, path: str | os.PathLike, *, order: str | None = None, precision: int = 6,
              units: str = "cm", up: str = "y", overwrite: bool = True) -> Path:
    """Write ``motion`` as BVH in ``units`` with ``up`` vertical, atomically (see `format_bvh`). A motion
    that BVH cannot hold (a channel value of 1e15 or more) is a `MocapError` naming ``path``; nothing is
    written then."""
    try:
        data = format_bvh(motion, order=order, precision=precision, units=units, up=up)
    except _UnwritableError as e:
        raise _WriteError(f"{path}: cannot write this motion as BVH: {e}") from None
    lost = rotation_loss(motion, up=up)  # before writing: nothing after the file is in place can fail
    out = write_bytes_atomic(path, data, overwrite=overwrite)
    if lost:
        import warnings

        name, deg, frame, chans = lost[0]
        more = f" (and {len(lost) - 1} more joints)" if len(lost) > 1 else ""
        warnings.warn(MocapWarning(
            f"{path}: joint {quote_found(name)} has rotation channels {chans or 'none'}, which cannot hold "
            f"its rotation: written up to {deg:.3g} degrees off (frame {frame + 1}){more}"), stacklevel=2)
    return out


LOSS_DEG = 0.01  # rotations written further off than this (joints with fewer than 3 channels) are reported


def rotation_loss(motion: Motion, up: str = "y") -> list[tuple[str, float, int, str]]:
    """Joints whose rotation their BVH rotation channels cannot hold (fewer than three, or none): (name,
    largest angle in degrees between the rotation and what the channels write, its frame, the channels),
    worst first, those above ``LOSS_DEG``. Judged in the written frame (``up``)."""
    from mocap.rotations import quat_angle

    sk = motion.skeleton
    partial = [j for j, ch in enumerate(sk.channels) if sum(c in ROTATION_CHANNELS for c in ch) < 3]
    if not partial or motion.n_frames == 0:
        return []
    m = change_up(motion, up)
    channels = tuple(tuple(c for c in sk.channels[j] if c in ROTATION_CHANNELS) for j in partial)
    sub = Skeleton(tuple(sk.names[j] for j in partial), np.full(len(partial), -1), sk.offsets[partial],
                   channels)
    rot = m.rotations[:, partial]
    values = _motion_to_channels(Motion(sub, rot, np.zeros((m.n_frames, 0, 3)), m.frame_time), channels)
    written = _channels_to_motion(values, sub)[0]  # what a reader gets back from those channels
    err = np.degrees(quat_angle(written, rot))  # (F, partial)
    worst = err.argmax(axis=0)
    out = [(sk.names[j], float(err[f, k]), int(f), " ".join(channels[k]))
           for k, (j, f) in enumerate(zip(partial, worst, strict=True)) if err[f, k] > LOSS_DEG]
    return sorted(out, key=lambda r: -r[1])


class _UnwritableError(ValueError):
    """A motion value that fixed-point BVH text cannot hold."""


class _WriteError(MocapError, ValueError):
    """`write_bvh` on a motion BVH cannot hold: one line for the command line, a ValueError for callers."""


def format_bvh(motion: Motion, *, order: str | None = None, precision: int = 6, units: str = "cm",
               up: str = "y") -> bytes:
    """BVH text of ``motion``.

    Each joint keeps its channel layout; ``order`` (e.g. 'ZXY') replaces the order of every joint that
    has three rotation channels. Euler angles are continuous over time (of the equivalent triples, the
    one closest to the previous frame: no jump over 180 degrees), written with ``precision`` decimals.
    Joints are written depth first. Output is deterministic.
    """
    if not 0 <= int(precision) <= 12:
        raise ValueError(f"precision must be between 0 and 12 decimals, not {precision}")
    m = change_up(change_units(motion, units), up)
    sk = m.skeleton
    channels = sk.channels if order is None else _reorder(sk.channels, order)
    dfs = _depth_first(sk)
    # Columns follow the depth-first joint order of the written hierarchy.
    values = _motion_to_channels(m, channels)
    col_start = np.concatenate([[0], np.cumsum([len(c) for c in channels])])
    cols = np.concatenate([np.arange(col_start[j], col_start[j + 1]) for j in dfs]) if dfs else []
    values = values[:, cols]
    bad = ~(np.abs(values) < _MAX_CHANNEL)
    if bad.any():
        f, c = (int(i[0]) for i in np.nonzero(bad))
        j = int(np.searchsorted(np.cumsum([len(channels[k]) for k in dfs]), c, side="right"))
        ch = channels[dfs[j]][c - int(sum(len(channels[k]) for k in dfs[:j]))]
        raise _UnwritableError(f"{ch} of joint {quote_found(sk.names[dfs[j]])} at frame {f + 1} is "
                               f"{values[f, c]:.6g} {units}, expected a finite value below {_MAX_CHANNEL:g}")
    header = _format_hierarchy(sk, channels, dfs, min(int(precision) + 4, 12))
    motion_head = f"MOTION\nFrames: {m.n_frames}\nFrame Time: {m.frame_time!r}\n"
    if values.shape[1] == 0:
        body = b"\n" * m.n_frames
    else:
        body = format_fixed_rows(values, int(precision))
    return header.encode("utf-8") + motion_head.encode("ascii") + body


def channel_values(motion: Motion, *, order: str | None = None, units: str = "cm",
                   up: str = "y") -> tuple[tuple[tuple[str, ...], ...], np.ndarray]:
    """(channels, values): every joint's channel names (joint index order; ``order`` as in `format_bvh`)
    and the (F, C) values the MOTION section of `format_bvh` holds for them, joint after joint in index
    order (the file has the same columns, joints depth first): positions in ``units`` with ``up`` the
    vertical axis, rotations in degrees, continuous over time."""
    m = change_up(change_units(motion, units), up)
    channels = m.skeleton.channels if order is None else _reorder(m.skeleton.channels, order)
    return channels, _motion_to_channels(m, channels)


def _reorder(channels, order: str):
    seq = order.upper()
    if not _is_euler_sequence(seq) or set(seq) != {"X", "Y", "Z"}:
        raise ValueError(f"rotation order must be a permutation of XYZ such as ZXY, not {order!r}")
    out = []
    for ch in channels:
        rot = [c for c in ch if c in ROTATION_CHANNELS]
        if len(rot) == 3:
            new = iter(f"{a}rotation" for a in seq)
            ch = tuple(next(new) if c in ROTATION_CHANNELS else c for c in ch)
        out.append(tuple(ch))
    return tuple(out)


def _depth_first(sk: Skeleton) -> list[int]:
    children: list[list[int]] = [[] for _ in range(sk.n_joints)]
    for j, p in enumerate(sk.parents):
        if p >= 0:
            children[p].append(j)
    order: list[int] = []
    stack = [int(r) for r in sk.roots[::-1]]
    while stack:
        j = stack.pop()
        order.append(j)
        stack.extend(children[j][::-1])
    return order


def _motion_to_channels(m: Motion, channels) -> np.ndarray:
    from mocap.rotations import quat_to_euler, quat_to_euler_continuous

    values = np.zeros((m.n_frames, sum(len(c) for c in channels)))
    groups, pk, pa, pc = _channel_columns(channels)
    for order, items in groups.items():
        joints = [j for j, _ in items]
        cols = [c for _, c in items]
        q = m.rotations[:, joints]
        if _is_euler_sequence(order):
            angles = quat_to_euler_continuous(q, order, axis=0, degrees=True)
        elif len(order) == 2:
            # Project onto the two channels: decompose with the third axis last, on the branch whose third
            # angle is near 0 (not 180), drop it, then unwrap by whole turns.
            third = ({"X", "Y", "Z"} - set(order)).pop()
            a = quat_to_euler(q, order + third, degrees=True)
            alt = np.abs(a[..., 2]) > 90.0
            two = np.stack([np.where(alt, a[..., 0] + 180.0, a[..., 0]),
                            np.where(alt, 180.0 - a[..., 1], a[..., 1])], axis=-1)
            angles = np.unwrap(two, period=360.0, axis=0)
        else:
            angles = np.empty(q.shape[:-1] + (len(order),))
            for i, letter in enumerate(order):  # one channel: the twist about that axis
                a = _AXIS[letter]
                twist = np.rad2deg(2.0 * np.arctan2(q[..., 1 + a], q[..., 0]))
                angles[..., i] = np.unwrap(twist, period=360.0, axis=0)
        values[:, np.asarray(cols)] = angles
    if pk:
        values[:, pc] = m.positions[:, pk, pa]
    return values


def _fmt_length(x: float, decimals: int) -> str:
    # Offsets: more decimals than the channels (they add up along chains), trailing zeros trimmed, no
    # exponent (some BVH readers cannot parse one); rounding hides unit-conversion noise (93.92410000000004).
    s = format_fixed(float(x), decimals)
    if "." in s:
        s = s.rstrip("0").rstrip(".")
    return "0" if s in ("", "-0") else s


def _format_hierarchy(sk: Skeleton, channels, dfs: list[int], decimals: int) -> str:
    out = ["HIERARCHY"]
    ends_of: list[list[int]] = [[] for _ in range(sk.n_joints)]
    for e, j in enumerate(sk.end_parents):
        ends_of[j].append(e)
    depth = sk.depth
    open_stack: list[int] = []

    def close_until(d):
        while open_stack and depth[open_stack[-1]] >= d:
            j = open_stack.pop()
            ind = "\t" * int(depth[j])
            for e in ends_of[j]:
                off = " ".join(_fmt_length(v, decimals) for v in sk.end_offsets[e])
                out.extend([f"{ind}\tEnd Site", f"{ind}\t{{", f"{ind}\t\tOFFSET {off}", f"{ind}\t}}"])
            out.append(f"{ind}}}")

    for j in dfs:
        d = int(depth[j])
        close_until(d)
        ind = "\t" * d
        kw = "ROOT" if sk.parents[j] < 0 else "JOINT"
        out.append(f"{ind}{kw} {sk.names[j]}")
        out.append(f"{ind}{{")
        out.append(f"{ind}\tOFFSET {' '.join(_fmt_length(v, decimals) for v in sk.offsets[j])}")
        if channels[j]:
            out.append(f"{ind}\tCHANNELS {len(channels[j])} {' '.join(channels[j])}")
        open_stack.append(j)
    close_until(0)
    return "\n".join(out) + "\n"

"""Edit scripts: a TOML file with a list of ``[[op]]`` tables applied in order to one motion.

Each table has ``name`` (the operation: cut, copy, paste, concat, loop, speed, resample, timewarp, reverse,
rotate, translate, scale, mirror, warp, filter) and that operation's options under their command-line names
(``clip_start`` or ``clip-start`` for ``--clip-start``). Times are integers (frames) or strings (``"120"``,
``"2.5s"``); numbers are TOML numbers; flags are booleans; repeatable options (``key``, ``rotation``,
``pair``, ...) and ``clips`` are arrays of strings (a single string is accepted); vectors are ``[x, y, z]``
or ``"x,y,z"``. File names are relative to the script's folder. See ``docs/editing.md``.
"""

from __future__ import annotations

import tomllib
from pathlib import Path

from mocap.edit.ops import OPS, Context, apply_op
from mocap.errors import FormatError, MocapError, UsageError
from mocap.io._numparse import quote_found

__all__ = ["load_script", "run_script"]


def load_script(path) -> list[tuple[str, dict]]:
    """[(operation name, options)] of an edit script, checked against the operations' options."""
    path = Path(path)
    try:
        raw = path.read_bytes()
    except OSError as e:
        raise MocapError(f"{path}: cannot read ({e.strerror or e})") from None
    bom = 3 if raw.startswith(b"\xef\xbb\xbf") else 0  # a byte order mark is accepted
    try:
        text = raw[bom:].decode("utf-8")
    except UnicodeDecodeError as e:
        at = bom + e.start
        raise FormatError(str(path), f"not UTF-8 text (byte {at}: {quote_found(raw[at:at + 4])})",
                          raw.count(b"\n", 0, at) + 1) from None
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        raise UsageError(f"{path}: not a valid TOML file ({e})") from None
    extra = sorted(set(data) - {"op"})
    if extra:
        raise UsageError(f"{path}: unknown top-level key {extra[0]!r}; an edit script is a list of [[op]] "
                         "tables")
    ops = data.get("op")
    if not isinstance(ops, list) or not ops or not all(isinstance(t, dict) for t in ops):
        raise UsageError(f"{path}: no operations; write one [[op]] table per operation, with name = "
                         "\"cut\" and so on")
    out = []
    for i, table in enumerate(ops, 1):
        table = {k.replace("-", "_"): v for k, v in table.items()}
        name = table.pop("name", None)
        if name not in OPS:
            raise UsageError(f"{path}: op {i}: name must be one of {', '.join(OPS)}, not {name!r}")
        allowed = {o.name for o in OPS[name].options}
        unknown = sorted(set(table) - allowed)
        if unknown:
            raise UsageError(f"{path}: op {i} ({name}): unknown option {unknown[0]!r}; allowed: "
                             f"{', '.join(sorted(allowed)) or 'none'}")
        out.append((name, table))
    return out


def run_script(motion, path, read, bvh_units: str = "cm", bvh_up: str = "y"):
    """``motion`` after every operation of the script at ``path``; ``read(path) -> Motion`` reads the
    clip and pose files it names. Errors name the script and the operation."""
    path = Path(path)
    steps = load_script(path)
    ctx = Context(read=read, base=path.parent, bvh_units=bvh_units, bvh_up=bvh_up)
    for i, (name, values) in enumerate(steps, 1):
        try:
            motion = apply_op(name, motion, values, ctx)
        except UsageError as e:
            raise UsageError(f"{path}: op {i} ({name}): {e}") from None
        except MocapError as e:
            raise MocapError(f"{path}: op {i} ({name}): {e}") from None
    return motion

"""``mocap edit``: post-processing of BVH files, one operation per call or a TOML script of them.

    mocap edit OP IN.bvh -o OUT.bvh [options]      (OP: cut, copy, paste, concat, loop, speed, resample,
                                                    timewarp, reverse, rotate, translate, scale, mirror,
                                                    warp, filter; 'mocap edit OP --help' for its options)
    mocap edit IN.bvh -o OUT.bvh --script edits.toml
    mocap edit filter IN.trc|IN.c3d -o OUT.trc|OUT.c3d [--method ...]   (marker trajectories: filtered per
                                                    contiguous run, gaps kept)

The operation parsers are built only when ``edit`` runs, so ``mocap --help`` stays fast.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from mocap.errors import UsageError

_UNITS = ("m", "dm", "cm", "mm", "in", "ft")
_MARKER_SUFFIXES = (".trc", ".c3d")
_MARKER_OPS = ("filter",)  # the operations that take marker files


def _is_marker_file(path) -> bool:
    return Path(path).suffix.lower() in _MARKER_SUFFIXES
_POSITIONAL = {"speed": "factor", "resample": "fps"}  # the 'speed FACTOR', 'resample FPS'


class _Parser(argparse.ArgumentParser):
    """argparse that reports usage errors as one line (and exits 2)."""

    def error(self, message):  # noqa: D401 - argparse API
        raise UsageError(f"{self.prog}: {message} (see '{self.prog} --help')")


def register(sub) -> None:
    from mocap.edit.ops import OPS

    ops = "\n".join(f"  {name:<10} {op.help}" for name, op in OPS.items())
    p = sub.add_parser(
        "edit", help="edit BVH motions: cut, join, retime, move, mirror, warp, filter",
        usage="mocap edit OP IN.bvh -o OUT.bvh [options]\n"
              "       mocap edit IN.bvh -o OUT.bvh --script EDITS.toml\n"
              "       mocap edit filter IN.trc|IN.c3d -o OUT.trc|OUT.c3d [options]",
        description="Post-process a BVH motion with one operation, or with a TOML script of operations "
                    "applied in order. Times are frames (120) or seconds (2.5s); ranges are inclusive; "
                    "lengths are metres, Z-up. The input is never modified; an existing output is kept "
                    "unless --force. Marker files (.trc, .c3d) take 'filter' (butterworth, savgol, gaussian, "
                    "median), applied to each marker's contiguous runs: gaps are never bridged.",
        epilog=f"operations:\n{ops}\n\n'mocap edit OP --help' lists an operation's options; docs/editing.md "
               "describes them and the script format.",
        formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("target", metavar="OP|IN", help="an operation, or the input file with --script")
    p.add_argument("rest", nargs=argparse.REMAINDER, help=argparse.SUPPRESS)
    p.set_defaults(run=run_edit)


def _common(p) -> None:
    p.add_argument("-o", "--output", required=True, metavar="OUT.bvh", help="BVH file to write")
    p.add_argument("--force", action="store_true", help="overwrite OUT if it exists")
    p.add_argument("--precision", type=int, default=6, help="decimals of the channel values (default 6)")
    p.add_argument("--bvh-units", choices=_UNITS, default="cm", help="length unit of the files (default cm)")
    p.add_argument("--bvh-up", choices=("y", "z"), default="y", help="up axis of the files (default y)")
    p.add_argument("--units", choices=("mm", "cm", "m", "in"),
                   help="marker files: length unit of OUT (default: IN's; TRC stores mm, cm or m)")
    p.add_argument("--marker-up", choices=("y", "z"),
                   help="marker files: up axis of IN and OUT (default: y for .trc, as OpenSim writes "
                        "it; z for .c3d)")


def _op_parser(name: str):
    from mocap.edit.ops import OPS, option_flag

    op = OPS[name]
    p = _Parser(prog=f"mocap edit {name}", description=op.help[:1].upper() + op.help[1:] + ".")
    if name in _MARKER_OPS:
        p.add_argument("input", metavar="IN", help="BVH file, or marker file (.trc, .c3d), to edit (never "
                                                   "modified)")
    else:
        p.add_argument("input", metavar="IN.bvh", help="BVH file to edit (never modified)")
    if name in _POSITIONAL:  # 'mocap edit speed IN 2' as well as '--factor 2'
        key = _POSITIONAL[name]
        p.add_argument("positional", nargs="?", metavar=key.upper(), help=f"same as --{key}")
    for o in op.options:
        text = o.help
        if o.choices and "default" not in o.help:
            text += f" (choices: {', '.join(o.choices)})"
        if o.kind == "paths":
            p.add_argument(o.name, nargs="+", metavar=o.metavar, help=text)
        elif o.kind == "flag":
            p.add_argument(option_flag(o.name), dest=o.name, action="store_true", default=None, help=text)
        else:
            p.add_argument(option_flag(o.name), dest=o.name, action="append" if o.repeat else "store",
                           metavar=o.metavar or o.name.upper(), help=text)
    _common(p)
    return p, op


def _script_parser():
    p = _Parser(prog="mocap edit", description="Apply the operations of a TOML edit script in order.")
    p.add_argument("input", metavar="IN.bvh", help="BVH file to edit (never modified)")
    p.add_argument("--script", required=True, metavar="EDITS.toml", help="the edit script")
    _common(p)
    return p


def run_edit(args) -> int:
    from mocap.edit.ops import OPS

    if args.target in OPS:
        p, op = _op_parser(args.target)
        a = p.parse_args(args.rest)
        values = {o.name: getattr(a, o.name) for o in op.options}
        if getattr(a, "positional", None) is not None:
            key = _POSITIONAL[args.target]
            if values.get(key) is not None:
                raise UsageError(f"mocap edit {args.target}: give {key.upper()} or --{key}, not both")
            values[key] = a.positional
        inputs = [Path(a.input)] + [Path(p) for p in _named_files(values)]
        if _is_marker_file(a.input) or _is_marker_file(a.output):
            _check_paths(a, inputs)
            return _edit_markers(op, a, values)
    else:
        if args.target.startswith("-") or not any(a == "--script" or a.startswith("--script=")
                                                  for a in args.rest):
            raise UsageError(f"mocap edit: the first argument must be an operation ({', '.join(OPS)}) or "
                             "the input file of 'mocap edit IN -o OUT --script EDITS.toml', not "
                             f"{args.target!r}")
        a = _script_parser().parse_args([args.target] + args.rest)
        op, values, inputs = None, None, [Path(a.input), Path(a.script)]
        from mocap.edit.script import load_script

        base = Path(a.script).parent
        for _, step in load_script(a.script):
            inputs += [base / p for p in _named_files(step)]
    _check_paths(a, inputs)
    if _is_marker_file(a.input) or _is_marker_file(a.output):
        raise UsageError("mocap edit --script works on BVH motions; marker files (.trc, .c3d) take "
                         "'mocap edit filter IN -o OUT'")
    if a.units is not None or a.marker_up is not None:
        raise UsageError("--units and --marker-up apply to marker files (.trc, .c3d); BVH files take "
                         "--bvh-units and --bvh-up")

    from mocap.edit.ops import Context, apply_op
    from mocap.io.atomic import check_output_path
    from mocap.io.bvh import read_bvh, write_bvh

    if not 0 <= a.precision <= 12:
        raise UsageError(f"--precision must be between 0 and 12, not {a.precision}")
    check_output_path(a.output, overwrite=a.force)  # fail before the work if the output is not allowed

    def read(path):
        return read_bvh(path, units=a.bvh_units, up=a.bvh_up)

    motion = read(a.input)
    if op is not None:
        motion = apply_op(op.name, motion, values, Context(read=read, bvh_units=a.bvh_units, bvh_up=a.bvh_up))
    else:
        from mocap.edit.script import run_script

        motion = run_script(motion, a.script, read, bvh_units=a.bvh_units, bvh_up=a.bvh_up)
    write_bvh(motion, a.output, precision=a.precision, units=a.bvh_units, up=a.bvh_up, overwrite=a.force)
    print(f"wrote {a.output} ({motion.n_frames} frames at {motion.fps:.6g} fps, {motion.skeleton.n_joints} "
          f"joints)", file=sys.stderr)
    return 0


def _named_files(values: dict) -> list[str]:
    """The files an operation's options name (clips and pose files), as written."""
    files = []
    clips = values.get("clips") or []
    files += [clips] if isinstance(clips, str) else [c for c in clips if isinstance(c, str)]
    if isinstance(values.get("clip"), str):
        files.append(values["clip"])
    poses = values.get("pose") or []
    for spec in [poses] if isinstance(poses, str) else poses:
        if isinstance(spec, str):
            rest = spec.partition("=")[2]
            files.append(rest.rpartition("@")[0] or rest)
    return [f for f in files if f]


def _check_paths(a, inputs) -> None:
    dst = Path(a.output)
    if dst.exists():
        for src in inputs:
            if src.exists() and dst.resolve() == src.resolve():
                raise UsageError(f"-o/--output is the same file as the input {src}; inputs are never "
                                 "modified")


def _edit_markers(op, a, values: dict) -> int:
    """A marker-file edit: read IN (.trc or .c3d), apply the operation, write OUT (.trc or .c3d)."""
    from mocap.edit.markers import filter_marker_take
    from mocap.io.atomic import check_output_path
    from mocap.io.markers_file import marker_format, read_markers_info, write_markers

    if not (_is_marker_file(a.input) and _is_marker_file(a.output)):
        raise UsageError(f"mocap edit {op.name}: marker files are written as marker files (.trc, .c3d); "
                         f"got {Path(a.input).name} -> {Path(a.output).name}")
    if op.name not in _MARKER_OPS:
        raise UsageError(f"mocap edit {op.name} works on BVH motions; marker files (.trc, .c3d) take "
                         f"{', '.join(_MARKER_OPS)}")
    check_output_path(a.output, overwrite=a.force)  # fail before the work if the output is not allowed
    take, stored = read_markers_info(a.input, up=a.marker_up)
    take = filter_marker_take(take, values)
    units = a.units or stored["units"]
    if marker_format(a.output) == "trc" and units == "in":
        if a.units is not None:
            raise UsageError("--units in: TRC files store m, cm or mm")
        units = "mm"
    write_markers(a.output, take, units=units, up=a.marker_up, overwrite=a.force)
    print(f"wrote {a.output} ({take.n_markers} markers, {take.n_frames} frames at {take.rate:.6g} Hz, "
          f"{units})", file=sys.stderr)
    return 0

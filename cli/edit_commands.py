"""``mocap edit``: post-processing of BVH files, one operation per call or a TOML script of them.

    mocap edit OP IN.bvh -o OUT.bvh [options]      (OP: cut, copy, paste, concat, loop, speed, resample,
                                                    timewarp, reverse, rotate, translate, scale, mirror,
                                                    warp, filter; 'mocap edit OP --help' for its options)
    mocap edit IN.bvh -o OUT.bvh --script edits.toml

The operation parsers are built only when ``edit`` runs, so ``mocap --help`` stays fast.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from mocap.errors import UsageError

_UNITS = ("m", "dm", "cm", "mm", "in", "ft")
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
              "       mocap edit IN.bvh -o OUT.bvh --script EDITS.toml",
        description="Post-process a BVH motion with one operation, or with a TOML script of operations "
                    "applied in order. Times are frames (120) or seconds (2.5s); ranges are inclusive; "
                    "lengths are metres, Z-up. The input is never modified; an existing output is kept "
                    "unless --force.",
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


def _op_parser(name: str):
    from mocap.edit.ops import OPS, option_flag

    op = OPS[name]
    p = _Parser(prog=f"mocap edit {name}", description=op.help[:1].upper() + op.help[1:] + ".")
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

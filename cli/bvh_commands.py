"""``mocap info`` and ``mocap convert``: inspect and rewrite BVH files."""

from __future__ import annotations

import json
import sys
from pathlib import Path

from mocap.errors import UsageError

_UNITS = ("m", "dm", "cm", "mm", "in", "ft")


def register(sub) -> None:
    p = sub.add_parser("info", help="summarise a BVH file (joints, channels, frames, rate, extent)",
                       description="Summarise a BVH file: joints, degrees of freedom, frames, rate, "
                                   "duration and the extent of the motion (metres, Z-up).")
    p.add_argument("file", help="BVH file")
    p.add_argument("--json", action="store_true", help="print one JSON object instead of text")
    _add_input_frame(p)
    p.set_defaults(run=run_info)

    p = sub.add_parser("convert", help="rewrite a BVH file (rotation order, scale, up axis, precision)",
                       description="Read a BVH file and write it again: continuous Euler angles, chosen "
                                   "rotation order, lengths scaled, up axis converted.")
    p.add_argument("input", help="BVH file to read (never modified)")
    p.add_argument("output", help="BVH file to write")
    p.add_argument("--order", help="rotation order for joints with 3 rotation channels, e.g. ZXY "
                                   "(default: keep each joint's)")
    p.add_argument("--scale", type=float, default=1.0, help="multiply all lengths by this factor")
    p.add_argument("--up", choices=("y", "z"), help="up axis of the output (default: the input's)")
    p.add_argument("--precision", type=int, default=6, help="decimals of the channel values (default 6)")
    p.add_argument("--force", action="store_true", help="overwrite OUTPUT if it exists")
    _add_input_frame(p)
    p.set_defaults(run=run_convert)


def _add_input_frame(p) -> None:
    p.add_argument("--bvh-units", choices=_UNITS, default="cm", help="length unit of the file (default cm)")
    p.add_argument("--bvh-up", choices=("y", "z"), default="y", help="up axis of the file (default y)")


def _read(args, path):
    from mocap.io.bvh import read_bvh

    return read_bvh(path, units=args.bvh_units, up=args.bvh_up)


def run_info(args) -> int:
    import numpy as np

    motion = _read(args, args.file)
    sk = motion.skeleton
    world = motion.world_positions()
    if world.size:
        lo, hi = world.reshape(-1, 3).min(axis=0), world.reshape(-1, 3).max(axis=0)
    else:
        lo = hi = np.full(3, np.nan)
    info = {
        "file": str(args.file),
        "joints": sk.n_joints,
        "roots": [sk.names[r] for r in sk.roots],
        "end_sites": len(sk.end_parents),
        "channels": sk.n_channels,
        "position_channels": sum(len(sk.position_axes(j)) for j in range(sk.n_joints)),
        "rotation_orders": sorted({sk.rotation_order(j) for j in range(sk.n_joints)} - {""}),
        "frames": motion.n_frames,
        "frame_time_s": motion.frame_time,
        "fps": motion.fps,
        "duration_s": motion.duration,
        "extent_m": None if not world.size else {"min": [float(v) for v in lo], "max": [float(v) for v in hi],
                                                 "size": [float(v) for v in hi - lo]},
        "axes": "Z-up, metres (converted from the file's "
                f"{args.bvh_units}, {args.bvh_up.upper()}-up)",
    }
    if args.json:
        print(json.dumps(info, indent=2))
        return 0
    e = info["extent_m"] or {"min": [np.nan] * 3, "max": [np.nan] * 3, "size": [np.nan] * 3}
    rows = [
        ("file", info["file"]),
        ("joints", f"{sk.n_joints} ({len(sk.roots)} root: {', '.join(info['roots'])}), "
                   f"{info['end_sites']} end sites"),
        ("channels", f"{sk.n_channels} degrees of freedom ({info['position_channels']} position), "
                     f"rotation order {', '.join(info['rotation_orders']) or 'none'}"),
        ("frames", f"{motion.n_frames} at {motion.fps:.10g} fps (frame time {motion.frame_time!r} s)"),
        ("duration", f"{motion.duration:.4f} s"),
        ("extent", "  ".join(f"{a} {e['min'][i]:+.3f}..{e['max'][i]:+.3f}" for i, a in enumerate("xyz"))
         + " m (Z-up)"),
        ("size", " x ".join(f"{v:.3f}" for v in e["size"]) + " m"),
    ]
    for k, v in rows:
        print(f"{k:<9} {v}")
    return 0


def run_convert(args) -> int:
    from mocap.io.atomic import check_output_path
    from mocap.io.bvh import write_bvh
    from mocap.motion import scale_lengths

    src, dst = Path(args.input), Path(args.output)
    if dst.exists() and src.exists() and dst.resolve() == src.resolve():
        raise UsageError("OUTPUT is the same file as INPUT; inputs are never modified")
    if not 0 <= args.precision <= 12:
        raise UsageError(f"--precision must be between 0 and 12, not {args.precision}")
    if not (args.scale > 0 and args.scale < float("inf")):
        raise UsageError(f"--scale must be a positive number, not {args.scale}")
    if args.order is not None:
        o = args.order.upper()
        if sorted(o) != ["X", "Y", "Z"]:
            raise UsageError(f"--order must be a permutation of XYZ such as ZXY, not {args.order!r}")
    check_output_path(dst, overwrite=args.force)  # fail before the work if the output is not allowed
    motion = _read(args, src)
    if args.scale != 1.0:
        motion = scale_lengths(motion, args.scale)
    write_bvh(motion, dst, order=args.order, precision=args.precision, units=args.bvh_units,
              up=args.up or args.bvh_up, overwrite=args.force)
    print(f"wrote {dst} ({motion.n_frames} frames, {motion.skeleton.n_joints} joints)", file=sys.stderr)
    return 0

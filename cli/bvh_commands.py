"""``mocap info`` and ``mocap convert``: inspect and rewrite BVH files and marker files (.trc, .c3d)."""

from __future__ import annotations

import json
import sys
from pathlib import Path

from mocap.errors import UsageError

_UNITS = ("m", "dm", "cm", "mm", "in", "ft")
_MARKER_UNITS = ("mm", "cm", "m", "in")
_MARKER_SUFFIXES = (".trc", ".c3d")


def _is_marker_file(path) -> bool:
    return Path(path).suffix.lower() in _MARKER_SUFFIXES


def register(sub) -> None:
    p = sub.add_parser("info", help="summarise a BVH or marker file (.trc, .c3d)",
                       description="Summarise a BVH file (joints, degrees of freedom, frames, rate, "
                                   "duration, the extent of the motion in metres, Z-up) or a marker file, "
                                   ".trc or .c3d (markers, frames, rate, units as stored, duration, gaps "
                                   "per marker).")
    p.add_argument("file", help="BVH, TRC or C3D file")
    p.add_argument("--json", action="store_true", help="print one JSON object instead of text")
    _add_input_frame(p)
    p.set_defaults(run=run_info)

    p = sub.add_parser("convert", help="rewrite a BVH file, or convert marker files (TRC <-> C3D)",
                       description="Read a BVH file and write it again: continuous Euler angles, chosen "
                                   "rotation order, lengths scaled, up axis converted. Or read a marker "
                                   "file (.trc, .c3d) and write it as .trc or .c3d: units (--units) and up "
                                   "axis (--up) of the output chosen.")
    p.add_argument("input", help="BVH, TRC or C3D file to read (never modified)")
    p.add_argument("output", help="file to write (BVH for BVH input; .trc or .c3d for marker input)")
    p.add_argument("--order", help="rotation order for joints with 3 rotation channels, e.g. ZXY "
                                   "(default: keep each joint's)")
    p.add_argument("--scale", type=float, default=1.0, help="multiply all lengths by this factor")
    p.add_argument("--up", choices=("y", "z"), help="up axis of the output (default: the input's)")
    p.add_argument("--precision", type=int, default=6, help="decimals of the channel values (default 6)")
    p.add_argument("--units", choices=_MARKER_UNITS,
                   help="marker files: length unit of the output (default: the input's, mm if TRC cannot "
                        "store it)")
    p.add_argument("--force", action="store_true", help="overwrite OUTPUT if it exists")
    _add_input_frame(p)
    p.set_defaults(run=run_convert)


def _add_input_frame(p) -> None:
    p.add_argument("--bvh-units", choices=_UNITS, default="cm", help="length unit of the file (default cm)")
    p.add_argument("--bvh-up", choices=("y", "z"), default="y", help="up axis of the file (default y)")
    p.add_argument("--marker-up", choices=("y", "z"),
                   help="up axis of an input marker file (default: y for .trc, as OpenSim writes it; z for "
                        ".c3d)")


def _read(args, path):
    from mocap.io.bvh import read_bvh

    return read_bvh(path, units=args.bvh_units, up=args.bvh_up)


def run_info(args) -> int:
    import numpy as np

    if _is_marker_file(args.file):
        return _marker_info(args)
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
    if _is_marker_file(src) or _is_marker_file(dst):
        return _marker_convert(args, src, dst)
    if args.units is not None:
        raise UsageError("--units applies to marker files (.trc, .c3d); for BVH use --scale")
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


def _gap_runs(missing):
    """(M,) number of gaps (runs of missing frames) and (M,) longest gap, per marker; no loop over frames."""
    import numpy as np

    f, m = missing.shape
    if f == 0:
        return np.zeros(m, np.int64), np.zeros(m, np.int64)
    pad = np.zeros((1, m), bool)
    d = np.diff(np.concatenate([pad, missing, pad]).astype(np.int8), axis=0)
    starts_f, starts_m = np.nonzero(d == 1)
    ends_f, ends_m = np.nonzero(d == -1)
    order_s, order_e = np.lexsort((starts_f, starts_m)), np.lexsort((ends_f, ends_m))
    lengths = ends_f[order_e] - starts_f[order_s]
    marker = starts_m[order_s]
    count = np.bincount(marker, minlength=m)
    longest = np.zeros(m, np.int64)
    np.maximum.at(longest, marker, lengths)
    return count, longest


def _marker_info(args) -> int:
    import numpy as np

    from mocap.io.markers_file import read_markers_info

    markers, stored = read_markers_info(args.file, up=args.marker_up)
    vis = markers.visible()
    missing = ~vis
    gaps, longest = _gap_runs(missing)
    f, m = markers.n_frames, markers.n_markers
    per_marker = [
        {"name": n, "missing_frames": int(missing[:, i].sum()), "gaps": int(gaps[i]),
         "longest_gap": int(longest[i])}
        for i, n in enumerate(markers.names)
    ]
    pos = markers.positions[vis]
    extent = None if not pos.size else {"min": [float(v) for v in pos.min(axis=0)],
                                        "max": [float(v) for v in pos.max(axis=0)]}
    info = {
        "file": str(args.file),
        "format": stored["format"],
        "markers": m,
        "frames": f,
        "rate_hz": markers.rate,
        "first_frame": int(markers.frames[0]) if f else None,
        "duration_s": f / markers.rate,
        "units": stored["units"],
        "up": stored["up"],
        "visible_fraction": float(vis.mean()) if vis.size else None,
        "residual_rms_m": (None if markers.residuals is None or not np.isfinite(markers.residuals).any()
                           else float(np.sqrt(np.nanmean(markers.residuals ** 2)))),
        "extent_m": extent,
        "gaps": per_marker,
        "stored": {k: v for k, v in stored.items() if k not in ("format", "units", "up")},
        "axes": f"Z-up, metres (converted from the file's {stored['units']}, {stored['up'].upper()}-up)",
    }
    if args.json:
        print(json.dumps(info, indent=2))
        return 0
    s = info["stored"]
    detail = ("" if "processor" not in s else
              f" ({s['processor']}, {s['storage']} storage, scale {s['scale']:g})")
    rows = [
        ("file", info["file"]),
        ("format", info["format"].upper() + detail),
        ("markers", str(m)),
        ("frames", f"{f} at {markers.rate:.10g} Hz" + (f", first frame {info['first_frame']}" if f else "")),
        ("duration", f"{info['duration_s']:.4f} s"),
        ("units", f"{info['units']} as stored, {info['up'].upper()}-up (shown in metres, Z-up)"),
        ("visible", "-" if info["visible_fraction"] is None else f"{100 * info['visible_fraction']:.2f} % of "
                                                                 "marker-frames"),
    ]
    if info["residual_rms_m"] is not None:
        rows.append(("residual", f"{1000 * info['residual_rms_m']:.3f} mm RMS"))
    if extent:
        rows.append(("extent", "  ".join(f"{a} {extent['min'][i]:+.3f}..{extent['max'][i]:+.3f}"
                                         for i, a in enumerate("xyz")) + " m (Z-up)"))
    for k, v in rows:
        print(f"{k:<9} {v}")
    if m:
        width = max(6, max(len(n) for n in markers.names))
        print(f"\n{'marker':<{width}}  missing  gaps  longest gap (frames)")
        for g in per_marker:
            print(f"{g['name']:<{width}}  {g['missing_frames']:>7}  {g['gaps']:>4}  {g['longest_gap']:>7}")
    return 0


def _marker_convert(args, src: Path, dst: Path) -> int:
    from mocap.io.atomic import check_output_path
    from mocap.io.markers_file import marker_format, read_markers_info, write_markers

    if not (_is_marker_file(src) and _is_marker_file(dst)):
        raise UsageError(f"convert: marker files convert to marker files (.trc, .c3d), not {src.name} to "
                         f"{dst.name}")
    if args.order is not None or args.scale != 1.0:
        raise UsageError("--order and --scale apply to BVH files; marker files take --units and --up")
    out_fmt = marker_format(dst)
    check_output_path(dst, overwrite=args.force)  # fail before the work if the output is not allowed
    markers, stored = read_markers_info(src, up=args.marker_up)
    units = args.units
    if units is None:
        units = stored["units"] if not (out_fmt == "trc" and stored["units"] == "in") else "mm"
    if out_fmt == "trc" and units == "in":
        raise UsageError("--units in: TRC files store m, cm or mm")
    if out_fmt == "c3d" and markers.n_frames > 1:
        import numpy as np

        if not (np.diff(markers.frames) == 1).all():
            raise UsageError(f"{src}: frame numbers are not consecutive; C3D stores a first frame and a rate")
    write_markers(dst, markers, units=units, up=args.up, overwrite=args.force)
    up = args.up or ("y" if out_fmt == "trc" else "z")
    print(f"wrote {dst} ({markers.n_markers} markers, {markers.n_frames} frames at {markers.rate:.6g} Hz, "
          f"{units}, {up.upper()}-up)", file=sys.stderr)
    return 0

"""``mocap calibrate``: camera calibration from board images, a floor board and a wand wave.

    mocap calibrate IMAGES_DIR --board SPEC -o calibration.toml [--floor DIR] [--wand CSV --wand-spacing ...]
    mocap calibrate SESSION [-o FILE]            (everything from session.toml's [calibration] table)
    mocap calibrate --check calibration.toml     (re-read a file and print its summary)
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

from mocap.errors import UsageError


def register(sub) -> None:
    p = sub.add_parser(
        "calibrate", help="calibrate cameras from board images, a floor board and a wand",
        description="Calibrate cameras: intrinsics from ChArUco or checkerboard images (one folder or video "
                    "per camera), extrinsics by bundle adjustment of shared board views and/or a wand wave, "
                    "world frame from a board on the floor. Writes the anipose/Pose2Sim calibration TOML. "
                    "With a session folder, every input comes from its session.toml. "
                    "See docs/calibration.md.")
    p.add_argument("input", nargs="?", metavar="IMAGES_DIR|SESSION",
                   help="folder of per-camera image folders (or videos), or a session folder (omit it for a "
                        "wand alone, with --intrinsics)")
    p.add_argument("-o", "--output", metavar="FILE", help="calibration TOML to write (default for a session: "
                                                          "SESSION/output/calibration.toml)")
    p.add_argument("--board", metavar="SPEC", help="checkerboard:COLSxROWS:SQUARE or "
                                                   "charuco:COLSxROWS:SQUARE:MARKER:DICT[:legacy] (metres)")
    p.add_argument("--floor", metavar="DIR",
                   help="images of the board lying on the floor (sets the world frame); several images per "
                        "camera (floor.png, floor_1.png, ...) are several placements, the first at the "
                        "origin")
    p.add_argument("--floor-board", metavar="SPEC",
                   help="the board in the --floor images, where it is not the --board board (a floor mat)")
    p.add_argument("--wand", metavar="CSV", help="2D wand detections: frame,camera,x,y[,marker]")
    p.add_argument("--wand-spacing", metavar="A,B,C", help="marker positions along the wand, metres "
                                                           "(e.g. 0,0.2,0.5)")
    p.add_argument("--intrinsics", metavar="FILE", help="reuse the intrinsics of this calibration TOML")
    p.add_argument("--intrinsics-only", action="store_true",
                   help="stop after the intrinsics (identity extrinsics)")
    p.add_argument("--distortion", default=None, help="distortion model: k1k2p1p2k3 (default), k1k2p1p2, "
                                                      "k1k2, k1, none")
    g = p.add_mutually_exclusive_group()
    g.add_argument("--refine-intrinsics", dest="refine_intrinsics", action="store_true", default=None,
                   help="refine intrinsics in the bundle adjustment "
                        "(default unless --intrinsics without wand)")
    g.add_argument("--fixed-intrinsics", dest="refine_intrinsics", action="store_false",
                   help="keep the intrinsics fixed in the bundle adjustment")
    p.add_argument("--equal-weights", action="store_true",
                   help="weight every residual alike in the bundle adjustment (default: by the noise level "
                        "of its camera and kind: board, floor, wand)")
    p.add_argument("--workers", type=int, help="detection processes (default: CPU count, at most 8)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.add_argument("--check", metavar="FILE", help="re-read a calibration TOML and print its summary")
    p.add_argument("--json", action="store_true", help="print the report as one JSON object")
    p.add_argument("--force", action="store_true", help="overwrite the output file if it exists")
    p.set_defaults(run=run_calibrate)


def _spacing(text: str):
    try:
        vals = [float(x) for x in text.replace(" ", "").split(",") if x]
    except ValueError:
        raise UsageError(f"--wand-spacing must be numbers separated by commas (metres), "
                         f"not {text!r}") from None
    if len(vals) != 3:
        raise UsageError(f"--wand-spacing needs 3 marker positions, not {len(vals)}")
    return vals


def run_calibrate(args) -> int:
    if args.check:
        return _check(args)
    if args.input is None and not (args.wand and args.intrinsics):
        raise UsageError("mocap calibrate: give IMAGES_DIR (with --board) or a SESSION folder, "
                         "or --wand with --intrinsics (no board), or --check FILE")
    from dataclasses import replace

    from mocap.calibrate import CalibrateOptions, calibrate, calibrate_session
    from mocap.io.atomic import check_output_path
    from mocap.io.calibration_toml import write_calibration

    src = Path(args.input) if args.input is not None else None
    session = src is not None and (src / "session.toml").is_file()
    kw = {"progress": not args.no_progress and sys.stderr.isatty()}
    if args.distortion is not None:
        kw["distortion"] = args.distortion
    if args.refine_intrinsics is not None:
        kw["refine_intrinsics"] = args.refine_intrinsics
    if args.workers is not None:
        kw["workers"] = args.workers
    if args.equal_weights:
        kw["noise_weighting"] = False
    if args.floor_board is not None:
        kw["floor_board"] = args.floor_board
    if session:
        given = [f for f, v in (("--board", args.board), ("--floor", args.floor),
                                ("--floor-board", args.floor_board), ("--wand", args.wand),
                                ("--wand-spacing", args.wand_spacing), ("--intrinsics", args.intrinsics),
                                ("--intrinsics-only", args.intrinsics_only)) if v]
        if given:
            raise UsageError(f"mocap calibrate: {src} is a session: its inputs come from session.toml's "
                             f"[calibration] table, not from {', '.join(given)}")
        out = Path(args.output) if args.output else src / "output" / "calibration.toml"
        if not args.output:
            out.parent.mkdir(exist_ok=True)
    else:
        if not args.output:
            raise UsageError("mocap calibrate: -o/--output FILE is required (or give a session folder)")
        if not args.board and src is not None:
            raise UsageError("mocap calibrate: --board SPEC is required with an image folder")
        out = Path(args.output)
    check_output_path(out, overwrite=args.force)  # fail before the work
    if session:
        from mocap.calibrate.pipeline import _session_options

        opt = replace(_session_options(src), **kw)
        result = calibrate_session(src, opt)
    else:
        opt = CalibrateOptions(**kw)
        result = calibrate(src, args.board, floor_dir=args.floor, wand=args.wand,
                           wand_spacing=_spacing(args.wand_spacing) if args.wand_spacing else None,
                           intrinsics=args.intrinsics, intrinsics_only=args.intrinsics_only, options=opt)
    write_calibration(out, result.rig, result.metadata, overwrite=args.force)
    report = {**result.report, "output": str(out)}
    if args.json:
        print(json.dumps(report, indent=2))
    else:
        print(format_report(report))
    print(f"wrote {out}", file=sys.stderr)
    return 0


def _f(v, fmt=".3f"):
    return "-" if v is None else format(v, fmt)


def format_report(report: dict) -> str:
    """The text report: one line per camera, then the overall figures."""
    lines = [f"{'camera':<10} {'images':>6} {'views':>5} {'used':>5} {'skipped':<32} {'intr px':>7} "
             f"{'board px':>8} {'wand px':>7} {'rms px':>7} {'fx':>9}"]
    for c in report["cameras"]:
        sk = ", ".join(f"{k} {v}" for k, v in c.get("skipped", {}).items()) or "-"
        lines.append(f"{c['name']:<10} {c['images']:>6} {c['views_detected']:>5} {c['views_used']:>5} "
                     f"{sk:<32} {_f(c.get('intrinsics_rms_px')):>7} {_f(c.get('board_rms_px')):>8} "
                     f"{_f(c.get('wand_rms_px')):>7} {_f(c.get('rms_px')):>7} {c['fx']:>9.2f}")
        if c.get("unreadable"):
            lines.append(f"  unreadable: {', '.join(c['unreadable'])}")
    lines.append(f"overall reprojection error: {report['error_px']:.4f} px")
    if not report.get("intrinsics_only"):
        lines.append(f"board views {report.get('board_views', 0)}, "
                     f"wand frames {report.get('wand_frames', 0)}, "
                     f"initialised from {report.get('initialised_from')}, rig frame of "
                     f"{report.get('root_camera')}")
    lines.append(f"world frame: {report['world_frame']}")
    return "\n".join(lines)


def _check(args) -> int:
    from mocap.io.calibration_toml import read_calibration

    rig, meta = read_calibration(args.check)
    cams = []
    for i, n in enumerate(rig.names):
        K = rig.K[i]
        cams.append({"name": n, "size": [int(x) for x in rig.sizes[i]],
                     "fx": float(K[0, 0]), "fy": float(K[1, 1]),
                     "cx": float(K[0, 2]), "cy": float(K[1, 2]), "dist": [float(x) for x in rig.dist[i]],
                     "center_m": [float(x) for x in rig.centers[i]]})
    info = {"file": str(args.check), "cameras": cams, "metadata": meta,
            "error_px": meta.get("error") if isinstance(meta.get("error"), (int, float)) else None}
    if args.json:
        print(json.dumps(info, indent=2, default=str))
        return 0
    print(f"{args.check}: {rig.n_cameras} cameras")
    print(f"{'camera':<10} {'size':>11} {'fx':>9} {'fy':>9} {'cx':>8} {'cy':>8}  centre (m)")
    for c in cams:
        x, y, z = c["center_m"]
        print(f"{c['name']:<10} {c['size'][0]:>5}x{c['size'][1]:<5} {c['fx']:>9.2f} {c['fy']:>9.2f} "
              f"{c['cx']:>8.2f} {c['cy']:>8.2f}  {x:+.4f} {y:+.4f} {z:+.4f}")
    err = info["error_px"]
    print(f"overall reprojection error: {'-' if err is None else format(err, '.4f') + ' px'}")
    for k in ("world", "note", "board", "source"):
        if k in meta:
            print(f"{k}: {meta[k]}")
    return 0

"""``mocap reconstruct``: 2D detections (or infrared frames) and a calibration to 3D marker trajectories."""

from __future__ import annotations

import json
import sys
from pathlib import Path

from mocap.errors import UsageError

_UNITS = ("m", "dm", "cm", "mm", "in", "ft")


def register(sub) -> None:
    """Add this module's sub-commands to the ``mocap`` parser."""
    p = sub.add_parser(
        "reconstruct", help="2D detections to labelled 3D marker trajectories (TRC or C3D)",
        description="Reconstruct 3D marker trajectories from 2D detections (CSV or NPZ) or infrared-style "
                    "frames (--images) seen by calibrated cameras: correspondence of unlabelled blobs, "
                    "triangulation, tracking, labelling with a marker set and skeleton, temporal smoothing, "
                    "gap filling. "
                    "INPUT is a detections file, or a session folder (detections, fps, marker set and "
                    "skeleton from its session.toml; calibration default SESSION/output/calibration.toml, "
                    "output default SESSION/output/markers.trc).")
    p.add_argument("input", nargs="?", help="detections file (.csv / .npz) or session folder")
    p.add_argument("--calibration", help="calibration TOML (anipose / Pose2Sim layout)")
    p.add_argument("-o", "--output", help="marker file to write: .trc or .c3d")
    p.add_argument("--fps", type=float, help="frame rate of the capture, Hz (default: the session's)")
    p.add_argument("--markerset", help="marker set TOML: label the trajectories with its names")
    p.add_argument("--skeleton", help="skeleton BVH the marker set is placed on (with --markerset)")
    p.add_argument("--bvh-units", choices=_UNITS, default="cm", help="length unit of the skeleton BVH "
                   "(default cm)")
    p.add_argument("--images", help="folder of infrared frames DIR/CAMERA/frame_NNNNNN.png, instead of a "
                   "detections file: blobs are detected first")
    p.add_argument("--threshold", type=float, help="with --images: grey level of blob pixels (default: "
                   "background + 40)")
    p.add_argument("--max-spline-gap", type=int, help="longest gap filled by a cubic spline, frames "
                   "(default 10)")
    p.add_argument("--max-rigid-gap", type=int, help="longest gap filled from the marker's segment, frames")
    p.add_argument("--min-cameras", type=int, help="cameras an unlabelled point needs (default 3)")
    p.add_argument("--no-fill", action="store_true", help="do not fill gaps")
    p.add_argument("--smoothing", metavar="gcv|none|HZ", help="temporal smoothing of each run of measured "
                   "samples before gap filling: gcv (the level chosen from the data by generalised "
                   "cross-validation, the default), none, or a fixed cutoff frequency in Hz")
    p.add_argument("--max-frames", type=int, help="refuse detections spanning more frames than this (last "
                   "frame index + 1), checked before anything is allocated (default 10,000,000)")
    p.add_argument("--max-detections", type=int, help="refuse a frame with more detections than this, all "
                   "cameras together (default 10,000)")
    p.add_argument("--units", choices=("mm", "cm", "m"), default="mm", help="units of the marker file "
                   "(default mm)")
    p.add_argument("--json", action="store_true", help="print the report as one JSON object")
    p.add_argument("--force", action="store_true", help="overwrite OUTPUT if it exists")
    p.set_defaults(run=run_reconstruct)


def _options(args, base=None):
    import dataclasses

    from mocap.reconstruct import ReconstructOptions

    opt = base or ReconstructOptions()
    changes = {}
    if args.max_spline_gap is not None:
        changes["max_spline_gap"] = args.max_spline_gap
    if args.max_rigid_gap is not None:
        changes["max_rigid_gap"] = args.max_rigid_gap
    if args.min_cameras is not None:
        changes["min_cameras"] = args.min_cameras
    if args.no_fill:
        changes["fill_gaps"] = False
    if args.smoothing is not None:
        v = args.smoothing.strip().lower()
        if v in ("gcv", "none"):
            changes["smoothing"] = v
        else:
            try:
                hz = float(v.removesuffix("hz"))
            except ValueError:
                hz = float("nan")
            if not (0 < hz < 1e6):
                raise UsageError(f"reconstruct: --smoothing: expected gcv, none or a cutoff in Hz (a "
                                 f"positive number), found {args.smoothing!r}")
            changes["smoothing"], changes["smoothing_cutoff_hz"] = "cutoff", hz
    if args.max_frames is not None:
        changes["max_frames"] = args.max_frames
    if args.max_detections is not None:
        changes["max_detections_per_frame"] = args.max_detections
    opt = dataclasses.replace(opt, **changes)
    try:
        opt.validate()
    except UsageError as e:
        raise UsageError(f"reconstruct: {e}".replace("max_spline_gap", "--max-spline-gap")
                         .replace("max_rigid_gap", "--max-rigid-gap").replace("min_cameras", "--min-cameras")
                         .replace("max_frames", "--max-frames")
                         .replace("max_detections_per_frame", "--max-detections")) from None
    return opt


def _check_output(path: Path, force: bool) -> Path:
    from mocap.io.atomic import check_output_path

    if path.suffix.lower() not in (".trc", ".c3d"):
        raise UsageError(f"-o {path}: the marker file must end in .trc or .c3d")
    return check_output_path(path, overwrite=force)


def run_reconstruct(args) -> int:
    from mocap.io.calibration_toml import read_calibration
    from mocap.reconstruct.pipeline import (
        check_rate,
        check_size,
        reconstruct,
        reconstruct_session,
        session_inputs,
    )
    from mocap.reconstruct.report import format_report

    session = args.input is not None and Path(args.input).is_dir()
    if args.images and args.input and not session:
        raise UsageError("reconstruct: give a detections file or --images, not both")
    if not args.input and not args.images:
        raise UsageError("reconstruct: give a detections file, a session folder or --images DIR")
    if bool(args.markerset) != bool(args.skeleton):
        raise UsageError("reconstruct: --markerset and --skeleton go together (labelling needs both)")
    if args.fps is not None:
        check_rate(args.fps, "--fps: ")

    if session and not args.images and not args.markerset:
        ins = session_inputs(args.input)
        out = Path(args.output) if args.output else ins["root"] / "output" / "markers.trc"
        if args.output or out.parent.exists():  # SESSION/output/ is made after a successful run
            _check_output(out, args.force)
        from mocap.reconstruct.pipeline import session_options

        sess_fps = ins["fps"]
        if (args.fps is not None and isinstance(sess_fps, int | float)
                and abs(args.fps - sess_fps) > 1e-9 * args.fps):
            raise UsageError(f"--fps {args.fps:g} differs from the session's {sess_fps:g} Hz")
        res = reconstruct_session(args.input, calibration=args.calibration,
                                  options=_options(args, session_options(ins)))
    else:
        ins = session_inputs(args.input) if session else None
        calibration = args.calibration or (ins["root"] / "output" / "calibration.toml" if ins else None)
        if not calibration:
            raise UsageError("reconstruct: --calibration CALIB.toml is required with a detections file")
        if not args.output and not ins:
            raise UsageError("reconstruct: -o OUTPUT (.trc or .c3d) is required with a detections file")
        out = Path(args.output) if args.output else ins["root"] / "output" / "markers.trc"
        if args.output or out.parent.exists():
            _check_output(out, args.force)
        rate = args.fps if args.fps is not None else (ins["fps"] if ins else None)
        rate = check_rate(rate, "" if rate is not None else "no --fps given: ")
        rig, _ = read_calibration(calibration)
        if args.images:
            from mocap.reconstruct.blobs import read_image_frames

            det_path = args.images
            det = read_image_frames(args.images, rig.names, threshold=args.threshold)
        else:
            from mocap.io.detections import read_detections

            det_path = ins["detections"] if ins else args.input
            det = read_detections(det_path, camera_names=rig.names)
        options = _options(args)
        check_size(det, options, det_path)  # before the marker set and skeleton are read
        markerset = skeleton = None
        if args.markerset:
            from mocap.io.bvh import read_bvh
            from mocap.io.markerset_toml import read_markerset

            markerset = read_markerset(args.markerset)
            skeleton = read_bvh(args.skeleton, units=args.bvh_units).skeleton
        res = reconstruct(det, rig, rate, markerset=markerset, skeleton=skeleton, options=options,
                          source=det_path)

    from mocap.io.markers_file import write_markers

    if not args.output and session and not out.parent.exists():
        out.parent.mkdir()
    write_markers(out, res.markers, units=args.units, overwrite=args.force)
    res.report["output"] = str(out)
    if args.json:
        print(json.dumps(res.report, indent=2))
    else:
        print(format_report(res.report))
    print(f"wrote {out} ({res.markers.n_markers} markers, {res.markers.n_frames} frames)", file=sys.stderr)
    return 0

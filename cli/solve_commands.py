"""``mocap solve``: labelled markers (TRC / C3D) to joint angles on a BVH skeleton, written as BVH."""

from __future__ import annotations

import json
import sys
from pathlib import Path

from mocap.errors import UsageError

_UNITS = ("m", "dm", "cm", "mm", "in", "ft")


def register(sub) -> None:
    p = sub.add_parser("solve", help="markers to joint angles: IK fit of a BVH skeleton, written as BVH",
                       description="Fit the skeleton to labelled marker trajectories (TRC or C3D) frame by "
                                   "frame (initial solution from segment frames, then batched "
                                   "Levenberg-Marquardt IK) and write the motion as BVH in the skeleton's "
                                   "channel layout. Markers in the file but not in the marker set are "
                                   "ignored with a warning; frames that do not converge are kept and "
                                   "flagged.")
    p.add_argument("markers", help="labelled marker file (.trc or .c3d); its units come from its header")
    p.add_argument("--skeleton", required=True, help="BVH file whose hierarchy is the skeleton (rest pose = "
                                                     "zero rotations)")
    p.add_argument("--markerset", required=True, help="marker set TOML (markers on the skeleton's joints)")
    p.add_argument("-o", "--output", required=True, help="BVH file to write")
    p.add_argument("--bvh-units", choices=_UNITS, default="cm",
                   help="length unit of the skeleton BVH and of the output (default cm)")
    p.add_argument("--bvh-up", choices=("y", "z"), default="y", help="up axis of the BVH files (default y)")
    p.add_argument("--markers-up", choices=("y", "z"),
                   help="vertical axis of the marker file (default: Y for TRC, Z for C3D)")
    p.add_argument("--fit-skeleton", action="store_true",
                   help="calibrate bone lengths and marker offsets first (from --static or the take); the "
                        "calibrated skeleton and marker set are written next to the output")
    p.add_argument("--static", help="static / range-of-motion trial (.trc or .c3d) for --fit-skeleton")
    p.add_argument("--angles-csv", help="also write the joint angles (degrees, the BVH channels) as CSV")
    p.add_argument("--smooth-window", type=int, default=15,
                   help="frames of the temporal prior (a second pass towards a smoothed pose; default 15, "
                        "0: off, a single per-frame pass)")
    p.add_argument("--robust-scale", type=float, default=0.03,
                   help="Cauchy scale of the marker residuals, metres (default 0.03)")
    p.add_argument("--joint-limits", choices=("auto", "none"), default="auto",
                   help="soft joint limits: auto = the built-in subject's when the skeleton is it")
    p.add_argument("--max-iterations", type=int, default=60, help="per frame (default 60)")
    p.add_argument("--json", action="store_true", help="print the report as one JSON object")
    p.add_argument("--force", action="store_true", help="overwrite existing outputs")
    p.set_defaults(run=run_solve)


def marker_file_units(path: Path) -> str:
    """The length unit a TRC (line 3's Units) or C3D (POINT:UNITS) file declares."""
    from mocap.io.markers_file import marker_format

    if marker_format(path) == "c3d":
        from mocap.io.c3d import read_c3d_info

        return str(read_c3d_info(path)[1]["units"])
    with open(path, "rb") as f:
        head = [f.readline().decode("utf-8", "replace") for _ in range(3)]
    keys, values = head[1].split(), head[2].split()
    return dict(zip(keys, values, strict=False)).get("Units", "?").lower()


def _read_markers(path: Path, up):
    from mocap.io.markers_file import read_markers

    return read_markers(path, up=up)


def _outputs(args) -> list[Path]:
    out = Path(args.output)
    paths = [out]
    if args.fit_skeleton:
        paths += [out.with_name(out.stem + ".skeleton.bvh"), out.with_name(out.stem + ".markerset.toml")]
    if args.angles_csv:
        paths.append(Path(args.angles_csv))
    return paths


def angles_table(motion, units: str, up: str) -> tuple[list[str], object]:
    """CSV header and (F, 2 + C) values: frame, time, then each joint's channels as the BVH writes them
    (positions in ``units``, rotations in degrees, continuous)."""
    import numpy as np

    from mocap.io.bvh import channel_values

    channels, values = channel_values(motion, units=units, up=up)
    names = motion.skeleton.names
    cols = ["frame", "time_s"] + [f"{names[j]}.{c}" for j in range(len(channels)) for c in channels[j]]
    f = np.arange(motion.n_frames)
    return cols, np.column_stack([f + 1, f * motion.frame_time, values])


def run_solve(args) -> int:
    import numpy as np

    from mocap.io.atomic import check_output_path, write_bytes_atomic
    from mocap.io.bvh import read_bvh, write_bvh
    from mocap.io.markerset_toml import read_markerset, write_markerset
    from mocap.solve.solver import SolveOptions, solve

    src = Path(args.markers)
    if args.static and not args.fit_skeleton:
        raise UsageError("--static is only used with --fit-skeleton")
    if args.smooth_window < 0 or args.max_iterations < 1 or not args.robust_scale > 0:
        raise UsageError("--smooth-window must be >= 0, --max-iterations >= 1, --robust-scale > 0")
    inputs = {Path(p).resolve() for p in (args.markers, args.skeleton, args.markerset, args.static) if p}
    for out in _outputs(args):
        if out.resolve() in inputs:
            raise UsageError(f"{out} is also an input; inputs are never modified")
        check_output_path(out, overwrite=args.force)
    units = marker_file_units(src)
    markers = _read_markers(src, args.markers_up)
    static = _read_markers(Path(args.static), args.markers_up) if args.static else None
    skel_motion = read_bvh(args.skeleton, units=args.bvh_units, up=args.bvh_up)
    markerset = read_markerset(args.markerset)
    opts = SolveOptions(robust_scale=args.robust_scale, joint_limits=args.joint_limits,
                        smooth_window=args.smooth_window, max_iterations=args.max_iterations)
    res = solve(markers, skel_motion.skeleton, markerset, static=static, fit_skeleton=args.fit_skeleton,
                options=opts)
    rep = dict(res.report)
    conv = (f"markers: {src.name} in {units} (file header), converted to metres; skeleton: "
            f"{Path(args.skeleton).name} in {args.bvh_units} (--bvh-units), converted to metres")
    rep["units"] = {"markers_file": units, "skeleton_file": args.bvh_units, "inside": "m",
                    "output": args.bvh_units, "message": conv}
    out = Path(args.output)
    write_bvh(res.motion, out, units=args.bvh_units, up=args.bvh_up, overwrite=args.force)
    written = [str(out)]
    if args.fit_skeleton:
        from mocap.motion import Motion
        from mocap.rotations import quat_identity

        sk = res.motion.skeleton
        rest = Motion(sk, quat_identity((1, sk.n_joints)), sk.offsets[sk.position_joints][None],
                      res.motion.frame_time)
        p1, p2 = _outputs(args)[1:3]
        write_bvh(rest, p1, units=args.bvh_units, up=args.bvh_up, overwrite=args.force)
        write_markerset(res.markerset, p2, overwrite=args.force)
        written += [str(p1), str(p2)]
    if args.angles_csv:
        cols, values = angles_table(res.motion, args.bvh_units, args.bvh_up)
        lines = [",".join(cols)] + [",".join(f"{v:.6f}" for v in row) for row in values]
        write_bytes_atomic(args.angles_csv, ("\n".join(lines) + "\n").encode(), overwrite=args.force)
        written.append(str(args.angles_csv))
    rep["written"] = written
    if args.json:
        print(json.dumps(rep, indent=2))
    else:
        print(conv, file=sys.stderr)
        for w in rep["warnings"]:
            print(f"warning: {w}", file=sys.stderr)
        rms = rep["marker_rms_m"]
        fps = rep["frames_per_s"]
        print(f"solved {rep['frames']} frames, {rep['markers']} markers, {rep['degrees_of_freedom']} "
              f"degrees of freedom: marker RMS {rms * 1000 if rms is not None else float('nan'):.2f} mm, max "
              f"{(rep['marker_max_m'] or np.nan) * 1000:.2f} mm; {len(rep['frames_flagged'])} frame(s) "
              f"flagged; iterations mean {rep['iterations']['mean']:.1f} max {rep['iterations']['max']}; "
              f"compile {rep['compile_s']:.2f} s, solve {rep['solve_s']:.2f} s"
              + (f" ({fps:.0f} frames/s)" if fps else ""))
        for w in written:
            print(f"wrote {w}", file=sys.stderr)
    return 0

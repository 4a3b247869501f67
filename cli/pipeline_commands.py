"""``mocap run``, ``batch``, ``eval``, ``report`` and ``demo``: the whole pipeline on sessions."""

from __future__ import annotations

import json
import sys
from pathlib import Path

from mocap.errors import UsageError

STAGES = ("calibrate", "reconstruct", "solve", "edit", "export")


def register(sub) -> None:
    """Add this module's sub-commands to the ``mocap`` parser."""
    p = sub.add_parser("run", help="run every stage of a session (cached: a rerun skips what is up to date)",
                       description="Run calibrate, reconstruct, solve, edit and export on SESSION, each "
                                   "with the settings of its table in session.toml; outputs and a log per "
                                   "run under SESSION/output/. Stages whose inputs, settings and code are "
                                   "unchanged are skipped.")
    p.add_argument("session", help="session folder (holding session.toml)")
    p.add_argument("--from", dest="from_stage", choices=STAGES, help="first stage to run (earlier ones must "
                                                                      "have outputs)")
    p.add_argument("--to", dest="to_stage", choices=STAGES, help="last stage to run")
    p.add_argument("--force", action="store_true", help="rerun the selected stages even if up to date")
    p.add_argument("--json", action="store_true", help="print the run summary as JSON")
    p.add_argument("--quiet", action="store_true", help="no progress output")
    p.set_defaults(run=run_run)

    p = sub.add_parser("batch", help="run many sessions in parallel processes (or on a Dask cluster)",
                       description="Run SESSION... like 'mocap run', WORKERS at a time, with a live "
                                   "progress display and a summary table. A failed session is reported and "
                                   "the others finish; the exit code is 1 if any failed.")
    p.add_argument("sessions", nargs="+", help="session folders")
    p.add_argument("--workers", type=int, default=2, help="parallel processes (default 2)")
    p.add_argument("--scheduler", help="address of a Dask distributed scheduler (tcp://host:8786); needs "
                                       "the 'distributed' extra")
    p.add_argument("--to", dest="to_stage", choices=STAGES, help="last stage to run")
    p.add_argument("--force", action="store_true", help="rerun every stage")
    p.add_argument("--json", action="store_true", help="print the summary as JSON")
    p.add_argument("--quiet", action="store_true", help="no progress output")
    p.set_defaults(run=run_batch)

    p = sub.add_parser("eval", help="accuracy of a pipeline's outputs against a synthetic session's truth",
                       description="Compare OUTPUT (calibration.toml, markers.trc, motion.bvh; or a session "
                                   "folder) with the ground truth: calibration errors, 3D marker RMSE and "
                                   "completeness, labelling accuracy, joint position and angle errors, "
                                   "solve marker RMS. See docs/pipeline.md for the definitions.")
    p.add_argument("output", help="output folder (or a session folder: its output/)")
    p.add_argument("--truth", help="truth folder or session folder (default: OUTPUT's session)")
    p.add_argument("--match-tol", type=float, default=10.0,
                   help="distance (mm) within which a point matches a true marker (default 10)")
    p.add_argument("--json", action="store_true", help="print every metric as JSON")
    p.set_defaults(run=run_eval)

    p = sub.add_parser("report", help="one self-contained HTML report of a processed session",
                       description="Write SESSION/output/report.html: camera layout, reprojection errors, "
                                   "marker coverage and gaps, residuals, joint angles and an animation of "
                                   "the solved skeleton (images embedded).")
    p.add_argument("session", help="session folder (after 'mocap run')")
    p.add_argument("-o", "--output", help="HTML file to write (default SESSION/output/report.html)")
    p.add_argument("--no-animation", action="store_true", help="leave out the animation (faster)")
    p.add_argument("--force", action="store_true", help="overwrite the HTML file if it exists")
    p.set_defaults(run=run_report)

    p = sub.add_parser("demo", help="make a synthetic session, run every stage and show the accuracy",
                       description="Make a small synthetic capture (fixed seed), run the whole pipeline on "
                                   "it with progress output, print its accuracy against the ground truth "
                                   "and say where the BVH and the report are.")
    p.add_argument("out", nargs="?", default="mocap-demo", help="folder to create (default ./mocap-demo)")
    p.add_argument("--motion", default="walk", choices=("walk", "jumping-jacks", "rom"),
                   help="motion preset (default walk)")
    p.add_argument("--force", action="store_true", help="replace OUT if it exists")
    p.add_argument("--no-report", action="store_true", help="skip the HTML report")
    p.set_defaults(run=run_demo)


def _session_dir(path: str) -> Path:
    from mocap.errors import MocapError

    p = Path(path)
    if not (p / "session.toml").is_file():
        raise MocapError(f"{p}: not a session folder (no session.toml)")
    return p


def run_run(args) -> int:
    from mocap.pipeline.runner import format_run, run_session

    res = run_session(_session_dir(args.session), from_stage=args.from_stage, to_stage=args.to_stage,
                      force=args.force, progress=None if args.quiet else "auto")
    if args.json:
        print(json.dumps(res, indent=2))
    elif not args.quiet:
        print(format_run(res))
    return 0


def run_batch(args) -> int:
    from mocap.pipeline.batch import format_batch
    from mocap.pipeline.batch import run_batch as batch

    if args.workers < 1:
        raise UsageError(f"--workers must be at least 1, not {args.workers}")
    res = batch([Path(s) for s in args.sessions], workers=args.workers, scheduler=args.scheduler,
                to_stage=args.to_stage, force=args.force, progress=not args.quiet)
    if args.json:
        print(json.dumps(res, indent=2))
    else:
        print(format_batch(res))
    return 0 if all(r["status"] == "ok" for r in res["sessions"]) else 1


def run_eval(args) -> int:
    from mocap.errors import MocapError
    from mocap.pipeline.evaluate import evaluate, format_evaluation

    out = Path(args.output)
    truth = args.truth
    if truth is None:
        cand = out if (out / "session.toml").is_file() else out.parent
        if not (cand / "session.toml").is_file():
            raise UsageError("--truth is required when OUTPUT is not a session folder or its output/")
        truth = cand
    if not args.match_tol > 0:
        raise UsageError(f"--match-tol must be a positive number of mm, not {args.match_tol}")
    try:
        res = evaluate(out, truth, match_tol=args.match_tol / 1000.0)
    except ValueError as e:
        raise MocapError(f"{out}: {e}") from None
    if args.json:
        print(json.dumps(res, indent=2))
    else:
        print(f"{res['output']} against {res['truth']}")
        print(format_evaluation(res))
    return 0


def run_report(args) -> int:
    from mocap.pipeline.report import write_report

    path = write_report(_session_dir(args.session), args.output, animation=not args.no_animation,
                        overwrite=args.force or args.output is None)
    print(f"wrote {path}", file=sys.stderr)
    return 0


def run_demo(args) -> int:
    from mocap.pipeline.demo import run_demo as demo

    return demo(Path(args.out), motion=args.motion, force=args.force, report=not args.no_report)

"""``mocap demo``: a small synthetic capture made and processed end to end, with its accuracy printed.

Fixed seed, 8 cameras at 2048 x 1088 (the setting of the stage issues' bars), 4 s of a motion preset, 40
board poses, a floor board and a 10 s wand wave: every stage runs for real (calibrate from the images,
reconstruct from unlabelled 2D detections, solve, export), then the outputs are compared with the ground
truth and an HTML report is written. Progress goes to stderr (one line per step when it is not a terminal).
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

__all__ = ["DEMO_OPTIONS", "make_demo_session", "run_demo"]

DEMO_OPTIONS = {"cameras": 8, "resolution": (2048, 1088), "duration": 4.0, "calib_poses": 40,
                "wand_duration": 10.0, "seed": 0}

# the stage issues' bars (docs/pipeline.md): what a good take reaches; the demo says how it compares
BARS = {"focal_pct_max": 0.1, "principal_px_max": 1.0, "centre_mm_max": 1.0, "angle_deg_max": 0.02,
        "marker_rmse_mm": 0.5, "completeness": 0.995, "label_accuracy": 0.999, "joint_position_mm": 2.0,
        "joint_angle_rmse_deg": 1.0}
BARS.update({f"aligned_{k}": BARS[k] for k in ("marker_rmse_mm", "completeness", "label_accuracy",
                                               "joint_position_mm", "joint_angle_rmse_deg")})


def _say(text: str) -> None:
    print(text, file=sys.stderr, flush=True)


def make_demo_session(out: Path, *, motion: str = "walk", force: bool = False, **overrides) -> dict:
    from mocap.synth.session import SynthOptions, make_session

    opt = SynthOptions(motion=motion, **{**DEMO_OPTIONS, **overrides})
    tty = sys.stderr.isatty()
    last = [None]

    def progress(stage, done, total):
        if tty:
            pct = f" {done}/{total}" if total > 1 else ""
            sys.stderr.write(f"\r  synth: {stage}{pct}\x1b[K")
            sys.stderr.flush()
        elif stage != last[0]:
            _say(f"  synth: {stage}")
        last[0] = stage

    summary = make_session(out, opt, force=force, progress=progress)
    if tty:
        sys.stderr.write("\r\x1b[K")
    return summary


def _in_fresh_process(fn, *args, **kwargs):
    """fn(*args, **kwargs) in a spawned process. Rendering the board images starts OpenCV's thread pool;
    done here, it would be inherited by the worker processes that calibration later forks, and a pool
    lock held at fork time deadlocks them."""
    import multiprocessing as mp
    from concurrent.futures import ProcessPoolExecutor

    with ProcessPoolExecutor(max_workers=1, mp_context=mp.get_context("spawn")) as ex:
        return ex.submit(fn, *args, **kwargs).result()


def _table(summary: dict) -> str:
    from mocap.pipeline.evaluate import _LABELS

    lines = [f"  {'metric':<48} {'value':>10}       {'bar':>8}"]
    # the numbers in the true world frame only when the calibration's world frame is clearly off
    world_off = (summary.get("centre_mm_max") or 0.0) > 10.0
    for key, label, unit, dec in _LABELS:
        v = summary.get(key)
        if v is None or (key.startswith("aligned_") and key in BARS and not world_off):
            continue
        pct = unit == "%" and key != "focal_pct_max"
        shown = 100.0 * v if pct else v
        bar = BARS.get(key)
        if bar is None:
            mark = ""
        else:
            at_least = key.removeprefix("aligned_") in ("completeness", "label_accuracy")
            ok = v >= bar if at_least else v <= bar
            b = 100.0 * bar if pct else bar
            mark = f"{'>=' if at_least else '<='} {b:g}  {'ok' if ok else 'MISSED'}"
        lines.append(f"  {label:<48} {shown:>10.{dec}f} {unit:<4} {mark}")
    return "\n".join(lines)


def run_demo(out: Path, *, motion: str = "walk", force: bool = False, report: bool = True,
             overrides: dict | None = None) -> int:
    """Make the demo session in ``out``, run it, print the accuracy table; returns the exit code (0).

    overrides: synth options replacing `DEMO_OPTIONS` (``calibration=False`` takes the true calibration
    instead of calibrating: for tests)."""
    from mocap.errors import MocapError
    from mocap.pipeline.evaluate import evaluate
    from mocap.pipeline.runner import run_session

    out = Path(out)
    t0 = time.perf_counter()
    if out.exists() and not force:
        raise MocapError(f"{out}: already exists (use --force to replace it, or give another folder)")
    o = {**DEMO_OPTIONS, **(overrides or {})}
    _say(f"mocap demo: a synthetic '{motion}' capture, {o['cameras']} cameras "
         f"{o['resolution'][0]}x{o['resolution'][1]}, {o['duration']:g} s at 120 Hz, in {out}")
    _say("[synth] making the session (board images, floor, wand wave, 2D marker detections, truth)")
    s = _in_fresh_process(make_demo_session, out, motion=motion, force=force, **(overrides or {}))
    if not o.get("calibration", True):
        with open(out / "session.toml", "a", encoding="utf-8") as f:
            f.write('\n[calibration]\nuse = "truth"\n')
    _say(f"  {s['frames']} frames, {s['markers']} markers, {s['detections']} detections, "
         f"{s['board_images']} board images ({time.perf_counter() - t0:.1f} s)")
    _say("[run] calibrate -> reconstruct -> solve -> edit -> export")
    res = run_session(out, progress="auto")
    ev = evaluate(out / "output", out)
    print(f"\naccuracy against the ground truth ({out / 'truth'}):")
    print(_table(ev["summary"]))
    rep = None
    if report:
        from mocap.pipeline.report import write_report

        t = time.perf_counter()
        _say("[report] writing the HTML report")
        rep = write_report(out, animation=True)
        _say(f"  done in {time.perf_counter() - t:.1f} s")
    print(f"\nmotion (BVH): {out / 'output' / 'motion.bvh'}")
    print(f"markers (TRC): {out / 'output' / 'markers.trc'}")
    if rep:
        print(f"report (HTML): {rep}")
    print(f"log: {res['log']}")
    print(f"total {time.perf_counter() - t0:.1f} s; 'mocap run {out}' again reruns only what changed")
    return 0

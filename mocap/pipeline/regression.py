"""Synthetic regression cases: a session made with a fixed seed, run end to end, judged by `evaluate`
against thresholds taken from the stage issues' quality bars with a margin.

Used by ``tests/test_regression_*.py``; a user's own CI can do the same with `run_case`.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from pathlib import Path

__all__ = ["Case", "CASES", "SLOW_CASES", "run_case", "failures", "missing_stages"]

# (metric of evaluate's summary, "max" or "min", threshold). The issues' bars, with margin:
# reconstruction (issue 5): >= 99.5 % of marker-frames seen by 2+ cameras, RMS < 0.5 mm, >= 99.9 % labels
# right (walk, jumping-jacks), ghosts < 0.1 %; solve (issue 6): joint position < 2 mm, joint angle RMSE
# < 1 deg on truth markers with 1 mm noise (our markers are the reconstruction's: less noise, some fills);
# calibration (issue 4): focal 0.1 %, principal point 1 px, centres 1 mm, orientations 0.02 deg.
_RECON = [("marker_rmse_mm", "max", 0.5), ("completeness", "min", 0.99), ("ghost_fraction", "max", 0.002)]
# with an estimated calibration the markers also carry the calibration's error (world frame, scale)
_RECON_CALIBRATED = [("marker_rmse_mm", "max", 0.75)] + _RECON[1:]
_SOLVE = [("joint_position_mm", "max", 3.0), ("joint_angle_rmse_deg", "max", 1.5),
          ("marker_rms_mm", "max", 2.0)]
_LABELS = [("label_accuracy", "min", 0.998)]
_CALIB = [("focal_pct_max", "max", 0.15), ("principal_px_max", "max", 1.5), ("centre_mm_max", "max", 1.5),
          ("angle_deg_max", "max", 0.03)]


@dataclass(frozen=True)
class Case:
    """A synthetic session (``mocap synth`` options) and the thresholds its evaluation must meet."""

    name: str
    motion: str
    duration: float
    thresholds: tuple
    cameras: int = 8
    resolution: tuple[int, int] = (2048, 1088)
    calibration: bool = False  # True: calibrate from rendered board images and a wand; else the truth
    seed: int = 0
    # (start, stop) seconds of the preset at its default length (its natural pace), instead of the whole
    # preset squeezed into `duration`: `rom` runs its exercise sequence in whatever duration it is given
    window: tuple[float, float] | None = None
    extra: dict = field(default_factory=dict)


# The default cases are 1 s (121 frames: one padded shape, so the solver compiles once per test process).
CASES = {
    "walk": Case("walk", "walk", 1.0, tuple(_RECON + _LABELS + _SOLVE)),
    "jumping-jacks": Case("jumping-jacks", "jumping-jacks", 1.0, tuple(_RECON + _LABELS + _SOLVE), seed=1),
    # range of motion: no labelling bar in the issue; extreme poses, so a looser one. 3 s of the 40 s
    # routine at its own pace (the shoulders through their range, arms overhead and behind): the whole
    # routine squeezed into 1 s would move markers at 130 m/s, which no capture tracks.
    "rom": Case("rom", "rom", 3.0, tuple(_RECON + [("label_accuracy", "min", 0.99)] + _SOLVE), seed=2,
                window=(10.0, 13.0)),
}
SLOW_CASES = {
    "walk-full": Case("walk-full", "walk", 10.0, tuple(_CALIB + _RECON_CALIBRATED + _LABELS + _SOLVE),
                      calibration=True),
    "jumping-jacks-full": Case("jumping-jacks-full", "jumping-jacks", 10.0, tuple(_RECON + _LABELS + _SOLVE),
                               seed=1),
    "rom-full": Case("rom-full", "rom", 20.0, tuple(_RECON + [("label_accuracy", "min", 0.99)] + _SOLVE),
                     seed=2),
}


def failures(summary: dict, thresholds) -> list[str]:
    """The thresholds a summary misses (a metric that was not evaluated misses its threshold)."""
    out = []
    for key, kind, limit in thresholds:
        v = summary.get(key)
        if v is None:
            out.append(f"{key}: not evaluated")
        elif (kind == "max" and not v <= limit) or (kind == "min" and not v >= limit):
            out.append(f"{key} = {v:.6g}, expected {'<=' if kind == 'max' else '>='} {limit:g}")
    return out


def run_case(case: Case, folder: Path, *, progress=None) -> dict:
    """Make ``case``'s session in ``folder`` (if not there), run it, evaluate it.

    Returns {"summary", "evaluation", "run", "failures", "seconds": {"synth", "run", "eval"}}."""
    from mocap.pipeline.evaluate import evaluate
    from mocap.pipeline.runner import run_session
    from mocap.synth.session import SynthOptions, make_session

    folder = Path(folder)
    t0 = time.perf_counter()
    if not (folder / "session.toml").is_file():
        motion, markerset, duration = case.motion, None, case.duration
        if case.window is not None:
            motion, markerset = _window_motion(case, folder.with_name(folder.name + ".motion.bvh"))
            duration = None
        opt = SynthOptions(motion=motion, markerset=markerset, duration=duration, cameras=case.cameras,
                           resolution=case.resolution, calibration=case.calibration, seed=case.seed,
                           **case.extra)
        if case.calibration:  # board images: rendered in a fresh process (see demo._in_fresh_process)
            from mocap.pipeline.demo import _in_fresh_process

            _in_fresh_process(make_session, folder, opt)
        else:
            make_session(folder, opt)
        if not case.calibration:
            with open(folder / "session.toml", "a", encoding="utf-8") as f:
                f.write('\n[calibration]\nuse = "truth"\n')
    t1 = time.perf_counter()
    if case.calibration:  # the calibration forks workers: not from a process where JAX already runs
        from mocap.pipeline.demo import _in_fresh_process

        run = _in_fresh_process(run_session, folder, progress=progress)
    else:
        run = run_session(folder, progress=progress)
    t2 = time.perf_counter()
    ev = evaluate(folder / "output", folder)
    t3 = time.perf_counter()
    return {"summary": ev["summary"], "evaluation": ev, "run": run,
            "failures": failures(ev["summary"], case.thresholds),
            "seconds": {"synth": t1 - t0, "run": t2 - t1, "eval": t3 - t2}}


def _window_motion(case: Case, path: Path) -> tuple[str, str]:
    """Write ``case.window`` of its preset (at the preset's default length) as a BVH: (its path, the
    built-in marker set's path), for ``mocap synth --motion FILE --markerset M``."""
    from mocap.io.bvh import write_bvh
    from mocap.synth.motions import make_motion
    from mocap.synth.subject import DATA_DIR

    full = make_motion(case.motion)
    a, b = (int(round(t * full.fps)) for t in case.window)
    if not 0 <= a < b < full.n_frames:
        raise ValueError(f"case {case.name}: window {case.window} s outside the preset's "
                         f"{(full.n_frames - 1) / full.fps:g} s")
    cut = full.replace(rotations=full.rotations[a:b + 1], positions=full.positions[a:b + 1])
    write_bvh(cut, path, precision=9)
    return str(path), str(DATA_DIR / "markerset.toml")


_ENTRY = {"calibrate": ("mocap.calibrate", "calibrate_session"),
          "reconstruct": ("mocap.reconstruct", "reconstruct_session"),
          "solve": ("mocap.solve", "solve")}


def missing_stages(*names: str) -> list[str]:
    """Which of the stages ``names`` (default reconstruct and solve) cannot be imported yet, with why."""
    import importlib

    out = []
    for n in names or ("reconstruct", "solve"):
        mod, fn = _ENTRY[n]
        try:
            getattr(importlib.import_module(mod), fn)
        except (ImportError, AttributeError) as e:
            out.append(f"{n} ({mod}.{fn}: {type(e).__name__}: {e})")
    return out

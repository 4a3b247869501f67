"""Benchmark: the initial solution (`mocap.solve.segment_frames.initial_motion`) on a 10,000-frame take and
the subject calibration (`mocap.solve.subject_calibration.fit_subject`) on the 40 s `rom` take, the built-in
subject with its 39 Plug-in Gait markers (synthetic truth markers, 1 mm noise).

    python bench/bench_solve_init.py [--frames 10000] [--repeats 5] [--out docs/benchmarks.md]

Prints a table (medians of the repeats) and writes it, with the machine, into the "Initial solution and
subject calibration" section of docs/benchmarks.md (other sections are kept), or into --out.
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "bench"))

from _report import machine, median_time, versions, write_section  # noqa: E402

from mocap.markerset import Markers  # noqa: E402
from mocap.skeleton import Skeleton  # noqa: E402
from mocap.solve.segment_frames import initial_motion_with_flags  # noqa: E402
from mocap.solve.subject_calibration import fit_subject  # noqa: E402
from mocap.synth.markers import marker_trajectories  # noqa: E402
from mocap.synth.motions import make_motion  # noqa: E402
from mocap.synth.subject import subject_markerset, subject_skeleton  # noqa: E402

TITLE = "## Initial solution and subject calibration"
BAR_S = 1.0  # initial solution, 10,000 frames
BONE_BAR_MM = 3.0


def _cpu_time(fn, repeats: int) -> float:
    """Median process (CPU) time of ``repeats`` calls, seconds: less sensitive than wall time to other
    work on a shared machine."""
    times = []
    for _ in range(repeats):
        t0 = time.process_time()
        fn()
        times.append(time.process_time() - t0)
    return statistics.median(times)


def _noisy(motion, markerset, seed=0):
    mk = marker_trajectories(motion, markerset)
    rng = np.random.default_rng(seed)
    return Markers(mk.names, mk.positions + rng.normal(scale=0.001, size=mk.positions.shape), mk.rate)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--frames", type=int, default=10000)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--out", type=Path, default=ROOT / "docs" / "benchmarks.md")
    args = ap.parse_args(argv)
    sk, ms = subject_skeleton(), subject_markerset()
    rows = []

    walk = make_motion("walk", duration=(args.frames - 1) / 120.0)
    mk = _noisy(walk, ms)
    truth = walk.world_positions()
    for label, sweeps in (("top-down pass only (no sweeps)", 0), ("default (2 sweeps)", 2), ("4 sweeps", 4)):
        t = median_time(lambda s=sweeps: initial_motion_with_flags(mk, sk, ms, sweeps=s), args.repeats)
        cpu = _cpu_time(lambda s=sweeps: initial_motion_with_flags(mk, sk, ms, sweeps=s), args.repeats)
        motion, _ = initial_motion_with_flags(mk, sk, ms, sweeps=sweeps)
        err = np.linalg.norm(motion.world_positions() - truth, axis=-1) * 1e3
        rows.append((f"initial solution, walk {mk.n_frames:,} frames, {label}", f"{t:.3f} s ({cpu:.3f})",
                     f"{mk.n_frames / t:,.0f} frames/s", f"joint error mean {err.mean():.2f} mm, "
                     f"median {np.median(err):.2f}, max {err.max():.1f}"))

    rom = make_motion("rom")
    mk_rom = _noisy(rom, ms, seed=1)
    f = np.random.default_rng(7).uniform(0.9, 1.1, sk.n_joints)
    bad = Skeleton(sk.names, sk.parents, sk.offsets * f[:, None], sk.channels, sk.end_parents, sk.end_offsets,
                   sk.units, sk.up)
    reps = max(1, min(args.repeats, 2))
    t = median_time(lambda: fit_subject(mk_rom, bad, ms), reps)
    cpu = _cpu_time(lambda: fit_subject(mk_rom, bad, ms), reps)
    fitted, _, report = fit_subject(mk_rom, bad, ms)
    true_len = np.linalg.norm(sk.offsets, axis=1) * 1e3
    before = np.abs(np.linalg.norm(bad.offsets, axis=1) * 1e3 - true_len)
    after = np.abs(np.linalg.norm(fitted.offsets, axis=1) * 1e3 - true_len)
    skip = {"LeftToeBase", "RightToeBase", "Spine", "Spine1"}
    obs = [j for j, n in enumerate(sk.names) if sk.parents[j] >= 0 and n not in skip]
    spine = [sk.index("Spine"), sk.index("Spine1")]
    toes = after[[sk.index("LeftToeBase"), sk.index("RightToeBase")]].max()
    spine_sum = abs(np.linalg.norm(fitted.offsets[spine], axis=1).sum() * 1e3 - true_len[spine].sum())
    rows.append((f"subject calibration, rom {mk_rom.n_frames:,} frames ({report['frames']} used, "
                 f"{report['iterations']} Levenberg-Marquardt iterations)", f"{t:.2f} s ({cpu:.2f})", "",
                 f"bone length error max {after[obs].max():.2f} mm (before {before[obs].max():.1f}), "
                 f"mean {after[obs].mean():.2f}; Spine + Spine1 {spine_sum:.2f} mm, split "
                 f"{after[spine].max():.1f} mm; toes (not observed) {toes:.1f} mm; "
                 f"marker RMS {report['marker_rms_mm_before']:.2f} -> "
                 f"{report['marker_rms_mm_after']:.2f} mm"))

    header = "| case | wall time (CPU time) | rate | quality |"
    load = ", ".join(f"{x:.1f}" for x in os.getloadavg())
    lines = [f"Machine: {machine()}; {versions('numpy')}. `python bench/bench_solve_init.py` (medians of "
             f"{args.repeats} runs, the calibration of {reps}); synthetic truth markers with 1 mm noise on "
             "the built-in subject (39 Plug-in Gait markers). Bars: the initial solution well under "
             f"{BAR_S:g} s for 10,000 frames; bone lengths within {BONE_BAR_MM:g} mm after calibration "
             "from a skeleton whose bones are off by up to 10 % (here seed 7); bones that the marker set "
             f"cannot observe are listed apart. Load average during the run: {load} (a shared machine: "
             "the CPU time is the steadier figure).", "", header, "|---|---|---|---|"]
    lines += [f"| {a} | {b} | {c} | {d} |" for a, b, c, d in rows]
    print("\n".join(lines[2:]))
    if args.out:
        write_section(args.out, TITLE, lines)
    return 0


if __name__ == "__main__":
    sys.exit(main())

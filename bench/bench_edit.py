"""Benchmark: every `mocap edit` operation on a 100,000-frame, 60-joint motion (bench_bvh's generated take,
converted to the library's metres and Z-up as `read_bvh` returns it; file I/O is not timed).

    python bench/bench_edit.py [--frames 100000] [--repeats 5] [--out docs/benchmarks.md]

Prints a table of medians and writes it, with the machine, into the "Editing" section of docs/benchmarks.md
(other sections are kept).
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "bench"))

from _report import machine, median_time, versions, write_section  # noqa: E402
from bench_bvh import make_motion  # noqa: E402

from mocap import edit  # noqa: E402
from mocap.motion import change_units, change_up  # noqa: E402
from mocap.rotations import quat_from_rotvec  # noqa: E402

BAR_S = 1.0


def cases(m, fps: float):
    """(operation, parameters, callable) for every operation."""
    rng = np.random.default_rng(0)
    n = m.n_frames
    clip = edit.cut(m, 1000, 1999)
    keys = [edit.Key(int(f), int(j), rotation=quat_from_rotvec(rng.normal(size=3) * 0.3))
            for f, j in zip(rng.integers(0, n, 20), rng.integers(0, m.skeleton.n_joints, 20), strict=True)]
    return [
        ("cut", "frames 10,000 to 90,000", lambda: edit.cut(m, 10_000, 90_000)),
        ("copy", "1,000 frames pasted at 50,000, blend 30",
         lambda: edit.copy(m, 0, 999, at=50_000, blend=30)),
        ("paste", "1,000-frame clip over 40,000:60,000, blend 30",
         lambda: edit.paste(m, clip, replace=(40_000, 60_000), blend=30)),
        ("concat", "the take after itself (200,000 frames), blend 30", lambda: edit.concat(m, m, blend=30)),
        ("loop", "blend 60", lambda: edit.loop(m, 60)),
        ("speed", "factor 1.5 (anti-alias low-pass, cubic)", lambda: edit.speed(m, 1.5)),
        ("speed", "factor 0.5 (200,000 frames, cubic)", lambda: edit.speed(m, 0.5)),
        ("speed", "factor 0.5, slerp", lambda: edit.speed(m, 0.5, "slerp")),
        ("resample", f"{fps:g} to 60 fps (anti-alias low-pass)", lambda: edit.resample(m, 60)),
        ("resample", f"{fps:g} to 100 fps (anti-alias low-pass)", lambda: edit.resample(m, 100)),
        ("resample", f"{fps:g} to 60 fps, no low-pass (`--no-lowpass`)",
         lambda: edit.resample(m, 60, lowpass=False)),
        ("resample", f"{fps:g} to 240 fps (200,000 frames)", lambda: edit.resample(m, 240)),
        ("timewarp", "2 keys, PCHIP map", lambda: edit.timewarp(m, [(25_000, 30_000), (75_000, 70_000)])),
        ("reverse", "", lambda: edit.reverse(m)),
        ("rotate", "90 degrees about up, pivot root", lambda: edit.rotate(m, 90, pivot="root")),
        ("translate", "1, 2, 0 m", lambda: edit.translate(m, [1.0, 2.0, 0.0])),
        ("scale", "factor 1.2", lambda: edit.scale(m, 1.2)),
        ("mirror", "plane x = 0", lambda: edit.mirror(m)),
        ("warp", "20 rotation keys, window 60 frames", lambda: edit.warp(m, keys, 60)),
        ("filter", "Butterworth 6 Hz, order 4 (all joints, rotations and positions)",
         lambda: edit.butterworth(m, 6.0)),
        ("filter", "Savitzky-Golay, 11 frames, order 3", lambda: edit.savgol(m, 11, 3)),
        ("filter", "Gaussian, sigma 2 frames", lambda: edit.gaussian(m, 2.0)),
        ("filter", "median despiking, 5 frames", lambda: edit.median(m, 5)),
    ]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--frames", type=int, default=100_000)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--only", help="run only the operations with this name")
    ap.add_argument("--out", default=str(ROOT / "docs" / "benchmarks.md"))
    args = ap.parse_args()

    m = change_up(change_units(make_motion(args.frames), "m"), "z")
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    rows = []
    for op, what, fn in cases(m, m.fps):
        if args.only and op != args.only:
            continue
        t = median_time(fn, args.repeats)
        rows.append((op, what, t))
        print(f"{op:<10} {what:<62} {t * 1e3:8.0f} ms", flush=True)
    table = ["| operation | parameters | median | under 1 s |", "|---|---|---|---|"]
    for op, what, t in rows:
        table.append(f"| {op} | {what} | {t * 1e3:.0f} ms | {'yes' if t < BAR_S else 'no'} |")
    text = "\n".join(table)
    if args.only:
        return
    section = [
        f"`python bench/bench_edit.py`: every `mocap edit` operation on a generated {m.n_frames:,}-frame, "
        f"{m.skeleton.n_joints}-joint take at {m.fps:g} fps (bench_bvh's `make_motion`: every joint with 6 "
        "channels, so 60 rotations and 60 position channels are filtered), in the library's frame (metres, "
        f"Z-up), file I/O excluded; medians of {args.repeats} runs. Up to two threads (joint chunks) for the "
        "filters.",
        "",
        f"Machine: {machine()}, load average {load:.1f} at the start (other work on the machine slows the "
        f"timings; between runs on this shared machine the same case varies by up to about a third). "
        f"Versions: {versions('numpy', 'scipy')}.",
        "",
        text,
        "",
        "Where the time goes in the slow rows: the zero-phase Butterworth runs an IIR recursion forward and "
        "backward over every frame of 120 channels (60 rotations as rotation vectors, 60 position "
        "channels): about 0.5 s of `sosfilt` alone for order 4 on one core, twice that for the order-8 "
        "anti-alias filter of `speed` above 1 and `resample` to a lower rate; the median filter runs two "
        "selection networks per channel. Without the low-pass, resampling is a tridiagonal solve and one "
        "sparse matrix product over all channels.",
        "",
    ]
    out = Path(args.out)
    write_section(out, "## Editing", section)
    print(f"wrote {out}")


if __name__ == "__main__":
    main()

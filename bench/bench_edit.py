"""Benchmark: every `mocap edit` operation on a 100,000-frame, 60-joint motion (bench_bvh's generated take,
converted to the library's metres and Z-up as `read_bvh` returns it; file I/O is not timed).

    python bench/bench_edit.py [--frames 100000] [--repeats 5] [--out docs/benchmarks.md]

Prints a table of medians and writes it, with the machine, into the "Editing" section of docs/benchmarks.md
(other sections are kept) for the full 100,000-frame run, or into --out. Frame numbers of the cases scale
with --frames (at least 100).
"""

from __future__ import annotations

import argparse
import os
import sys
import time
import warnings
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "bench"))

from _report import machine, median_time, versions, write_section  # noqa: E402
from bench_bvh import make_motion  # noqa: E402

from mocap import edit  # noqa: E402
from mocap.errors import MocapWarning  # noqa: E402
from mocap.motion import change_units, change_up  # noqa: E402
from mocap.rotations import quat_from_rotvec  # noqa: E402

BAR_S = 1.0


def cases(m, fps: float):
    """(operation, parameters, callable) for every operation. Frame numbers are fractions of the take's
    length (the 100,000-frame numbers at the default size), so any ``--frames`` (100 or more) works."""
    rng = np.random.default_rng(0)
    n = m.n_frames
    if n < 100:
        raise SystemExit(f"--frames must be at least 100, not {n}")

    def at(fraction: float) -> int:
        return int(round(fraction * n))

    clip_len = max(2, at(0.01))
    blend = min(30, clip_len // 2)
    clip = edit.cut(m, clip_len, 2 * clip_len - 1)
    keys = [edit.Key(int(f), int(j), rotation=quat_from_rotvec(rng.normal(size=3) * 0.3))
            for f, j in zip(rng.integers(0, n, 20), rng.integers(0, m.skeleton.n_joints, 20), strict=True)]
    window = min(60, max(2, n // 50))
    # a take that is the interpolant of its frames at half the rate (as after resampling up): the way
    # down checks that the plain samples hold all of it and skips the low-pass (the whole take is read)
    upsampled = edit.resample(edit.resample(m, fps / 2, lowpass=False), fps)
    # marker trajectories of the same length: 60 markers, 20 gaps of 1-60 frames each (~1,260 runs)
    t = np.arange(n) / fps
    markers = (np.sin(2 * np.pi * rng.uniform(0.2, 2.0, (1, 60, 3)) * t[:, None, None])
               + 0.001 * rng.normal(size=(n, 60, 3)))
    for j in range(60):
        for a, length in zip(rng.integers(0, max(1, n - 60), 20), rng.integers(1, 61, 20), strict=True):
            markers[a:a + length, j] = np.nan
    return [
        ("cut", f"frames {at(0.1):,} to {at(0.9):,}", lambda: edit.cut(m, at(0.1), at(0.9))),
        ("copy", f"{clip_len:,} frames pasted at {at(0.5):,}, blend {blend}",
         lambda: edit.copy(m, 0, clip_len - 1, at=at(0.5), blend=blend)),
        ("paste", f"{clip_len:,}-frame clip over {at(0.4):,}:{at(0.6):,}, blend {blend}",
         lambda: edit.paste(m, clip, replace=(at(0.4), at(0.6)), blend=blend)),
        ("concat", f"the take after itself ({2 * n:,} frames), blend {blend}",
         lambda: edit.concat(m, m, blend=blend)),
        ("concat", f"frames 0 to {at(0.5) - 1:,} and from {at(0.7):,} on, blend {blend} (poses too far "
         "apart: the exact seam search runs)",
         lambda: edit.concat(edit.cut(m, 0, at(0.5) - 1), edit.cut(m, at(0.7)), blend=blend)),
        ("loop", f"blend {window}", lambda: edit.loop(m, window)),
        ("speed", "factor 2 (default: every frame kept, rate x 2)", lambda: edit.speed(m, 2)),
        ("speed", "factor 1.5, `--fps same` (anti-alias low-pass, cubic)",
         lambda: edit.speed(m, 1.5, fps="same")),
        ("speed", f"factor 0.5, `--fps same` ({2 * n:,} frames, cubic)",
         lambda: edit.speed(m, 0.5, fps="same")),
        ("speed", "factor 0.5, `--fps same`, slerp", lambda: edit.speed(m, 0.5, "slerp", fps="same")),
        ("resample", f"{fps:g} to 60 fps (anti-alias low-pass)", lambda: edit.resample(m, 60)),
        ("resample", f"{fps:g} to 100 fps (anti-alias low-pass)", lambda: edit.resample(m, 100)),
        ("resample", f"{fps:g} to 60 fps, no low-pass (`--no-lowpass`)",
         lambda: edit.resample(m, 60, lowpass=False)),
        ("resample", f"{fps:g} to {fps / 2:g} fps, the take up-sampled from {fps / 2:g} (no low-pass)",
         lambda: edit.resample(upsampled, fps / 2)),
        ("resample", f"{fps:g} to 240 fps ({int(round(n * 240 / fps)):,} frames)",
         lambda: edit.resample(m, 240)),
        ("timewarp", "2 keys, PCHIP map (up to 1.35 x as fast)",
         lambda: edit.timewarp(m, [(at(0.25), at(0.3)), (at(0.75), at(0.7))])),
        ("timewarp", "the same, `--lowpass` (anti-alias levels where it runs faster)",
         lambda: edit.timewarp(m, [(at(0.25), at(0.3)), (at(0.75), at(0.7))], lowpass=True)),
        ("reverse", "", lambda: edit.reverse(m)),
        ("rotate", "90 degrees about up, pivot root", lambda: edit.rotate(m, 90, pivot="root")),
        ("translate", "1, 2, 0 m", lambda: edit.translate(m, [1.0, 2.0, 0.0])),
        ("scale", "factor 1.2", lambda: edit.scale(m, 1.2)),
        ("mirror", "plane x = 0", lambda: edit.mirror(m)),
        ("warp", f"20 rotation keys, window {window} frames", lambda: edit.warp(m, keys, window)),
        ("filter", "Butterworth 6 Hz, order 4 (all joints, rotations and positions)",
         lambda: edit.butterworth(m, 6.0)),
        ("filter", "Savitzky-Golay, 11 frames, order 3", lambda: edit.savgol(m, 11, 3)),
        ("filter", "Gaussian, sigma 2 frames", lambda: edit.gaussian(m, 2.0)),
        ("filter", "median despiking, 5 frames", lambda: edit.median(m, 5)),
        ("filter", "markers (60, 20 gaps each): Butterworth 6 Hz, per run",
         lambda: edit.filter_markers(markers, fps, "butterworth", cutoff=6.0)),
        ("filter", "markers: Savitzky-Golay, 11 frames", lambda: edit.filter_markers(markers, fps, "savgol",
                                                                                      window=11)),
        ("filter", "markers: Gaussian, sigma 2 frames", lambda: edit.filter_markers(markers, fps, "gaussian",
                                                                                     sigma=2.0)),
        ("filter", "markers: median despiking, 5 frames", lambda: edit.filter_markers(markers, fps, "median",
                                                                                       window=5)),
    ]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--frames", type=int, default=100_000)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--only", help="run only the operations with this name")
    ap.add_argument("--out", help="markdown file to write the table into (default: docs/benchmarks.md, only "
                                  "for the full 100,000-frame run)")
    args = ap.parse_args()
    # the copy / paste cases' 10-frame fades between distant poses of the short warm-up take cannot stay
    # under the clips' speed: the library says so (MocapWarning); not what is measured here
    warnings.filterwarnings("ignore", category=MocapWarning)
    if args.out is None and args.frames == 100_000:
        args.out = str(ROOT / "docs" / "benchmarks.md")

    m = change_up(change_units(make_motion(args.frames), "m"), "z")
    # Warm up every case on a short take first (2,000 frames: long enough for the frequency-domain filter, so
    # every compiled kernel variant is made here): imports and one-time set-up are not the operation's time.
    t0 = time.perf_counter()
    for _, _, fn in cases(change_up(change_units(make_motion(2000), "m"), "z"), m.fps):
        fn()
    warm = time.perf_counter() - t0
    print(f"warm-up on a 2,000-frame take (imports; numba kernels compiled, or loaded from numba's cache): "
          f"{warm:.2f} s", flush=True)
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
    if args.only or args.out is None:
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
        f"Versions: {versions('numpy', 'scipy', 'numba')}.",
        "",
        text,
        "",
        "Where the time goes: the filters' per-sample work runs in compiled numba kernels "
        "(`mocap/edit/_jit.py`, strict IEEE arithmetic, on chunks of joints shared by two threads) that "
        "read and write the take's own (frames, joints, 4) layout: gather frames last with hemisphere "
        "continuity, a triple box mean, the log map, the row filter on 360 rows (60 rotations as rotation "
        "vectors, 180 position channels), then the exponential map renormalised and scattered straight "
        "back. The Butterworth runs as its gain in the frequency domain (a real FFT and its inverse per "
        "row, whatever the order, so the order-8 anti-alias filter of `speed --fps same` above 1 and "
        "`resample` to a lower rate costs what order 4 does), and is fused with the resampling spline there. "
        "Marker filters: runs of similar length (4 classes per doubling) laid out in rows with their own end "
        "padding by a compiled kernel and filtered together, so the Python loop is over classes, not runs. "
        "Before it, a check whether the plain samples reproduce the input (interpolated back, chunk by chunk "
        "of 4,096 output frames): a take that needs the filter fails it on the first chunk (a few ms); one "
        "up-sampled from the output's rate passes it on all of them and is sampled without the filter (its "
        "row: the check reads the whole take). `speed` without `--fps` keeps the frames. Resampling is "
        "a compiled tridiagonal solve per chunk of channels and one compiled pass of 4 spline weights per "
        "output frame (quaternions renormalised as written); `slerp` evaluates two sines per output "
        f"rotation. Warm-up (imports, and the numba kernels compiled or loaded from numba's cache) before "
        f"the timings: {warm:.1f} s.",
        "",
    ]
    out = Path(args.out)
    write_section(out, "## Editing", section)
    print(f"wrote {out}")


if __name__ == "__main__":
    main()

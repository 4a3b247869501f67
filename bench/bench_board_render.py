"""Benchmark: render the calibration board images of a synthetic capture (8 cameras of 2048x1088 around a
4 x 4 x 2 m volume, a ChArUco board waved through it) and encode them as PNG.

    python bench/bench_board_render.py [--poses 60] [--threads 1] [--supersample 3] [--out docs/benchmarks.md]

Times every view with at least 30% of the corners visible (as `render_calibration_images` renders them):
rendering alone, then rendering plus PNG encoding. Writes the "Board rendering" section of
docs/benchmarks.md, keeping the other sections.
"""

from __future__ import annotations

import argparse
import os
import platform
import statistics
import sys
import time
from pathlib import Path

import cv2
import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from mocap.calibrate.boards import parse_board  # noqa: E402
from mocap.synth.board_render import render_board_view, visible_corners  # noqa: E402
from mocap.synth.calibration_data import board_wave_poses, encode_png, floor_pose  # noqa: E402
from mocap.synth.rig import make_rig  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _report import machine, write_section  # noqa: E402

SECTION = "## Board rendering"


def close_poses(spec, rig, c, n: int, fill: float = 0.6):
    """``n`` poses of the board on camera c's optical axis, near enough that it spans ``fill`` of the image
    width, tilted 0 to 50 degrees: the expensive views."""
    R, t = rig.R[c], rig.tvec[c]
    d = rig.K[c, 0, 0] * spec.size[0] / (fill * rig.sizes[c, 0])
    poses = []
    for k in range(n):
        tilt = np.radians(50.0 * k / max(n - 1, 1))
        Rb_cam = cv2.Rodrigues(np.array([0.0, tilt, 0.0]))[0]  # board frame = camera frame, turned about y
        centre_cam = np.array([0.0, 0.0, d])
        t_cam = centre_cam - Rb_cam @ [spec.size[0] / 2, spec.size[1] / 2, 0]
        Rw = R.T @ Rb_cam  # board -> world
        poses.append((cv2.Rodrigues(Rw)[0].ravel(), R.T @ (t_cam - t)))
    return poses


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--poses", type=int, default=60)
    ap.add_argument("--cameras", type=int, default=8)
    ap.add_argument("--board", default="charuco:7x5:0.16:0.12:DICT_4X4_50")
    ap.add_argument("--threads", type=int, default=1, help="OpenCV threads (cv2.setNumThreads)")
    ap.add_argument("--supersample", type=int, default=3)
    ap.add_argument("--out", default=str(ROOT / "docs" / "benchmarks.md"))
    ap.add_argument("--no-write", action="store_true")
    args = ap.parse_args()
    cv2.setNumThreads(args.threads)
    load = os.getloadavg()[0]

    lo, hi = (-2.0, -2.0, 0.0), (2.0, 2.0, 2.0)
    spec = parse_board(args.board)
    rig = make_rig(lo, hi, args.cameras, seed=1)
    poses = board_wave_poses(lo, hi, args.poses, seed=1, spec=spec) + [floor_pose(spec)]
    wave = {c: [p for p in poses if visible_corners(spec, rig, c, p)[1].mean() >= 0.3]
            for c in range(rig.n_cameras)}
    close = {c: close_poses(spec, rig, c, 6) for c in range(rig.n_cameras)}

    def run(c, views, encode: bool) -> list[float]:
        times = []
        for k, p in enumerate(views):
            rng = np.random.default_rng(k)
            t = time.perf_counter()
            img = render_board_view(spec, rig, c, p, blur_sigma_px=0.75, noise_std=2.0, exposure=(1.1, -3.0),
                                    rng=rng, supersample=args.supersample)
            if encode:
                encode_png(img)
            times.append(time.perf_counter() - t)
        return times

    # camera-major like render_calibration_images: a camera's ray map is built once (timed apart), then
    # every view of that camera is rendered
    times = {k: [] for k in ("wave", "wave+png", "close", "close+png")}
    setup = []
    for c in range(rig.n_cameras):
        t0 = time.perf_counter()
        render_board_view(spec, rig, c, poses[0], rng=np.random.default_rng(0))
        setup.append(time.perf_counter() - t0)
        for name, views in (("wave", wave[c]), ("close", close[c])):
            times[name] += run(c, views, False)
            times[name + "+png"] += run(c, views, True)
    t_setup = statistics.median(setup)
    n_wave = sum(len(v) for v in wave.values())
    n_close = sum(len(v) for v in close.values())
    size = rig.sizes[0].astype(int)
    table = ["| views | step | images/s | median ms | mean ms |", "|---|---|---|---|---|"]
    for key, label in (("wave", f"wave ({n_wave})"), ("close", f"close-up ({n_close})")):
        for step, k in (("render", key), ("render + PNG (`encode_png`)", key + "+png")):
            t = times[k]
            table.append(f"| {label} | {step} | {len(t) / sum(t):.1f} | {statistics.median(t) * 1e3:.1f} | "
                         f"{statistics.fmean(t) * 1e3:.1f} |")
    print("\n".join(table))
    print(f"per-camera ray map {t_setup:.2f} s")
    ss_text = f"{args.supersample}x{args.supersample}"
    lines = [
        f"`python bench/bench_board_render.py`: `{spec.spec}` seen by {rig.n_cameras} cameras of "
        f"{size[0]}x{size[1]} (`make_rig`, a 4 x 4 x 2 m volume, cameras 7-9 m from its centre). *wave*: "
        f"the views with at least 30% of the corners visible of {len(poses) - 1} wave poses and the floor "
        f"pose (the board spans about 100-250 px); *close-up*: 6 poses per camera with the board 60% of the "
        f"image wide, tilted 0-50 degrees (about 1200 x 850 px). {ss_text} samples per edge pixel, blur "
        f"0.75 px, noise, exposure; OpenCV threads: {args.threads}. Building a camera's ray map (once, "
        f"cached; not in the timings): {t_setup:.2f} s.",
        "",
        f"Machine: {machine()}, load average {load:.1f} at the start (other work on the machine slows the "
        f"timings). Versions: Python {platform.python_version()}, numpy {np.__version__}, "
        f"OpenCV {cv2.__version__}.",
        "",
        *table,
        "",
    ]
    if not args.no_write:
        write_section(Path(args.out), SECTION, lines)
        print(f"wrote {args.out}")


if __name__ == "__main__":
    main()

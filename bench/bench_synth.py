"""Benchmark: a 10 s, 120 Hz, 8-camera synthetic capture (2D detections and every truth file), made by
`mocap synth --no-calibration`'s code path; board rendering has its own script (bench_board_render.py).

    python bench/bench_synth.py [--duration 10] [--cameras 8] [--repeats 3] [--out docs/benchmarks.md]
"""

from __future__ import annotations

import argparse
import shutil
import statistics
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(Path(__file__).resolve().parent))

from _report import machine, versions, write_section  # noqa: E402

from mocap.synth.session import SynthOptions, make_session  # noqa: E402


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--duration", type=float, default=10.0)
    ap.add_argument("--cameras", type=int, default=8)
    ap.add_argument("--motion", default="walk")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--out", default=str(ROOT / "docs" / "benchmarks.md"))
    args = ap.parse_args()

    opt = SynthOptions(motion=args.motion, cameras=args.cameras, duration=args.duration, calibration=False)
    totals, stages, summary = [], {}, None
    tmp = Path(tempfile.mkdtemp(prefix="mocap-bench-synth-"))
    try:
        for i in range(args.repeats):
            t0 = time.perf_counter()
            summary = make_session(tmp / f"s{i}", opt)
            totals.append(time.perf_counter() - t0)
            for k, v in summary["seconds"].items():
                stages.setdefault(k, []).append(v)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    med = statistics.median(totals)
    rows = ["| stage | median |", "|---|---|"]
    rows += [f"| {k} | {statistics.median(v):.2f} s |" for k, v in stages.items()]
    rows.append(f"| **total** (target < 10 s) | **{med:.2f} s** |")
    table = "\n".join(rows)
    print(table)
    c = summary["capture"]
    lines = [
        f"`python bench/bench_synth.py`: preset `{args.motion}`, {args.duration:g} s at 120 Hz "
        f"({summary['frames']} frames), {summary['markers']} markers, {summary['cameras']} cameras of "
        f"2048x1088; detections CSV and the truth files (calibration, TRC, BVH, marker set) written; medians "
        f"of {args.repeats} runs. {summary['detections']} detections: {c.get('occluded', 0)} marker-camera "
        f"pairs occluded by the body, {c.get('merged', 0)} merged, {c.get('dropped', 0)} dropped, "
        f"{c.get('ghosts', 0)} ghosts.",
        "",
        f"Machine: {machine()}. Versions: {versions('numpy', 'scipy', 'opencv-contrib-python-headless')}.",
        "",
        table,
        "",
    ]
    write_section(Path(args.out), "## Synthetic capture", lines)
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()

"""Benchmark: read and write a 20,000-frame, 40-marker C3D file (a 167 s take at 120 Hz with gaps and
residuals), next to ezc3d reading the same file, and the same take as TRC for comparison.

    python bench/bench_c3d.py [--frames 20000] [--markers 40] [--repeats 5] [--out docs/benchmarks.md]

Prints a table and writes it, with the machine and versions, into the "C3D marker files" section of
docs/benchmarks.md (other sections are kept).
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "bench"))

from _report import machine, median_time, versions, write_section  # noqa: E402

from mocap.io.c3d import read_c3d, write_c3d  # noqa: E402
from mocap.io.trc import read_trc, write_trc  # noqa: E402
from mocap.markerset import Markers  # noqa: E402


def make_take(n_frames: int, n_markers: int, seed: int = 0) -> Markers:
    """Smooth random trajectories (metres, Z-up) with 2 % of the samples in gaps of 1..30 frames and
    residuals of 0.1..1 mm."""
    rng = np.random.default_rng(seed)
    t = np.arange(n_frames) / 120.0
    freq = rng.uniform(0.2, 2.0, (1, n_markers, 3))
    pos = 0.3 * np.sin(2 * np.pi * freq * t[:, None, None] + rng.uniform(0, 6, (1, n_markers, 3)))
    pos[..., 2] += 1.0
    n_gaps = max(1, int(0.02 * n_frames * n_markers / 15))
    starts, lengths = rng.integers(0, n_frames, n_gaps), rng.integers(1, 31, n_gaps)
    marker = rng.integers(0, n_markers, n_gaps)
    missing = np.zeros((n_frames, n_markers), bool)
    idx = (starts[:, None] + np.arange(30)).clip(max=n_frames - 1)
    keep = np.arange(30) < lengths[:, None]
    missing[idx[keep], np.broadcast_to(marker[:, None], idx.shape)[keep]] = True
    pos[missing] = np.nan
    res = rng.uniform(1e-4, 1e-3, (n_frames, n_markers))
    return Markers(tuple(f"M{i:03d}" for i in range(n_markers)), pos, 120.0, residuals=res)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--frames", type=int, default=20_000)
    ap.add_argument("--markers", type=int, default=40)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--out", default=str(ROOT / "docs" / "benchmarks.md"))
    args = ap.parse_args()
    import ezc3d

    take = make_take(args.frames, args.markers)
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    with tempfile.TemporaryDirectory() as d:
        c3d, trc = Path(d) / "take.c3d", Path(d) / "take.trc"
        write_c3d(c3d, take)
        write_trc(trc, take)
        back = read_c3d(c3d)  # the benchmark is of a correct reader: check it first
        assert np.array_equal(np.isnan(back.positions), np.isnan(take.positions))
        assert np.nanmax(np.abs(back.positions - take.positions)) < 1e-6
        size = c3d.stat().st_size
        rows = [
            ("read C3D (mocap.io.c3d)", median_time(lambda: read_c3d(c3d), args.repeats)),
            ("read C3D (ezc3d.c3d)", median_time(lambda: ezc3d.c3d(str(c3d)), args.repeats)),
            ("write C3D (mocap.io.c3d)", median_time(lambda: write_c3d(c3d, take), args.repeats)),
            ("read TRC (mocap.io.trc)", median_time(lambda: read_trc(trc), args.repeats)),
            ("write TRC (mocap.io.trc)", median_time(lambda: write_trc(trc, take), args.repeats)),
        ]
    ours, peer = rows[0][1], rows[1][1]
    for what, t in rows:
        print(f"{what:<28} {t * 1e3:8.0f} ms")
    print(f"ezc3d / ours, reading: {peer / ours:.1f}x")
    table = ["| step | median |", "|---|---|"] + [f"| {w} | {t * 1e3:.0f} ms |" for w, t in rows]
    section = [
        f"`python bench/bench_c3d.py`: a {args.frames:,}-frame, {args.markers}-marker take at 120 Hz "
        f"(2 % of the samples in gaps, residuals set), written as C3D (float storage, {size / 1e6:.1f} MB) "
        f"and as TRC; medians of {args.repeats} runs. The ezc3d row reads the same file with ezc3d "
        "(everything: parameters, points, residuals, camera masks): "
        f"our reader is {peer / ours:.1f}x faster.",
        "",
        f"Machine: {machine()}, load average {load:.1f} at the start. "
        f"Versions: {versions('numpy', 'ezc3d')}.",
        "",
        "\n".join(table),
        "",
    ]
    write_section(Path(args.out), "## C3D marker files", section)
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()

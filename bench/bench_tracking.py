"""Benchmark: tracking, labelling and gap filling of 60 s of the synthetic walk at 120 Hz.

The 3D points are the true markers (39 Plug-in Gait markers of the built-in subject) with 0.3 mm noise,
0.2 % dropouts, about 4 occlusion gaps of 1-40 frames per marker, 0.3 random ghosts per frame in the volume
and 0.05 per frame next to real markers for 1-6 frames, shuffled within each frame
(`mocap.reconstruct._track_synth.synthetic_points`): the back half of `mocap reconstruct` without the
triangulation.

    python bench/bench_tracking.py [--duration 60] [--repeats 3] [--out docs/benchmarks.md]

Prints a table of medians and the quality figures, and writes them into the "Tracking, labelling and gap
filling" section of docs/benchmarks.md (other sections are kept).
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

from mocap.reconstruct._track_synth import synthetic_points  # noqa: E402
from mocap.reconstruct.gapfill import fill_gaps  # noqa: E402
from mocap.reconstruct.labelling import label_trajectories  # noqa: E402
from mocap.reconstruct.tracking import track  # noqa: E402
from mocap.synth.markers import marker_trajectories  # noqa: E402
from mocap.synth.motions import make_motion  # noqa: E402
from mocap.synth.subject import subject_markerset, subject_skeleton  # noqa: E402

TITLE = "## Tracking, labelling and gap filling"
BUDGET_TRACK_S = 5.0


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--duration", type=float, default=60.0)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--out", help="markdown file (default: docs/benchmarks.md for the 60 s run)")
    args = ap.parse_args()
    if args.out is None and args.duration == 60.0:
        args.out = str(ROOT / "docs" / "benchmarks.md")

    ms, sk = subject_markerset(), subject_skeleton()
    truth = marker_trajectories(make_motion("walk", args.duration), ms)
    pts, keep = synthetic_points(truth, seed=args.seed)
    rate = truth.rate
    # warm-up (imports, caches) on a short clip
    short, _ = synthetic_points(marker_trajectories(make_motion("walk", 1.0), ms), seed=0)
    fill_gaps(label_trajectories(track(short, rate), ms, sk)[0], markerset=ms)

    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    tracks = track(pts, rate)
    labelled, info = label_trajectories(tracks, ms, sk)
    filled = fill_gaps(labelled, markerset=ms)
    times = {
        "track": median_time(lambda: track(pts, rate), args.repeats),
        "label": median_time(lambda: label_trajectories(tracks, ms, sk), args.repeats),
        "fill": median_time(lambda: fill_gaps(labelled, markerset=ms), max(args.repeats, 1)),
    }
    total = sum(times.values())

    # Quality against the truth.
    vis = labelled.visible()
    err = np.linalg.norm(labelled.positions - truth.positions, axis=-1)
    right = vis & (err < 0.003)
    wrong = vis & ~right
    f, m = np.nonzero(wrong)
    dmin = (np.linalg.norm(labelled.positions[f, m][:, None] - truth.positions[f], axis=-1).min(axis=1)
            if f.size else np.zeros(0))
    ghosts = int((dmin > 0.003).sum())
    n_out = int(vis.sum())
    acc = right.sum() / max(n_out, 1)
    recall = right.sum() / max(int(keep.sum()), 1)
    new = filled.filled & ~vis
    ferr = np.linalg.norm(filled.positions - truth.positions, axis=-1)[new]
    # split the fills by gap length: spline (<= 10 frames) and rigid (longer)
    from mocap.reconstruct.gapfill import interior_gaps

    short_mask = np.zeros_like(new)
    for mk, s, e in interior_gaps(vis):
        if e - s <= 10:
            short_mask[s:e, mk] = True
    e_sp = np.linalg.norm(filled.positions - truth.positions, axis=-1)[new & short_mask]
    e_rg = np.linalg.norm(filled.positions - truth.positions, axis=-1)[new & ~short_mask]

    rows = [("track", times["track"]), ("label", times["label"]), ("gap fill", times["fill"]),
            ("all three", total)]
    for name, t in rows:
        print(f"{name:<10} {t:7.2f} s")
    print(f"points {len(pts):,}, trajectories {tracks.n_markers}, labelled {info['used']}, "
          f"accuracy {acc:.5f}, ghosts {ghosts} of {n_out}, recall {recall:.4f}")
    print(f"filled {int(new.sum())} samples: spline median {np.median(e_sp) * 1e3:.2f} mm, "
          f"rigid median {np.median(e_rg) * 1e3 if e_rg.size else float('nan'):.2f} mm")
    if args.out is None:
        return
    n_frames = truth.n_frames

    def mm(a, q):
        return f"{np.percentile(a, q) * 1e3:.2f}" if a.size else "-"

    section = [
        f"`python bench/bench_tracking.py`: {args.duration:g} s of the synthetic walk at {rate:g} Hz "
        f"({n_frames:,} frames, {truth.n_markers} markers), {len(pts):,} unlabelled 3D points: the true "
        "markers with 0.3 mm noise, 0.2 % dropouts, about 4 occlusion gaps of 1-40 frames per marker, 0.3 "
        "random ghosts per frame in the volume and 0.05 per frame next to real markers for 1-6 frames "
        "(`mocap.reconstruct._track_synth.synthetic_points`, seed "
        f"{args.seed}). Medians of {args.repeats} runs, one core.",
        "",
        f"Machine: {machine()}, load average {load:.1f} at the start (a shared machine: timings vary by "
        f"up to a factor of two between runs). Versions: {versions('numpy', 'scipy')}.",
        "",
        "| step | median | budget |",
        "|---|---|---|",
        f"| track (`mocap.reconstruct.tracking.track`) | {times['track']:.2f} s | {BUDGET_TRACK_S:g} s |",
        f"| label (`labelling.label_trajectories`) | {times['label']:.2f} s | |",
        f"| gap fill (`gapfill.fill_gaps`, with the marker set) | {times['fill']:.2f} s | |",
        f"| all three | {total:.2f} s | (the whole reconstruction: 20 s) |",
        "",
        "| quality (against the truth) | value | bar |",
        "|---|---|---|",
        f"| trajectories from tracking | {tracks.n_markers} | |",
        f"| labelled marker-frames with the right label | {acc * 100:.3f} % | >= 99.9 % |",
        f"| ghosts in the output | {ghosts} of {n_out:,} ({ghosts / max(n_out, 1) * 100:.3f} %) | < 0.1 % |",
        f"| kept true samples that come out labelled | {recall * 100:.2f} % | |",
        f"| spline fills (gaps <= 10 frames): median / 95th pct error | {mm(e_sp, 50)} / {mm(e_sp, 95)} mm"
        " | |",
        f"| rigid fills (longer gaps, head and pelvis): median / 95th pct | {mm(e_rg, 50)} / "
        f"{mm(e_rg, 95)} mm | |",
        f"| samples filled | {int(new.sum()):,} | |",
        "",
        f"Fill error over all {int(new.sum()):,} filled samples: median {mm(ferr, 50)} mm, 95th percentile "
        f"{mm(ferr, 95)} mm, max {np.max(ferr) * 1e3 if ferr.size else 0:.1f} mm (a 10-frame gap over a "
        "heel strike is the worst case for any spline).",
        "",
    ]
    out = Path(args.out)
    write_section(out, TITLE, section)
    print(f"wrote {out}")


if __name__ == "__main__":
    main()

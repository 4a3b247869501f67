"""Benchmark: read and write a 10,000-frame, 60-joint BVH and compute every joint's world position for every
frame, next to bvhio (`readAsHierarchy` / `writeBvh`) on the same file.

    python bench/bench_bvh.py [--frames 10000] [--repeats 5] [--no-peer] [--out docs/benchmarks.md]

Prints a table and writes it, with the machine and versions, into the BVH section of docs/benchmarks.md.
bvhio is in the optional `bench` extra (pip install '.[bench]'); without it the peer columns are skipped.
"""

from __future__ import annotations

import argparse
import re
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from mocap.io._numparse import parse_floats  # noqa: E402
from mocap.io.bvh import format_bvh, read_bvh, write_bvh  # noqa: E402
from mocap.kinematics import forward_kinematics  # noqa: E402
from mocap.motion import Motion  # noqa: E402
from mocap.rotations import quat_from_euler  # noqa: E402
from mocap.skeleton import Skeleton  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _report import machine, median_time, versions, write_section  # noqa: E402

ROT = ("Zrotation", "Xrotation", "Yrotation")
POS = ("Xposition", "Yposition", "Zposition")


def make_motion(n_frames: int, n_joints: int = 60, seed: int = 0) -> Motion:
    """A 60-joint tree (spine, neck, four limbs, fingers) with smooth random motion, in centimetres, Y-up;
    every joint has 6 channels like the professional takes in ../shared/data/bvh."""
    rng = np.random.default_rng(seed)
    parents = [-1]
    for j in range(1, n_joints):  # a bushy tree: mostly chains, branching every few joints
        parents.append(j - 1 if rng.random() < 0.7 else int(rng.integers(0, j)))
    offsets = rng.normal(0, 8, size=(n_joints, 3))
    sk = Skeleton(tuple(f"joint_{j:02d}" for j in range(n_joints)), parents, offsets,
                  tuple(POS + ROT for _ in range(n_joints)), units="cm", up="y")
    t = np.arange(n_frames) / 120.0
    freq = rng.uniform(0.2, 2.0, size=(1, n_joints, 3))
    phase = rng.uniform(0, 2 * np.pi, size=(1, n_joints, 3))
    amp = rng.uniform(5, 80, size=(1, n_joints, 3))
    angles = amp * np.sin(2 * np.pi * freq * t[:, None, None] + phase)
    rot = quat_from_euler(angles, "ZXY", degrees=True)
    pos = offsets[None] + rng.normal(0, 0.01, size=(n_frames, n_joints, 3))
    return Motion(sk, rot, pos, 1 / 120)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--frames", type=int, default=10_000)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--peer-repeats", type=int, default=3)
    ap.add_argument("--peer-fk-frames", type=int, default=500,
                    help="bvhio's per-frame FK is slow: time this many frames and scale to --frames")
    ap.add_argument("--no-peer", action="store_true")
    ap.add_argument("--out", default=str(ROOT / "docs" / "benchmarks.md"))
    args = ap.parse_args()

    try:
        import bvhio
    except ImportError:
        bvhio = None
    if args.no_peer:
        bvhio = None

    motion = make_motion(args.frames)
    tmp = Path(tempfile.mkdtemp(prefix="mocap-bench-"))
    src = tmp / "take.bvh"
    write_bvh(motion, src)
    size_mb = src.stat().st_size / 1e6
    data = src.read_bytes()
    body = data[re.search(rb"Frame Time:[^\n]*\n", data).end():]
    rows = []  # (what, mocap seconds, peer seconds or None, note)

    t_read = median_time(lambda: read_bvh(src), args.repeats)
    t_parse = median_time(lambda: parse_floats(body), args.repeats)
    m = read_bvh(src)
    t_write = median_time(lambda: write_bvh(m, tmp / "out.bvh"), args.repeats)
    t_format = median_time(lambda: format_bvh(m), args.repeats)
    rot, pos = m.rotations, m.positions
    t_fk = median_time(lambda: forward_kinematics(m.skeleton, rot, pos), args.repeats)

    from mocap._jax import configure_jax

    jax = configure_jax()  # float64 and the persistent compilation cache
    import jax.numpy as jnp

    fk_jit = jax.jit(lambda r, p: forward_kinematics(m.skeleton, r, p)[1])
    jr, jp = jnp.asarray(rot), jnp.asarray(pos)
    t0 = time.perf_counter()
    fk_jit(jr, jp).block_until_ready()
    t_compile = time.perf_counter() - t0
    t_fk_jax = median_time(lambda: fk_jit(jr, jp).block_until_ready(), args.repeats)

    peer_read = peer_write = peer_fk = None
    if bvhio is not None:
        peer_read = median_time(lambda: bvhio.readAsHierarchy(str(src)), args.peer_repeats)
        container = bvhio.readAsBvh(str(src))
        peer_write = median_time(lambda: bvhio.writeBvh(str(tmp / "peer.bvh"), container, percision=6),
                                 args.peer_repeats)
        root = bvhio.readAsHierarchy(str(src))
        joints = [j for j, _, _ in root.layout()]
        n = min(args.peer_fk_frames, args.frames)

        def peer_fk_run():
            out = np.empty((n, len(joints), 3))
            for f in range(n):
                root.loadPose(f)
                for k, j in enumerate(joints):
                    p = j.PositionWorld
                    out[f, k] = (p.x, p.y, p.z)
            return out

        peer_fk = median_time(peer_fk_run, args.peer_repeats) * (args.frames / n)
        # Same answer: bvhio's world positions against ours for the timed frames (file units, Y-up).
        ours = read_bvh(src, to_units="cm", to_up="y").world_positions()[:n]
        theirs = peer_fk_run()
        names = [j.Name for j in joints]
        order = [m.skeleton.index(nm) for nm in names]
        agree = float(np.abs(ours[:, order] - theirs).max())
    else:
        agree = None

    n_ch = m.skeleton.n_channels
    rows.append(("read BVH (`read_bvh` / `readAsHierarchy`)", t_read, peer_read,
                 f"{size_mb / t_read:.0f} MB/s of BVH text"))
    rows.append(("  of which MOTION numbers (`parse_floats`)", t_parse, None,
                 f"{len(body) / 1e6 / t_parse:.0f} MB/s"))
    rows.append(("write BVH (`write_bvh` / `writeBvh`)", t_write, peer_write,
                 f"format only: {t_format * 1e3:.0f} ms"))
    rows.append((f"forward kinematics, {args.frames} frames, numpy", t_fk, peer_fk,
                 "bvhio: loadPose + PositionWorld per frame"
                 + (f", timed on {min(args.peer_fk_frames, args.frames)} frames and scaled"
                    if bvhio is not None else "")))
    rows.append((f"forward kinematics, {args.frames} frames, JAX jit (run)", t_fk_jax, None,
                 f"first call {t_compile * 1e3:.0f} ms (compile, or load from the persistent cache), "
                 "once per skeleton and frame bucket"))

    def fmt(s):
        return "-" if s is None else (f"{s * 1e3:.1f} ms" if s < 10 else f"{s:.1f} s")

    head = ["operation", "mocap", "bvhio", "ratio", "note"]
    table = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for what, ours_t, peer_t, note in rows:
        ratio = f"{peer_t / ours_t:.0f}x" if peer_t else "-"
        table.append(f"| {what} | {fmt(ours_t)} | {fmt(peer_t)} | {ratio} | {note} |")
    text = "\n".join(table)
    print(text)
    if agree is not None:
        print(f"bvhio and mocap world positions agree to {agree:.2e} cm")

    lines = [
        f"`python bench/bench_bvh.py` on a generated {args.frames}-frame, {m.skeleton.n_joints}-joint BVH "
        f"({n_ch} channels, every joint with 6 like the professional takes, {size_mb:.1f} MB), medians of "
        f"{args.repeats} runs (bvhio: {args.peer_repeats}).",
        "",
        f"Machine: {machine()}. Versions: {versions('numpy', 'scipy', 'jax', 'bvhio')}.",
        "",
        text,
        "",
    ]
    if agree is not None:
        lines += [f"bvhio's world positions and ours agree to {agree:.1e} cm on the timed frames (bvhio "
                  "computes in float32).", ""]
    out = Path(args.out)
    write_section(out, "## BVH: read, write, forward kinematics", lines)
    print(f"wrote {out}")


if __name__ == "__main__":
    main()

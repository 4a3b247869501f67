"""Benchmark: `mocap.solve.solve` against OpenSim's InverseKinematicsTool on the same TRC.

The take: the built-in subject (`mocap.synth.subject`, 59 degrees of freedom, 39 Plug-in Gait markers)
walking (`mocap.synth.motions.walk`) with 1 mm (per axis) Gaussian marker noise, seed 0. OpenSim's model is
built in code from the same skeleton and marker set: one body per joint, a FreeJoint at the root and a
BallJoint at every other joint (markers on the same bodies at the same offsets), IK at its default accuracy
(1e-5) with unit marker weights; its .mot output is read back and its joint positions computed with the
model. Frames per second, marker RMS and mean joint position error against the truth for both; the ratio.
Compile time (cold: a fresh persistent cache, in a subprocess; warm: from that cache) apart from solve time.

    python bench/bench_solve.py [--duration 10] [--repeats 3] [--no-opensim] [--no-write]
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from bench._report import machine, median_time, versions, write_section  # noqa: E402


def make_take(duration: float, seed: int = 0):
    from mocap.markerset import Markers
    from mocap.synth.markers import marker_trajectories
    from mocap.synth.motions import walk
    from mocap.synth.subject import subject_markerset, subject_skeleton

    sk, ms = subject_skeleton(), subject_markerset()
    motion = walk(duration)
    tr = marker_trajectories(motion, ms)
    rng = np.random.default_rng(seed)
    take = Markers(tr.names, tr.positions + rng.normal(0.0, 0.001, tr.positions.shape), tr.rate)
    return sk, ms, motion, take, tr


def _compile_probe(cache: str, duration: float) -> dict:
    """Run one solve in a subprocess with ``cache`` as the persistent compilation cache."""
    code = "; ".join([
        "import json, sys", f"sys.path.insert(0, {str(ROOT)!r})", "from bench.bench_solve import make_take",
        "from mocap.solve import solve", f"sk, ms, motion, take, tr = make_take({duration!r})",
        "r = solve(take, sk, ms)",
        "print(json.dumps({'compile_s': r.report['compile_s'], 'solve_s': r.report['solve_s']}))"])
    env = dict(os.environ, MOCAP_JAX_CACHE=cache)
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, check=True)
    return json.loads(out.stdout.strip().splitlines()[-1])


opensim_cpu: list[float] = []


def opensim_ik(sk, ms, take, workdir: Path):
    """Build the ball-joint model, run the IK tool on the TRC, return (seconds, joint positions (F, J, 3),
    mean marker RMS in metres)."""
    import opensim as osim

    from mocap.io.trc import write_trc
    from mocap.synth.subject import rest_positions

    model = osim.Model()
    model.setName("mocap_subject_ball_joints")
    bodies = []
    for j, name in enumerate(sk.names):
        body = osim.Body(name, 1.0, osim.Vec3(0), osim.Inertia(0.01, 0.01, 0.01))
        model.addBody(body)
        bodies.append(body)
        p = sk.parents[j]
        if p < 0:
            joint = osim.FreeJoint(name + "_joint", model.getGround(), osim.Vec3(*sk.offsets[j]),
                                   osim.Vec3(0), body, osim.Vec3(0), osim.Vec3(0))
        else:
            joint = osim.BallJoint(name + "_joint", bodies[p], osim.Vec3(*sk.offsets[j]), osim.Vec3(0),
                                   body, osim.Vec3(0), osim.Vec3(0))
        model.addJoint(joint)
    for n, jn, off in zip(ms.names, ms.joints, ms.offsets, strict=True):
        model.addMarker(osim.Marker(n, bodies[sk.index(jn)], osim.Vec3(*off)))
    model.finalizeConnections()
    state = model.initSystem()
    del rest_positions
    trc = workdir / "take.trc"
    write_trc(trc, take, units="m", up="z")  # the model is Z-up too: no axis change on either side
    tasks = osim.IKTaskSet()
    for n in ms.names:
        t = osim.IKMarkerTask()
        t.setName(n)
        t.setWeight(1.0)
        t.setApply(True)
        tasks.cloneAndAppend(t)
    tool = osim.InverseKinematicsTool()
    tool.setModel(model)
    tool.set_IKTaskSet(tasks)
    tool.setMarkerDataFileName(str(trc))
    tool.setStartTime(float(take.times[0]))
    tool.setEndTime(float(take.times[-1]))
    mot = workdir / "ik.mot"
    tool.setOutputMotionFileName(str(mot))
    tool.set_report_errors(True)
    tool.setResultsDir(str(workdir))
    t0 = time.perf_counter()
    c0 = time.process_time()
    tool.run()
    seconds = time.perf_counter() - t0
    opensim_cpu.append(time.process_time() - c0)
    # Read the coordinates back and place the bodies with the model.
    table = osim.TimeSeriesTable(str(mot))
    labels = list(table.getColumnLabels())
    values = np.array([[table.getDependentColumn(c)[i] for c in labels] for i in range(table.getNumRows())])
    in_degrees = True
    coords = model.getCoordinateSet()
    idx = [labels.index(coords.get(i).getName()) for i in range(coords.getSize())]
    world = np.empty((values.shape[0], sk.n_joints, 3))
    for f in range(values.shape[0]):  # a bench-only loop: OpenSim's API is per state
        for i, c in enumerate(idx):
            co = coords.get(i)
            v = values[f, c]
            if in_degrees and co.getMotionType() == 1:  # rotational
                v = np.radians(v)
            co.setValue(state, v, False)
        model.realizePosition(state)
        for j, b in enumerate(bodies):
            p = b.getPositionInGround(state)
            world[f, j] = (p.get(0), p.get(1), p.get(2))
    err_file = next(workdir.glob("*ik_marker_errors.sto"), None)
    rms = None
    if err_file is not None:
        et = osim.TimeSeriesTable(str(err_file))
        col = et.getDependentColumn("marker_error_RMS")
        rms = float(np.mean([col[i] for i in range(et.getNumRows())]))
    return seconds, world, rms


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=10.0, help="seconds of walk at 120 fps (default 10)")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--no-opensim", action="store_true")
    ap.add_argument("--no-write", action="store_true", help="do not update docs/benchmarks.md")
    args = ap.parse_args(argv)

    from mocap.solve import SolveOptions, solve

    sk, ms, motion, take, truth = make_take(args.duration)
    F = take.n_frames
    with tempfile.TemporaryDirectory() as cache:
        cold = _compile_probe(cache, args.duration)
        warm = _compile_probe(cache, args.duration)
    solve(take, sk, ms)  # compiles (or loads) in this process
    per_frame = SolveOptions(smooth_window=0)
    solve(take, sk, ms, options=per_frame)
    truth_world = motion.world_positions()
    noise = float(np.sqrt(np.mean(np.sum((take.positions - truth.positions) ** 2, axis=-1))))
    rows = []
    reports = {}
    cpu = {}
    for label, opts in (("mocap solve, defaults (per-frame IK + temporal pass)", None),
                        ("mocap solve, smooth_window=0 (per-frame IK only)", per_frame)):
        wall = median_time(lambda o=opts: solve(take, sk, ms, options=o), args.repeats)
        c0 = time.process_time()
        last = solve(take, sk, ms, options=opts)
        cpu[label] = time.process_time() - c0
        err = np.linalg.norm(last.motion.world_positions() - truth_world, axis=-1).mean()
        rows.append((label + ": IK", F / last.report["solve_s"], last.report["marker_rms_m"], err))
        rows.append((label + ": whole call", F / wall, last.report["marker_rms_m"], err))
        reports[label] = (last, wall)
    last, solve_s = reports["mocap solve, smooth_window=0 (per-frame IK only)"]
    default_s = reports["mocap solve, defaults (per-frame IK + temporal pass)"][1]
    ratio = None
    if not args.no_opensim:
        with tempfile.TemporaryDirectory() as d:
            os_s, os_world, os_rms = opensim_ik(sk, ms, take, Path(d))
        os_err = np.linalg.norm(os_world - truth_world[: os_world.shape[0]], axis=-1).mean()
        rows.append(("OpenSim InverseKinematicsTool (ball joints)", os_world.shape[0] / os_s, os_rms, os_err))
        ratio = (F / solve_s) / (os_world.shape[0] / os_s)
        ratio_default = (F / default_s) / (os_world.shape[0] / os_s)
        cpu["OpenSim"] = opensim_cpu[-1]
    lines = [
        f"Machine: {machine()}; {versions('numpy', 'jax', 'jaxlib', 'opensim')}.",
        f"Take: the built-in subject walking, {F} frames at 120 fps, {len(ms)} markers, 1 mm noise per axis "
        f"(3D RMS {noise * 1000:.2f} mm); mocap's skeleton has {last.report['degrees_of_freedom']} free "
        "parameters (hinge knees, two-axis elbows), OpenSim's model a ball joint everywhere. Median of "
        f"{args.repeats} runs; timings on a shared 2-core machine are noisy.",
        "",
        "| solver | frames/s | marker RMS (mm) | mean joint error (mm) |",
        "| --- | ---: | ---: | ---: |",
    ]
    for name, fps, rms, e in rows:
        lines.append(f"| {name} | {fps:,.0f} | {rms * 1000 if rms is not None else float('nan'):.3f} | "
                     f"{e * 1000:.3f} |")
    lines += ["",
              f"Compile: {cold['compile_s']:.2f} s cold (fresh persistent cache), {warm['compile_s']:.2f} s "
              f"from the cache; iterations per frame mean {last.report['iterations']['mean']:.2f}, max "
              f"{last.report['iterations']['max']}."]
    lines.append("CPU time of one whole call (all threads; not inflated by other processes' load): "
                 + "; ".join(f"{k}: {v:.2f} s, {F / v:,.0f} frames per CPU-second" for k, v in cpu.items())
                 + ".")
    if ratio is not None:
        lines.append(f"Ratio (mocap whole call / OpenSim frames per second): defaults {ratio_default:.1f}x, "
                     f"per-frame IK only {ratio:.1f}x.")
    print("\n".join(lines))
    if not args.no_write:
        write_section(ROOT / "docs" / "benchmarks.md", "## Solving: IK (bench/bench_solve.py)", lines)
    return 0


if __name__ == "__main__":
    sys.exit(main())

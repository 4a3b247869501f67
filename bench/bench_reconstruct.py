"""Benchmark: 3D reconstruction of a synthetic capture (preset walk, 8 cameras of 2048x1088, 0.2 px noise,
occlusion, merging, dropouts and ghosts).

1. Labelled triangulation (the same labelled detections for all): ours (`triangulate_labelled` from the
   raw pixels: undistortion, linear + Gauss-Newton + outlier dropping in compiled kernels vectorised across
   points, on all cores; and its numpy fallback, used where numba is missing), aniposelib's
   `CameraGroup.triangulate` (undistort + JAX-vmapped SVD DLT), and a Pose2Sim-style loop (per point:
   SVD DLT on the raw pixels with the projection matrices, then while the reprojection error is above
   the threshold, try every way of dropping 1, 2, ... cameras and keep the best): points per second
   and 3D error against the truth.
2. The full unlabelled reconstruction (`mocap.reconstruct.reconstruct` with the marker set and
   skeleton): seconds per step, and the quality figures of the issue's bars, the 3D error of the
   labelled samples per frame (before temporal smoothing) and smoothed.

    python bench/bench_reconstruct.py [--duration 60] [--repeats 3] [--peer-points 20000] [--labelled-only]
"""

from __future__ import annotations

import argparse
import itertools
import os
import statistics
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(Path(__file__).resolve().parent))

from _report import machine, versions, write_section  # noqa: E402


def make_capture(duration: float, cameras: int, labelled: bool, seed: int = 0):
    from mocap.kinematics import end_site_positions
    from mocap.synth.capture import body_capsules, simulate_capture
    from mocap.synth.markers import marker_positions
    from mocap.synth.motions import make_motion
    from mocap.synth.rig import make_rig
    from mocap.synth.subject import load_markerset, load_skeleton

    motion = make_motion("walk", duration=duration)
    ms = load_markerset()
    X = marker_positions(motion, ms)
    wq, wp = motion.forward_kinematics()
    ends = end_site_positions(motion.skeleton, wq, wp)
    pts = np.concatenate([X.reshape(-1, 3), wp.reshape(-1, 3)])
    vmin, vmax = pts.min(0), pts.max(0)
    vmin[2] = min(vmin[2], 0.0)
    rig = make_rig(vmin, vmax, cameras, seed=seed)
    det, info = simulate_capture(rig, X, body_capsules(motion.skeleton, wp, ends), seed=seed,
                                 labelled=labelled, marker_names=ms.names)
    return rig, X, det, info, ms, load_skeleton()


def ours_labelled(rig, det, n_frames):
    """From the raw pixels (``xn`` None: undistorted inside, fused into the compiled kernel)."""
    from mocap.reconstruct.triangulation import triangulate_labelled

    fr, lab, res, _ = triangulate_labelled(rig, det.frame, det.camera, det.label, det.xy, None, n_frames,
                                           len(det.label_names))
    return fr, lab, res.xyz


def timed(fn, repeats: int):
    """(median wall seconds, median process CPU seconds) of ``repeats`` calls."""
    walls, cpus = [], []
    for _ in range(repeats):
        c0, t0 = time.process_time(), time.perf_counter()
        fn()
        walls.append(time.perf_counter() - t0)
        cpus.append(time.process_time() - c0)
    return statistics.median(walls), statistics.median(cpus)


def dense_views(rig, det, fr, lab, n_labels):
    """(C, P, 2) pixels, NaN where unseen, of the points (fr, lab)."""
    key = fr * n_labels + lab
    rows = det.label >= 0
    k = det.frame[rows] * n_labels + det.label[rows]
    pos = np.searchsorted(key, k)
    ok = (pos < key.size) & (key[np.minimum(pos, key.size - 1)] == k)
    out = np.full((rig.n_cameras, key.size, 2), np.nan)
    out[det.camera[rows][ok], pos[ok]] = det.xy[rows][ok]
    return out


def anipose_group(rig):
    from aniposelib.cameras import Camera, CameraGroup

    return CameraGroup([Camera(matrix=rig.K[c], dist=rig.dist[c], size=tuple(int(v) for v in rig.sizes[c]),
                               rvec=rig.rvec[c], tvec=rig.tvec[c], name=rig.names[c])
                        for c in range(rig.n_cameras)])


def pose2sim_loop(P, views, threshold_px: float = 15.0, min_cameras: int = 2):
    """Pose2Sim's camera-exclusion triangulation, one point at a time: P (C, 3, 4) projection matrices
    K [R | t], views (C, N, 2) raw pixels (NaN: unseen). Returns (N, 3)."""
    C, N, _ = views.shape
    out = np.full((N, 3), np.nan)
    for n in range(N):  # the per-point Python loop of Pose2Sim
        cams = [c for c in range(C) if np.isfinite(views[c, n, 0])]
        best = None
        for n_out in range(0, len(cams) - min_cameras + 1):
            errs = []
            for keep in itertools.combinations(cams, len(cams) - n_out):
                A = []
                for c in keep:
                    u, v = views[c, n]
                    A.append(u * P[c, 2] - P[c, 0])
                    A.append(v * P[c, 2] - P[c, 1])
                _, _, vt = np.linalg.svd(np.array(A))
                X = vt[-1, :3] / vt[-1, 3]
                e = []
                for c in keep:
                    q = P[c] @ np.append(X, 1.0)
                    e.append(np.hypot(q[0] / q[2] - views[c, n, 0], q[1] / q[2] - views[c, n, 1]))
                errs.append((float(np.mean(e)), X))
            err, X = min(errs, key=lambda t: t[0])
            best = X
            if err < threshold_px:
                break
        if best is not None:
            out[n] = best
    return out


def rms_mm(xyz, truth):
    d = np.linalg.norm(xyz - truth, axis=1)
    d = d[np.isfinite(d)]
    return 1000 * float(np.sqrt(np.mean(d * d)))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--duration", type=float, default=60.0)
    ap.add_argument("--cameras", type=int, default=8)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--peer-points", type=int, default=20000, help="points given to the Python-loop peer")
    ap.add_argument("--out", default=str(ROOT / "docs" / "benchmarks.md"))
    ap.add_argument("--labelled-only", action="store_true",
                    help="only the labelled-triangulation table, printed (nothing written)")
    args = ap.parse_args()
    load0 = os.getloadavg()[0]

    t = time.perf_counter()
    rig, X, det, info, ms, sk = make_capture(args.duration, args.cameras, labelled=True)
    F = X.shape[0]
    print(f"capture: {len(det)} detections, {F} frames, {len(ms.names)} markers "
          f"({time.perf_counter() - t:.1f} s)")

    # ---- labelled triangulation
    from mocap.reconstruct import triangulation

    t0 = time.perf_counter()
    fr, lab, xyz = ours_labelled(rig, det, F)  # numba: loading the compiled kernels from its cache, apart
    t_first = time.perf_counter() - t0
    compiled = triangulation._kernels() is not None
    n_pts = fr.size
    reps = max(args.repeats, 9)  # fast: more runs, a steadier median on a shared machine
    t_ours, cpu_ours = timed(lambda: ours_labelled(rig, det, F), reps)
    err_ours = rms_mm(xyz, X[fr, lab])
    name = ("mocap (compiled: undistortion, LS + Gauss-Newton, outlier dropping; all cores)" if compiled
            else "mocap (numpy; numba not installed)")
    rows = [(name, n_pts, t_ours, err_ours)]
    cpu_rows = [(f"{name}, CPU time of the process", cpu_ours)]
    if compiled:
        os.environ["MOCAP_NUMBA"] = "0"
        try:
            _, _, xyz_np = ours_labelled(rig, det, F)
            t_np, cpu_np = timed(lambda: ours_labelled(rig, det, F), args.repeats)
        finally:
            del os.environ["MOCAP_NUMBA"]
        rows.append(("mocap's numpy fallback (where numba is missing)", n_pts, t_np,
                     rms_mm(xyz_np, X[fr, lab])))
        cpu_rows.append(("mocap's numpy fallback, CPU time of the process", cpu_np))
    views = dense_views(rig, det, fr, lab, len(det.label_names))
    try:
        group = anipose_group(rig)
        group.triangulate(views[:, :1000])  # JAX compilation, apart
        t0 = time.perf_counter()
        p_ani = group.triangulate(views, undistort=True)
        t_ani = time.perf_counter() - t0
        rows.append(("aniposelib CameraGroup.triangulate (undistort, JAX SVD DLT)", n_pts, t_ani,
                     rms_mm(p_ani, X[fr, lab])))
    except ImportError as e:
        print(f"aniposelib not available: {e}")
    m = min(args.peer_points, n_pts)
    sub = np.random.default_rng(0).choice(n_pts, m, replace=False)
    Pm = np.einsum("cij,cjk->cik", rig.K, np.concatenate([rig.R, rig.tvec[:, :, None]], axis=2))
    t0 = time.perf_counter()
    p_p2s = pose2sim_loop(Pm, views[:, sub])
    t_p2s = time.perf_counter() - t0
    rows.append((f"Pose2Sim-style exclusion loop (raw pixels, 15 px; {m} points)", m, t_p2s,
                 rms_mm(p_p2s, X[fr[sub], lab[sub]])))
    table = ["| triangulation | points | seconds | points/s | ratio to mocap | RMS 3D error |",
             "|---|---|---|---|---|---|"]
    ours_rate = n_pts / t_ours
    for name, n, sec, err in rows:
        table.append(f"| {name} | {n} | {sec:.3f} | {n / sec:,.0f} | {ours_rate / (n / sec):.1f}x | "
                     f"{err:.3f} mm |")
    for name, cpu in cpu_rows:
        table.append(f"| {name} | {n_pts} | {cpu:.3f} (CPU) | {n_pts / cpu:,.0f} | | |")
    first = (f"First call (loading numba's compiled kernels from its cache; compiling them, once, takes "
             f"~10-40 s): {t_first:.2f} s. Medians of {reps} runs for mocap." if compiled else "")
    print("\n".join(table))
    print(first)
    if args.labelled_only:
        return

    # ---- full unlabelled reconstruction
    from mocap.detections import Detections
    from mocap.reconstruct import reconstruct

    unl = Detections(det.frame, det.camera, det.xy, det.camera_names)
    totals, cpus, steps, res = [], [], {}, None
    for _ in range(args.repeats):
        c0 = time.process_time()
        res = reconstruct(unl, rig, 120.0, markerset=ms, skeleton=sk)
        cpus.append(time.process_time() - c0)
        totals.append(res.timings["total"])
        for k, v in res.timings.items():
            steps.setdefault(k, []).append(v)
    # quality against the truth
    from mocap.reconstruct.correspondence import CorrespondenceResult  # noqa: F401  (documentation)

    pts = res.points
    M = X.shape[1]
    mk = info["marker"]
    real = mk >= 0
    pairs = np.unique(np.column_stack([det.frame[real] * M + mk[real], det.camera[real]]), axis=0)
    ncam = np.bincount(pairs[:, 0], minlength=F * M)
    d = np.linalg.norm(X[pts.frame] - pts.xyz[:, None], axis=2)
    d = np.where(np.isnan(d), np.inf, d)
    near = d.argmin(axis=1)
    dn = d[np.arange(near.size), near]
    good = dn < 0.01
    rec = np.zeros(F * M, bool)
    rec[pts.frame[good] * M + near[good]] = True
    mk_out = res.markers
    name_idx = [ms.names.index(n) if n in ms.names else -1 for n in mk_out.names]
    lab_ok = lab_n = 0
    raw_mk = res.unsmoothed if res.unsmoothed is not None else mk_out
    se_raw = se_sm = n_err = 0.0
    for j, i in enumerate(name_idx):
        p = mk_out.positions[:, j]
        seen = np.isfinite(p).all(-1)
        if mk_out.filled is not None:
            seen &= ~mk_out.filled[:, j]
        lab_n += seen.sum()
        if i >= 0:
            right = np.linalg.norm(p[seen] - X[seen, i], axis=1) < 0.01
            lab_ok += right.sum()
            # the per-frame (raw) and smoothed error of the same samples, against their label's truth
            f = np.flatnonzero(seen)[right]
            se_raw += float(np.sum((raw_mk.positions[f, j] - X[f, i]) ** 2))
            se_sm += float(np.sum((p[f] - X[f, i]) ** 2))
            n_err += f.size
    sm = res.report.get("smoothing", {})
    quality = [
        f"- marker-frames seen by >= 2 cameras reconstructed: {100 * rec[ncam >= 2].mean():.2f} % "
        f"(>= 3 cameras: {100 * rec[ncam >= 3].mean():.2f} %; bar 99.5 %)",
        f"- RMS 3D error of the points: {1000 * np.sqrt(np.mean(dn[good] ** 2)):.3f} mm (per frame; the "
        f"0.2 px noise alone gives about this: see docs/reconstruction.md)",
        f"- RMS 3D error of the labelled trajectories' measured samples (against their label's true marker; "
        f"{int(n_err)} samples): per-frame {1000 * np.sqrt(se_raw / max(n_err, 1)):.3f} mm, smoothed "
        f"({sm.get('method', 'none')}) {1000 * np.sqrt(se_sm / max(n_err, 1)):.3f} mm (bar 0.5 mm)",
        f"- ghosts (points > 1 cm from every marker): {100 * (~good).mean():.3f} % (bar 0.1 %)",
        f"- output samples carrying the right label: {100 * lab_ok / max(lab_n, 1):.2f} %",
    ]
    step_rows = ["| step | median |", "|---|---|"]
    step_rows += [f"| {k} | {statistics.median(v):.2f} s |" for k, v in steps.items() if k != "total"]
    step_rows.append(f"| **total** (target < 20 s for 60 s) | **{statistics.median(totals):.2f} s** |")
    step_rows.append(f"| CPU time of the process (total) | {statistics.median(cpus):.2f} s |")
    if res.unsmoothed is not None:  # the smoothing step's own CPU time, on the same trajectories
        from mocap.reconstruct.options import ReconstructOptions
        from mocap.reconstruct.smoothing import smooth_markers

        o = ReconstructOptions()
        sm_cpu = []
        for _ in range(args.repeats):
            c0 = time.process_time()
            smooth_markers(res.unsmoothed, method=o.smoothing, cutoff_hz=o.smoothing_cutoff_hz,
                           order=o.smoothing_order, min_run=o.smoothing_min_run)
            sm_cpu.append(time.process_time() - c0)
        step_rows.append(f"| CPU time of the smoothing step | {statistics.median(sm_cpu):.2f} s |")
    print("\n".join(step_rows))
    print("\n".join(quality))
    lines = [
        f"`python bench/bench_reconstruct.py --duration {args.duration:g}`: preset `walk`, "
        f"{args.duration:g} s at 120 Hz ({F} frames), {M} markers, {rig.n_cameras} cameras of 2048x1088, "
        f"0.2 px noise, body occlusion, merging, 1 % dropouts, 0.05 ghosts per camera and frame: "
        f"{len(det)} detections. "
        f"Medians of {args.repeats} runs.",
        "",
        f"Machine: {machine()}. Versions: {versions('numpy', 'scipy', 'jax', 'aniposelib')}. Load average "
        f"(other processes on the machine) {load0:.1f} at the start, {os.getloadavg()[0]:.1f} at the end: "
        "with a load above the core count, wall times grow and the process's CPU time is the better guide.",
        "",
        "Labelled triangulation (the same labelled detections; undistortion included; aniposelib's JAX "
        "compilation excluded; the Python-loop peer on a random subset). Wall times; the development "
        "machine is shared, so the process's CPU time is given too:",
        "",
        *table,
        "",
        *([first, ""] if first else []),
        "Full unlabelled reconstruction (correspondence, triangulation, tracking, labelling with the marker "
        "set and skeleton, temporal smoothing, gap filling):",
        "",
        *step_rows,
        "",
        *quality,
        "",
    ]
    write_section(Path(args.out), "## Reconstruction", lines)
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()

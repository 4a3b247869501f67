"""Calibration speed and accuracy, side by side with aniposelib's ``CameraGroup.calibrate_rows``.

Both tools get the same board detections: a synthetic rig (`mocap.synth.rig.make_rig`) and a board waved
through the volume (`board_wave_poses`), every inner corner of a checkerboard projected exactly and moved
by N(0, 0.1 px) per axis (`mocap.calibrate.synthetic.synthetic_views`; aniposelib's checkerboard needs
every corner, so only complete views are kept). Errors against the truth after the rigid transform that
best aligns the estimated camera centres with the true ones (neither tool has a floor here; the board
fixes the scale): focal length, principal point, camera centres, orientations, and the reprojection RMS.

    python bench/bench_calibrate.py            # writes the "Calibration" section of docs/benchmarks.md
    python bench/bench_calibrate.py --quick    # a smaller run, printed only
"""

from __future__ import annotations

import argparse
import contextlib
import io
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from bench._report import machine, median_time, versions, write_section  # noqa: E402

BOARD = "checkerboard:9x6:0.1"


def scene(n_cams: int, n_views: int, seed: int = 1):
    from mocap.calibrate.boards import parse_board
    from mocap.calibrate.synthetic import synthetic_views
    from mocap.synth.calibration_data import board_wave_poses
    from mocap.synth.rig import make_rig

    spec = parse_board(BOARD)
    vmin, vmax = np.array([-2.0, -2.0, 0.0]), np.array([2.0, 2.0, 2.0])
    rig = make_rig(vmin, vmax, n_cameras=n_cams, seed=seed)
    poses = board_wave_poses(vmin, vmax, n_poses=n_views, seed=seed, spec=spec)
    det = synthetic_views(spec, rig, poses, noise_px=0.1, seed=seed, min_visible=1.0)
    return spec, rig, det


def errors(K, rvec, tvec, truth) -> dict:
    """Errors of cameras (K (C, 3, 3), world -> camera rvec, tvec) against the truth rig, after the rigid
    transform aligning the centres."""
    from mocap.calibrate.bundle import rotation_matrix
    from mocap.calibrate.extrinsics import rotation_angle

    R = rotation_matrix(np.asarray(rvec, np.float64))
    c = -np.einsum("cji,cj->ci", R, np.asarray(tvec, np.float64))
    ct = truth.centers
    ma, mb = c.mean(0), ct.mean(0)
    U, _, Vt = np.linalg.svd((ct - mb).T @ (c - ma))
    A = U @ np.diag([1, 1, np.sign(np.linalg.det(U @ Vt))]) @ Vt  # estimate -> truth
    c2 = (c - ma) @ A.T + mb
    R2 = R @ A.T
    return {"fx_pct": float(np.abs(K[:, 0, 0] / truth.K[:, 0, 0] - 1).max() * 100),
            "pp_px": float(np.linalg.norm(K[:, :2, 2] - truth.K[:, :2, 2], axis=1).max()),
            "centre_mm": float(np.linalg.norm(c2 - ct, axis=1).max() * 1000),
            "angle_deg": float(np.degrees(rotation_angle(R2, truth.R)).max())}


def run_mocap(spec, det):
    from mocap.calibrate.pipeline import calibrate_views

    return calibrate_views(det, spec)


def run_aniposelib(spec, rig, det):
    """(K, rvec, tvec, rms px) from aniposelib on the same detections."""
    from aniposelib.boards import Checkerboard
    from aniposelib.cameras import CameraGroup

    board = Checkerboard(spec.cols, spec.rows, square_length=spec.square)
    cg = CameraGroup.from_names(list(rig.names))
    for cam, (w, h) in zip(cg.cameras, rig.sizes, strict=True):
        cam.set_size((int(w), int(h)))
    rows = []
    for name in rig.names:
        rows.append([{"framenum": (0, int(v.name)), "corners": v.xy.reshape(-1, 1, 2).astype(np.float32),
                      "ids": v.ids.reshape(-1, 1).astype(np.int32)} for v in det[name].views])
    with contextlib.redirect_stdout(io.StringIO()):
        err = cg.calibrate_rows(rows, board, init_intrinsics=True, init_extrinsics=True, verbose=False)
    K = np.array([c.get_camera_matrix() for c in cg.cameras])
    rv = np.array([c.get_rotation() for c in cg.cameras])
    tv = np.array([c.get_translation() for c in cg.cameras])
    return K, rv, tv, float(err)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="small sizes, one run, print only")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--no-peer", action="store_true", help="skip aniposelib")
    args = ap.parse_args(argv)
    sizes = [(4, 40)] if args.quick else [(8, 100), (16, 500)]
    repeats = 1 if args.quick else args.repeats
    lines = ["| cameras | board views (detections) | tool | time (s) | fx error (%) | principal point (px) | "
             "centres (mm) | orientations (deg) | reported error (px) |",
             "|---|---|---|---|---|---|---|---|---|"]
    for n_cams, n_views in sizes:
        spec, rig, det = scene(n_cams, n_views)
        n_det = sum(len(v.views) for v in det.values())
        res = {}

        def once(spec=spec, det=det, res=res):
            res["m"] = run_mocap(spec, det)

        t = median_time(once, repeats)
        r = res["m"]
        e = errors(r.rig.K, *_world_to_rig(r), rig)
        lines.append(f"| {n_cams} | {n_views} ({n_det}) | mocap | {t:.1f} | {e['fx_pct']:.3f} | "
                     f"{e['pp_px']:.2f} | {e['centre_mm']:.2f} | {e['angle_deg']:.3f} | "
                     f"{r.report['error_px']:.3f} |")
        print(lines[-1], flush=True)
        if not args.no_peer and (n_cams, n_views) != (16, 500):  # aniposelib takes many minutes at 16 x 500
            t0 = time.perf_counter()
            K, rv, tv, err = run_aniposelib(spec, rig, det)
            t = time.perf_counter() - t0
            e = errors(K, rv, tv, rig)
            lines.append(f"| {n_cams} | {n_views} ({n_det}) | aniposelib | {t:.1f} | {e['fx_pct']:.3f} | "
                         f"{e['pp_px']:.2f} | {e['centre_mm']:.2f} | {e['angle_deg']:.3f} | {err:.3f} |")
            print(lines[-1], flush=True)
    if args.quick:
        return 0
    body = [f"`bench/bench_calibrate.py`: {machine()}; "
            f"{versions('numpy', 'scipy', 'opencv-python', 'opencv-contrib-python', 'aniposelib')}.",
            "",
            f"Same detections for both tools: a `{BOARD}` checkerboard waved through a 4 x 4 x 2 m volume "
            "(`board_wave_poses`) in front of a `make_rig` rig, every corner of complete views projected "
            "exactly plus N(0, 0.1 px) noise per axis (the ideal reprojection RMS is then about 0.14 px). "
            "Errors are the worst camera's, after the rigid transform that best aligns the estimated centres "
            "with the truth "
            f"(neither has a floor here). mocap: median of {repeats} runs of `calibrate_views` (intrinsics, "
            "spanning-tree start, Schur-complement bundle adjustment with intrinsics refined); aniposelib: "
            "one run of `CameraGroup.calibrate_rows` (its fixed principal point, one focal length and k1 "
            "only, "
            "finite-difference `least_squares`); not run at 16 x 500, where it takes many minutes. Reported "
            "error: mocap's RMS of all residuals; aniposelib's own figure (the mean error of the points it "
            "keeps after dropping outliers), not the same measure.",
            ""] + lines
    write_section(Path(__file__).resolve().parents[1] / "docs" / "benchmarks.md", "## Calibration", body)
    return 0


def _world_to_rig(r):
    return r.rig.rvec, r.rig.tvec


if __name__ == "__main__":
    sys.exit(main())

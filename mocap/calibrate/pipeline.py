"""The calibration stage: `calibrate` (images, board, floor, wand -> `CameraRig`) and `calibrate_session`.

Steps: board detection (parallel), per-camera intrinsics (``cv2.calibrateCamera``, outlier views dropped),
board poses per view, camera graph + spanning-tree start (or essential matrices from the wand), one bundle
adjustment of every camera, board pose and wand frame (robust loss, exact sparse Jacobian), then the world
frame from the floor board (or the first camera when there is none). Lengths in metres, world Z-up.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field, fields

import numpy as np

from mocap.errors import MocapError, UsageError

__all__ = ["CalibrateOptions", "CalibrationResult", "calibrate", "calibrate_session"]

FLOOR_VIEW = "\0floor"


@dataclass(frozen=True)
class CalibrateOptions:
    """Choices of the calibration (``--distortion`` <-> ``distortion`` ...). Pixels, metres."""

    distortion: str = "k1k2p1p2k3"  # k1k2p1p2k3 | k1k2p1p2 | k1k2 | k1 | none
    refine_intrinsics: bool | None = None  # in the bundle adjustment; None: unless --intrinsics without wand
    min_views: int = 4  # usable board views a camera needs for its intrinsics
    min_corners: int = 6  # corners a view needs
    max_blur: float = 0.25  # checkerboards: edge width / corner spacing above which a view is blurred
    outlier_factor: float = 3.0  # intrinsics: drop views with RMS above this x the median ...
    outlier_floor_px: float = 0.5  # ... and above this
    robust_loss: str = "huber"  # scipy least_squares loss
    robust_scale_px: float = 1.0  # where the robust loss starts to bend (first, unweighted adjustment)
    noise_weighting: bool = True  # re-solve with residuals / their noise level per camera x kind
    robust_scale_sigma: float = 3.0  # where the robust loss bends in the weighted adjustment (sigmas)
    max_iterations: int = 100  # bundle adjustment function evaluations
    floor_in_adjustment: bool = True  # False: the floor board is fitted afterwards with the cameras held
    floor_board: str | None = None  # the board spec of the floor images when not the calibration board's
    k3_reach: float = 0.6  # fit k3 only for cameras whose points reach this fraction of the image radius
    wand_stride: int = 1  # use every n-th wand frame
    workers: int | None = None  # detection processes (default: the CPU count, at most 8)
    progress: bool = False  # tqdm progress bar on stderr
    video_frames: int = 200  # frames sampled from each calibration video

    def validate(self) -> None:
        from mocap.calibrate.intrinsics import DISTORTION_MODELS

        if self.distortion not in DISTORTION_MODELS:
            raise UsageError(f"--distortion must be one of {', '.join(DISTORTION_MODELS)}, "
                             f"not {self.distortion!r}")
        if self.robust_loss not in ("linear", "huber", "soft_l1", "cauchy", "arctan"):
            raise UsageError(f"--robust-loss must be linear, huber, soft_l1, cauchy or arctan, "
                             f"not {self.robust_loss!r}")
        if not 0.0 <= self.k3_reach <= 1.0:
            raise UsageError(f"--k3-reach must be in [0, 1], not {self.k3_reach}")
        for name in ("min_views", "min_corners", "max_iterations", "wand_stride", "video_frames"):
            if getattr(self, name) < 1:
                raise UsageError(f"--{name.replace('_', '-')} must be at least 1, not {getattr(self, name)}")
        if not self.robust_scale_px > 0:
            raise UsageError(f"--robust-scale-px must be positive, not {self.robust_scale_px}")
        if not self.robust_scale_sigma > 0:
            raise UsageError(f"--robust-scale-sigma must be positive, not {self.robust_scale_sigma}")
        if self.floor_board is not None:
            from mocap.calibrate.boards import parse_board

            if not isinstance(self.floor_board, str):
                raise UsageError(f"--floor-board must be a board spec, not {self.floor_board!r}")
            try:
                parse_board(self.floor_board)
            except ValueError as e:
                raise UsageError(f"--floor-board: {e}") from None


@dataclass
class CalibrationResult:
    """rig: the calibrated cameras (world frame: metres, Z-up); metadata: the TOML's ``[metadata]``;
    report: JSON-serialisable summary; timings: seconds per step."""

    rig: object
    metadata: dict
    report: dict
    timings: dict = field(default_factory=dict)


# --------------------------------------------------------------------------------------------- helpers
def _parse_board(board):
    from mocap.calibrate.boards import BoardSpec, parse_board

    if isinstance(board, BoardSpec):
        return board
    try:
        return parse_board(board)
    except ValueError as e:
        raise UsageError(f"--board: {e}") from None


def _no_board_error(spec, where, n_images, unreadable=()):
    """The error for images where the board is never found; ``unreadable``: names of the images that could
    not be decoded (said first: a folder of damaged files is not a wrong board spec)."""
    unreadable = list(unreadable)
    if unreadable:
        more = f" and {len(unreadable) - 3} more" if len(unreadable) > 3 else ""
        shown = ", ".join(unreadable[:3]) + more
        bad = f" ({len(unreadable)} of them unreadable: {shown})"
    else:
        bad = ""
    hint = ("COLSxROWS counts inner corners of a checkerboard (a board of 8x5 squares is 7x4)"
            if spec.kind == "checkerboard" else
            "COLSxROWS counts squares, MARKER and DICT must match the print; a board printed with OpenCV "
            f"before 4.6 needs the legacy flag ({spec.spec}:legacy)" if not spec.legacy else
            "COLSxROWS counts squares; the board may not be a legacy-pattern print (drop :legacy)")
    return MocapError(f"{where}: board {spec.spec} not found in any of {n_images} images{bad}; {hint}")


def _rms(r) -> float:
    r = np.asarray(r).reshape(-1, 2)
    return float(np.sqrt(np.mean(np.sum(r * r, axis=1)))) if len(r) else float("nan")


def _read_intrinsics(path, names):
    from mocap.io.calibration_toml import read_calibration

    rig, _ = read_calibration(path)
    missing = [n for n in names if n not in rig.names]
    if missing:
        raise MocapError(f"{path}: no intrinsics for camera(s) {', '.join(missing)} "
                         f"(the file has {', '.join(rig.names)})")
    return rig


def _reach(K, sizes, board_obs, wand_obs) -> np.ndarray:
    """(C,) how far out each camera's calibration points (board corners and wand blobs) reach: the largest
    distance of one from the principal point over that of the farthest image corner (0 without points).

    k3 (the r^6 term) is told apart from k1 and k2 only by points far out: over radii up to a fraction q of
    the image radius, the part of r^6 that r^2 and r^4 cannot mimic is tiny, and an error of k3 the points
    cannot see grows as (1 / q)^7 toward the corners. On `mocap synth`'s default session (board corners
    within 0.2-0.4 of the radius, wand blobs within 0.35-0.5) a free k3 ran off to -2.2 (true: within 0.01)
    and the lens model was 60-720 px wrong at the image corners with the same fit inside the points' reach;
    held at its start it is 1-11 px off there (mostly the principal point's error)."""
    C = len(K)
    reach = np.zeros(C)
    pp = K[:, :2, 2]
    w, h = sizes[:, 0].astype(np.float64), sizes[:, 1].astype(np.float64)
    far = np.max(np.stack([np.hypot(cx, cy) for cx in (pp[:, 0], w - 1 - pp[:, 0])
                           for cy in (pp[:, 1], h - 1 - pp[:, 1])]), axis=0)
    for obs in (board_obs, wand_obs):
        if obs is None or not len(obs.cam):
            continue
        r = np.linalg.norm(obs.xy - pp[obs.cam], axis=1)
        m = np.zeros(C)
        np.maximum.at(m, obs.cam, r)
        reach = np.maximum(reach, m / np.maximum(far, 1.0))
    return reach


def _is_floor(view: str) -> bool:
    return view.startswith(FLOOR_VIEW)


def _world_from_floors(T_floors, spec, *, same_mm: float = 20.0, same_deg: float = 2.0):
    """(4x4 world -> rig transform, info dict) from the adjusted board -> rig poses of the floor board's
    placements (a list of 4x4, the reference first: the placement of the first image stem).

    The floor plane (world Z = 0, Z up out of the printed face) is the least-squares plane through the inner
    corners of every placement, each placement weighted alike: spread over the floor they fix its tilt
    over metres instead of one board's width. The origin (the reference's corner 0) and X (along its first
    row of corners) come from the reference placement, averaged over every placement within ``same_mm``
    and ``same_deg`` of it (frames of the board lying still), projected onto the plane. One placement:
    exactly that board's frame (`mocap.synth.calibration_data.floor_pose`)."""
    from mocap.calibrate.extrinsics import rotation_angle

    P = spec.object_points()
    T0 = T_floors[0]
    pts = np.stack([P @ T[:3, :3].T + T[:3, 3] for T in T_floors])  # (n, corners, 3) rig frame
    corner0 = pts[:, 0]
    same = [k for k, T in enumerate(T_floors)
            if np.linalg.norm(corner0[k] - corner0[0]) * 1000 <= same_mm
            and np.degrees(rotation_angle(T[:3, :3], T0[:3, :3])) <= same_deg]
    up = -np.mean([T_floors[k][:3, 2] for k in same], axis=0)  # the printed face looks along -z_board
    centre = pts.reshape(-1, 3).mean(axis=0)
    if len(T_floors) - len(same) > 0:
        _, _, Vt = np.linalg.svd((pts - centre).reshape(-1, 3), full_matrices=False)
        z = Vt[2]
    else:
        z = up
    z = z / np.linalg.norm(z) * (1.0 if z @ up >= 0 else -1.0)
    height = (pts - centre) @ z
    origin = corner0[same].mean(axis=0)
    origin = origin - ((origin - centre) @ z) * z
    x = np.mean([T_floors[k][:3, 0] for k in same], axis=0)
    x = x - (x @ z) * z
    x /= np.linalg.norm(x)
    W = np.eye(4)
    W[:3, :3] = np.column_stack([x, np.cross(z, x), z])
    W[:3, 3] = origin
    spread = float(np.ptp(pts.reshape(-1, 3) @ x)), float(np.ptp(pts.reshape(-1, 3) @ np.cross(z, x)))
    tilt = [float(np.degrees(np.arccos(np.clip(abs(-T[:3, 2] @ z), 0.0, 1.0)))) for T in T_floors]
    return W, {"placements": len(T_floors), "reference_frames": len(same),
               "plane_rms_mm": float(1000 * np.sqrt(np.mean(height ** 2))),
               "plane_max_mm": float(1000 * np.abs(height).max()),
               "spread_m": [round(spread[0], 3), round(spread[1], 3)],
               "tilt_deg": [round(t, 4) for t in tilt]}


def _world_without_floor(T_cam, points_rig):
    """4x4 world -> rig: Z up along the cameras' mean up (-y_cam), origin under the first camera at the
    height of the lowest calibration point, X along the first camera's view direction on the ground."""
    from mocap.calibrate.extrinsics import inv

    R = np.stack([T[:3, :3] for T in T_cam])
    up = -R[:, 1, :].sum(axis=0)
    up /= np.linalg.norm(up)
    c0 = inv(T_cam[0])[:3, 3]
    h = float(np.min((points_rig - c0) @ up)) if len(points_rig) else 0.0
    h = min(h, 0.0)
    origin = c0 + h * up
    fwd = R[0, 2, :] - (R[0, 2, :] @ up) * up
    if np.linalg.norm(fwd) < 1e-6:
        fwd = R[0, 0, :] - (R[0, 0, :] @ up) * up
    x = fwd / np.linalg.norm(fwd)
    y = np.cross(up, x)
    T = np.eye(4)
    T[:3, :3] = np.column_stack([x, y, up])
    T[:3, 3] = origin
    return T


# ------------------------------------------------------------------------------------------- the stage
def calibrate(images_dir, board, *, floor_dir=None, wand=None, wand_spacing=None, intrinsics=None,
              intrinsics_only: bool = False, options: CalibrateOptions | None = None) -> CalibrationResult:
    """Calibrate the cameras whose board images are under ``images_dir`` (one folder, or video, per camera).

    board: a spec string or `BoardSpec`; floor_dir: images of the board on the floor (same layout) for the
    world frame; wand: a wand CSV (frame,camera,x,y[,marker]) with wand_spacing (marker positions along
    the wand, metres); intrinsics: a calibration TOML whose intrinsics are reused (only the extrinsics are
    solved); intrinsics_only: stop after the intrinsics (identity extrinsics). ``images_dir`` may be None
    with a wand and ``intrinsics`` (cameras that see no board at all)."""
    from mocap.calibrate.detect import detect_all, find_inputs

    opt = options or CalibrateOptions()
    opt.validate()
    timings: dict[str, float] = {}
    t0 = time.perf_counter()
    spec = _parse_board(board) if board is not None else None
    if wand is not None and wand_spacing is None:
        raise UsageError("--wand needs --wand-spacing (marker positions along the wand, metres)")
    if wand_spacing is not None:
        wand_spacing = np.asarray(wand_spacing, np.float64).reshape(-1)
        if wand_spacing.size != 3 or len(set(wand_spacing.tolist())) != 3:
            raise UsageError(f"--wand-spacing needs 3 distinct marker positions (metres), not {wand_spacing}")
    if images_dir is None and (wand is None or intrinsics is None):
        raise UsageError("without board images, calibration needs --wand and --intrinsics")
    if images_dir is not None and spec is None:
        raise UsageError("--board is required with board images")

    # ---- detection
    det = {}
    if images_dir is not None:
        names = list(find_inputs(images_dir))
        if intrinsics is not None:
            order = _read_intrinsics(intrinsics, names).names
            names = [n for n in order if n in names]
        det = detect_all(images_dir, spec, cameras=names, workers=opt.workers, progress=opt.progress,
                         min_corners=opt.min_corners, max_blur=opt.max_blur, video_frames=opt.video_frames)
        n_img = sum(c.images for c in det.values())
        if sum(len(c.views) for c in det.values()) == 0 and wand is None:
            bad = [f"{c}/{v}" for c, cd in det.items() for v in cd.skipped.get("unreadable", [])]
            raise _no_board_error(spec, images_dir, n_img, bad)
    else:
        names = list(_read_intrinsics(intrinsics, []).names)
    floor_det = None
    if floor_dir is not None:
        floor_spec = _parse_board(opt.floor_board) if opt.floor_board is not None else spec
        if floor_spec is None:
            raise UsageError("--floor needs --board (or floor_board): the board lying on the floor")
        floor_det = detect_all(floor_dir, floor_spec, workers=opt.workers, min_corners=opt.min_corners,
                               max_blur=0, grazing=True)
    timings["detection"] = time.perf_counter() - t0
    return calibrate_views(det, spec, names=names, floor=floor_det, wand=wand, wand_spacing=wand_spacing,
                           intrinsics=intrinsics, intrinsics_only=intrinsics_only, options=opt,
                           _timings=timings, _t0=t0)


def calibrate_views(det: dict, board, *, names=None, floor: dict | None = None, wand=None, wand_spacing=None,
                    intrinsics=None, intrinsics_only: bool = False, options: CalibrateOptions | None = None,
                    floor_board=None, _timings=None, _t0=None) -> CalibrationResult:
    """`calibrate` from board detections already made: ``det`` and ``floor`` map camera names to
    `mocap.calibrate.detect.CameraViews` (``floor``: the board lying on the floor); ``names``: the camera
    order (default: det's). ``wand`` may also be a (frame, camera index, xy) tuple of arrays. ``floor_board``:
    the spec of the board in ``floor`` (default ``options.floor_board``, else ``board``)."""
    from mocap import __version__
    from mocap.calibrate import bundle as _bundle
    from mocap.calibrate.bundle import BAProblem, BoardObs, WandObs, cam_vector
    from mocap.calibrate.extrinsics import (
        T_to_rt,
        board_symmetries,
        components,
        init_cameras,
        inv,
        rotation_angle,
        rt_to_T,
    )
    from mocap.calibrate.intrinsics import DISTORTION_MODELS, calibrate_intrinsics, view_pose
    from mocap.cameras import CameraRig

    bundle_adjust = _bundle.bundle_adjust
    opt = options or CalibrateOptions()
    timings = {} if _timings is None else _timings
    t0 = time.perf_counter() if _t0 is None else _t0
    spec = _parse_board(board) if board is not None else None
    if wand_spacing is not None:
        wand_spacing = np.asarray(wand_spacing, np.float64).reshape(-1)
    names = list(det) if names is None else list(names)
    C = len(names)

    # ---- intrinsics
    t = time.perf_counter()
    P = spec.object_points() if spec is not None else None
    if floor_board is None:
        floor_board = opt.floor_board
    floor_spec = _parse_board(floor_board) if floor_board is not None else spec
    P_floor = floor_spec.object_points() if floor_spec is not None else None
    sizes = np.zeros((C, 2), np.int64)
    K = np.zeros((C, 3, 3))
    dist = np.zeros((C, 5))
    intr_rms = [None] * C
    views_used = [0] * C
    used_views: list[set] = [set() for _ in range(C)]
    fit_poses: dict = {}  # (camera, view): (rvec, tvec, rms) from calibrateCamera
    coarse: list[str] = []
    refine = opt.refine_intrinsics
    if refine is None:
        refine = intrinsics is None or wand is not None
    # k3 from one camera's views of a small board is ill-conditioned (it runs off to hundreds where the
    # views do not reach the image corners): start without it, and let the joint adjustment fit it
    init_model = opt.distortion.replace("k3", "") if refine else opt.distortion
    if intrinsics is not None:
        known = _read_intrinsics(intrinsics, names)
        for i, n in enumerate(names):
            j = known.index(n)
            sizes[i], K[i], dist[i] = known.sizes[j], known.K[j], known.dist[j]
            if n in det and det[n].size is not None and tuple(det[n].size) != tuple(known.sizes[j]):
                raise MocapError(f"{intrinsics}: camera {n} is {tuple(known.sizes[j])} px there but its "
                                 f"images are {det[n].size}")
            if n in det:
                used_views[i] = {v.name for v in det[n].views}
                views_used[i] = len(used_views[i])
    else:
        coarse_cams = []
        for i, n in enumerate(names):
            cv = det[n]
            if len(cv.views) < opt.min_views:
                if wand is None or cv.size is None:
                    raise MocapError(
                        f"camera {n}: only {len(cv.views)} usable board views of {cv.images} images "
                        f"(at least {opt.min_views} needed for its intrinsics); skipped: "
                        + (", ".join(f"{k} {len(v)}" for k, v in cv.skipped.items()) or "none"))
                # with a wand the adjustment refines the intrinsics: a coarse start is enough
                coarse_cams.append(i)
                sizes[i] = cv.size
                continue
            fit = calibrate_intrinsics([P[v.ids] for v in cv.views], [v.xy for v in cv.views], cv.size,
                                       model=init_model, outlier_factor=opt.outlier_factor,
                                       outlier_floor_px=opt.outlier_floor_px)
            sizes[i], K[i], dist[i] = cv.size, fit.K, fit.dist
            intr_rms[i] = fit.rms
            views_used[i] = int(fit.used.sum())
            used_views[i] = {v.name for v, u in zip(cv.views, fit.used, strict=True) if u}
            for v, r_, t_, e_ in zip(cv.views, fit.rvecs, fit.tvecs, fit.view_rms, strict=True):
                fit_poses[(i, v.name)] = (r_, t_, e_)
            if views_used[i] < opt.min_views:
                raise MocapError(f"camera {n}: only {views_used[i]} board views left after dropping outliers "
                                 f"(at least {opt.min_views} needed)")
        good = [i for i in range(C) if i not in coarse_cams]
        ratio = float(np.median([K[i, 0, 0] / sizes[i, 0] for i in good])) if good else 0.8
        for i in coarse_cams:
            cv = det[names[i]]
            w, h = sizes[i]
            K0 = np.array([[ratio * w, 0, (w - 1) / 2], [0, ratio * w, (h - 1) / 2], [0, 0, 1]])
            K[i], dist[i] = K0, 0.0
            if cv.views:  # focal length and k1 only, the principal point at the centre
                fit = calibrate_intrinsics([P[v.ids] for v in cv.views], [v.xy for v in cv.views], cv.size,
                                           model="k1", K0=K0, fix_aspect=True, fix_principal_point=True,
                                           max_rounds=0)
                if np.isfinite(fit.rms) and fit.rms < 5.0 and 0.2 < fit.K[0, 0] / K0[0, 0] < 5:
                    K[i], dist[i] = fit.K, fit.dist
                    intr_rms[i] = fit.rms
            views_used[i] = len(cv.views)
            used_views[i] = {v.name for v in cv.views}
        coarse = [names[i] for i in coarse_cams]
    timings["intrinsics"] = time.perf_counter() - t

    report_cams = []
    for i, n in enumerate(names):
        cv = det.get(n)
        report_cams.append({
            "name": n, "size": [int(sizes[i, 0]), int(sizes[i, 1])],
            "images": cv.images if cv else 0, "views_detected": len(cv.views) if cv else 0,
            "views_used": views_used[i],
            "skipped": {k: len(v) for k, v in cv.skipped.items()} if cv else {},
            "unreadable": list(cv.skipped.get("unreadable", [])) if cv else [],
            "intrinsics_rms_px": intr_rms[i],
            "fx": float(K[i, 0, 0]), "fy": float(K[i, 1, 1]),
            "cx": float(K[i, 0, 2]), "cy": float(K[i, 1, 2]),
        })
    base_meta = {"units": "m", "up": "z", "source": f"mocap calibrate {__version__}",
                 "board": spec.spec if spec is not None else "none", "distortion": opt.distortion}

    if intrinsics_only:
        rig = CameraRig(tuple(names), sizes, K, dist, np.zeros((C, 3)), np.zeros((C, 3)))
        rms_all = [r for r in intr_rms if r is not None]
        err = float(np.sqrt(np.mean(np.square(rms_all)))) if rms_all else 0.0
        meta = {**base_meta, "error": err, "intrinsics_only": True,
                "note": "intrinsics only: extrinsics are identity (not calibrated)"}
        report = {"cameras": report_cams, "error_px": err, "intrinsics_only": True,
                  "world_frame": "none (intrinsics only: every camera at the origin, identity rotation)",
                  "timings": {}}
        timings["total"] = time.perf_counter() - t0
        report["timings"] = dict(timings)
        return CalibrationResult(rig, meta, report, timings)

    # ---- board poses per camera view (intrinsics known)
    t = time.perf_counter()
    syms = board_symmetries(spec) if spec is not None else None
    syms_floor = board_symmetries(floor_spec) if floor_spec is not None else None
    view_T, quality, obs = {}, {}, {}
    for i, n in enumerate(names):
        cv = det.get(n)
        if cv is None:
            continue
        for v in cv.views:
            if v.name not in used_views[i]:
                continue
            r, tv, e = fit_poses.get((i, v.name)) or view_pose(P[v.ids], v.xy, K[i], dist[i])
            if r is None or not e < 10.0 * opt.robust_scale_px + 5.0:
                continue
            view_T[(i, v.name)] = rt_to_T(r, tv)
            quality[(i, v.name)] = len(v.ids)
            obs[(i, v.name)] = v
    # ---- wand
    wand_lab = None
    if wand is not None:
        from mocap.calibrate.wand import label_wand, read_wand, undistort

        wf, wc, wxy = read_wand(wand, names) if not isinstance(wand, tuple) else wand
        if opt.wand_stride > 1:
            keep = wf % opt.wand_stride == 0
            wf, wc, wxy = wf[keep], wc[keep], wxy[keep]
        lf, lc, lxy = label_wand(wf, wc, wxy, wand_spacing)
        if len(lf) == 0:
            raise MocapError(f"{wand}: no frame shows exactly three collinear wand blobs in any camera")
        ln = np.zeros_like(lxy)
        for i in range(C):
            m = lc == i
            if m.any():
                ln[m] = undistort(K[i], dist[i], lxy[m])
        wand_lab = (lf, lc, lxy, ln)
    timings["poses"] = time.perf_counter() - t

    # ---- initial camera poses
    t = time.perf_counter()
    T_cam, T_board, sym, root, init_by = None, {}, {}, 0, "boards"
    edges: dict = {}
    if view_T:
        T_cam, T_board, sym, edges, root = init_cameras(C, view_T, quality, syms)
    # coarse intrinsics give poor board poses: start from the wand then
    if T_cam is None or any(T is None for T in T_cam) or (coarse and wand_lab is not None):
        if wand_lab is not None:
            from mocap.calibrate.wand import init_from_wand

            T_cam, w_edges, root = init_from_wand(C, wand_lab[0], wand_lab[1], wand_lab[3], wand_spacing)
            init_by = "wand"
            if any(T is None for T in T_cam):
                groups = components(C, list(w_edges) + list(edges))
                raise MocapError("cameras share no board views or wand frames across groups: "
                                 + " | ".join(", ".join(names[i] for i in g) for g in groups))
            T_board = {}
            for (c, v), T in view_T.items():  # board views as seen by their best camera
                if v not in T_board or quality[(c, v)] > quality.get(("best", v), 0):
                    T_board[v] = inv(T_cam[c]) @ T
                    quality[("best", v)] = quality[(c, v)]
            sym = {k: 0 for k in view_T}
        else:
            groups = components(C, list(edges))
            raise MocapError("cameras share no board views between groups: "
                             + " | ".join(", ".join(names[i] for i in g) for g in groups)
                             + " (wave the board where cameras of different groups see it at once, or add "
                               "a wand)")
    # ---- floor board: every floor image (stem) is a placement, a board pose fitted after the adjustment
    # with the cameras held (in it with floor_in_adjustment)
    floor_cams: dict[str, int] = {}  # pose name -> cameras that found it
    floor_best: dict[str, int] = {}  # pose name -> the camera that found most of its corners
    if floor is not None:
        best: dict = {}
        for i, n in enumerate(names):
            cv = floor.get(n)
            if cv is None:
                continue
            for v in cv.views:
                r, tv, e = view_pose(P_floor[v.ids], v.xy, K[i], dist[i])
                if r is None:
                    continue
                key = FLOOR_VIEW + v.name
                obs[(i, key)] = v
                view_T[(i, key)] = rt_to_T(r, tv)
                if key not in best or len(v.ids) > best[key][0]:
                    best[key] = (len(v.ids), inv(T_cam[i]) @ view_T[(i, key)], i)
        for key, (_, T_best, c_best) in best.items():
            floor_best[key] = c_best
            T_board[key] = T_best
            for (c, v) in list(view_T):
                if v == key:  # checkerboard symmetry: agree with the best camera
                    pred = T_cam[c] @ T_best
                    ang = [rotation_angle(pred[:3, :3], (view_T[(c, v)] @ inv(S))[:3, :3])
                           for S, _ in syms_floor]
                    sym[(c, v)] = int(np.argmin(ang))
            floor_cams[key] = sum(1 for (c, v) in view_T if v == key)
    timings["initialisation"] = time.perf_counter() - t

    # ---- bundle adjustment
    t = time.perf_counter()
    pose_names = sorted(T_board, key=lambda v: (_is_floor(v), v))
    pose_index = {v: k for k, v in enumerate(pose_names)}
    poses = np.array([np.concatenate(T_to_rt(T_board[v])) for v in pose_names]).reshape(-1, 6)
    bc, bp, bo, bx, bk = [], [], [], [], []
    for (c, v), o in obs.items():
        if v not in pose_index or (c, v) not in sym:
            continue
        on_floor = _is_floor(v)
        ids = (syms_floor if on_floor else syms)[sym[(c, v)]][1][o.ids]
        bk.append(np.full(len(ids), int(on_floor)))
        bc.append(np.full(len(ids), c))
        bp.append(np.full(len(ids), pose_index[v]))
        bo.append((P_floor if on_floor else P)[ids])
        bx.append(o.xy)
    board_obs = BoardObs(np.concatenate(bc), np.concatenate(bp), np.concatenate(bo),
                         np.concatenate(bx)) if bc else None
    rv = np.array([T_to_rt(T)[0] for T in T_cam])
    tv = np.array([T[:3, 3] for T in T_cam])
    cams = cam_vector(K, dist, rv, tv)
    free = np.zeros((C, 15), bool)
    free[:, :6] = True
    free[root, :6] = False  # the gauge: the root camera is the rig frame
    if refine:
        fit = DISTORTION_MODELS[opt.distortion]
        free[:, 6:10] = True
        for j, k in enumerate(("k1", "k2", "p1", "p2", "k3")):
            free[:, 10 + j] = k in fit
    wand_obs, wc0, wd0, wand_frames = None, np.zeros((0, 3)), np.zeros((0, 3)), np.zeros(0, np.int64)
    n_flipped = 0
    if wand_lab is not None:
        from mocap.calibrate.wand import fit_wand_frames, flip_ends

        lf, lc, lxy, ln = wand_lab
        for _ in range(2):
            uf, X = fit_wand_frames(T_cam, lf, lc, ln, wand_spacing)
            flip = flip_ends(T_cam, lf, lc, ln, dict(zip(uf.tolist(), X, strict=True)))
            ln[flip], lxy[flip] = ln[flip][:, ::-1], lxy[flip][:, ::-1]
            n_flipped += int(flip.sum())
        uf, X = fit_wand_frames(T_cam, lf, lc, ln, wand_spacing)
        sp = wand_spacing - wand_spacing.mean()
        d = X[:, 2] - X[:, 0]
        L = np.linalg.norm(d, axis=1)
        span = wand_spacing[2] - wand_spacing[0]
        good = np.isfinite(L) & (np.abs(L / span - 1) < 0.2)
        d = d[good] / L[good, None]
        cen = np.mean(X[good] - sp[None, :, None] * d[:, None, :], axis=1)
        wand_frames = uf[good]
        fidx = {int(f): k for k, f in enumerate(wand_frames)}
        keep = np.array([int(f) in fidx for f in lf], bool)
        fi = np.array([fidx[int(f)] for f in lf[keep]], np.int64)
        m_cam = np.repeat(lc[keep], 3)
        m_fr = np.repeat(fi, 3)
        m_off = np.tile(sp, int(keep.sum()))
        wand_obs = WandObs(m_cam, m_fr, m_off, lxy[keep].reshape(-1, 2))
        wc0, wd0 = cen, d
    # k3 only where the points reach far enough out (`_reach`): it is then held at its start
    k3_held, reach = [], _reach(K, sizes, board_obs, wand_obs)
    kinds = kinds_all = np.concatenate(bk) if bk else np.zeros(0, np.int64)
    board_all = board_obs
    n_main = sum(1 for v in pose_names if not _is_floor(v))
    floor_obs = None
    if board_obs is not None and kinds.any() and not opt.floor_in_adjustment:
        # the floor board only sets the world frame: its corners, seen at 70-80 degrees from its normal
        # and biased by up to 1.5 px at its far end, are left out of the cameras' adjustment and its
        # placements fitted afterwards with the cameras held
        m, f = kinds == 0, kinds == 1
        floor_obs = BoardObs(board_obs.cam[f], board_obs.pose[f] - n_main, board_obs.obj[f], board_obs.xy[f])
        board_obs = BoardObs(board_obs.cam[m], board_obs.pose[m], board_obs.obj[m],
                             board_obs.xy[m]) if m.any() else None
        poses = poses[:n_main]
        kinds = kinds[m]
    if refine:
        for i in np.flatnonzero(free[:, 14] & (reach < opt.k3_reach)):
            free[i, 14] = False
            k3_held.append(names[i])
    # the same adjustment twice: the extrinsics alone first (from a rough start, free intrinsics can run
    # off along their near-degeneracies), then everything from there; the second is kept only if it does
    # not turn observations into outliers
    ext = free.copy()
    ext[:, 6:] = False
    kw = {"loss": opt.robust_loss, "f_scale": opt.robust_scale_px, "max_nfev": opt.max_iterations}
    sol = bundle_adjust(BAProblem(cams, ext, poses, board_obs, wc0, wd0, wand_obs), **kw)
    seconds = sol[4]["seconds"]
    noise = None
    if opt.noise_weighting:
        # the groups' noise differs several-fold (close board views ~0.03 px, wand blobs ~0.2 px): with equal
        # weights the many noisy wand residuals swamp the precise board corners. One level per camera x kind
        # (board, floor, wand) from the first pass's residuals; per view would be too noisy to help.
        from mocap.calibrate.bundle import noise_sigmas

        gb = board_obs.cam * 3 + kinds if board_obs is not None else np.zeros(0, np.int64)
        gw = wand_obs.cam * 3 + 2 if wand_obs is not None else np.zeros(0, np.int64)
        n_b = len(gb)
        g = np.concatenate([gb, gw])
        sig, levels = noise_sigmas(np.concatenate([sol[4]["board_residuals"], sol[4]["wand_residuals"]]),
                                   g, g % 3)
        noise = (sig[:n_b] if board_obs is not None else None, sig[n_b:] if wand_obs is not None else None,
                 levels)
        kw = {**kw, "f_scale": opt.robust_scale_sigma, "sigma_board": noise[0], "sigma_wand": noise[1]}
        sol = bundle_adjust(BAProblem(sol[0], ext, sol[1], board_obs, sol[2], sol[3], wand_obs), **kw)
        seconds += sol[4]["seconds"]
    refined = False
    if refine and free[:, 6:].any():
        sol2 = bundle_adjust(BAProblem(sol[0], free, sol[1], board_obs, sol[2], sol[3], wand_obs), **kw)
        seconds += sol2[4]["seconds"]

        def inliers(info):
            e = np.linalg.norm(np.concatenate([info["board_residuals"], info["wand_residuals"]]), axis=1)
            return int(np.sum(e < 3.0 * opt.robust_scale_px))

        if inliers(sol2[4]) >= inliers(sol[4]) - max(3, 0.002 * len(sol[4]["board_residuals"]) +
                                                     0.002 * len(sol[4]["wand_residuals"])):
            sol, refined = sol2, True
    cams_f, poses_f, wc_f, wd_f, info = sol
    br = info["board_residuals"]
    if floor_obs is not None:
        # the floor placements with the cameras held: each from its best camera's view, then adjusted
        # (robust loss; weighted by each camera's floor noise level, estimated as for the others)
        T_fin = [rt_to_T(cams_f[i, :3], cams_f[i, 3:6]) for i in range(C)]
        fposes = np.array([np.concatenate(T_to_rt(inv(T_fin[floor_best[v]]) @ view_T[(floor_best[v], v)]))
                           for v in pose_names[n_main:]])
        held = np.zeros_like(free)
        kwf = {"loss": opt.robust_loss, "f_scale": opt.robust_scale_px, "max_nfev": opt.max_iterations}
        none3 = np.zeros((0, 3))
        fsol = bundle_adjust(BAProblem(cams_f, held, fposes, floor_obs, none3, none3, None), **kwf)
        if opt.noise_weighting:
            from mocap.calibrate.bundle import noise_sigmas

            fsig, flev = noise_sigmas(fsol[4]["board_residuals"], floor_obs.cam * 3 + 1,
                                      np.ones(len(floor_obs.cam), np.int64))
            noise[2].update(flev)
            fsol = bundle_adjust(BAProblem(cams_f, held, fsol[1], floor_obs, none3, none3, None),
                                 **{**kwf, "f_scale": opt.robust_scale_sigma, "sigma_board": fsig})
        seconds += fsol[4]["seconds"]
        poses_f = np.concatenate([poses_f, fsol[1]])
        br = np.zeros((len(board_all.cam), 2))
        br[kinds_all == 0] = info["board_residuals"]
        br[kinds_all == 1] = fsol[4]["board_residuals"]
        board_obs = board_all
    timings["bundle adjustment"] = seconds

    # ---- world frame
    T_cam_f = [rt_to_T(cams_f[i, :3], cams_f[i, 3:6]) for i in range(C)]
    floor_names = [v for v in pose_names if _is_floor(v)]
    floor_report = None
    if floor_names:
        T_fl = [rt_to_T(poses_f[pose_index[v], :3], poses_f[pose_index[v], 3:]) for v in floor_names]
        W, floor_report = _world_from_floors(T_fl, floor_spec)
        floor_report["board"] = floor_spec.spec
        floor_report["images"] = {v[len(FLOOR_VIEW):]: floor_cams[v] for v in floor_names}
        ref = floor_names[0][len(FLOOR_VIEW):]
        if len(floor_names) == 1:
            world = (f"floor board ({floor_cams[floor_names[0]]} cameras): origin at its corner 0, X along "
                     "its first row, Z up")
        else:
            world = (f"floor board, {len(floor_names)} images: origin at corner 0 of {ref!r}, X along its "
                     f"first row, Z up from the plane through all of them "
                     f"({floor_report['plane_rms_mm']:.2f} mm RMS)")
    else:
        pts = []
        if board_obs is not None:
            from mocap.calibrate.bundle import rotation_matrix

            Rp = rotation_matrix(poses_f[:, :3])
            pts.append(np.einsum("pij,pkj->pki", Rp, np.broadcast_to(P, (len(poses_f),) + P.shape)).reshape(
                -1, 3) + np.repeat(poses_f[:, 3:], len(P), axis=0))
        if len(wc_f):
            pts.append(wc_f)
        W = _world_without_floor(T_cam_f, np.concatenate(pts) if pts else np.zeros((0, 3)))
        world = (f"no floor board: origin under {names[0]} at the height of the lowest calibration point, "
                 "Z up from the cameras' mean up direction, X along its view direction "
                 "(not a measured floor)")
    rvec = np.zeros((C, 3))
    tvec = np.zeros((C, 3))
    for i in range(C):
        rvec[i], tvec[i] = T_to_rt(T_cam_f[i] @ W)
    Kf = np.zeros((C, 3, 3))
    Kf[:, 2, 2] = 1.0
    Kf[:, 0, 0], Kf[:, 1, 1] = cams_f[:, 6], cams_f[:, 7]
    Kf[:, 0, 2], Kf[:, 1, 2] = cams_f[:, 8], cams_f[:, 9]
    rig = CameraRig(tuple(names), sizes, Kf, cams_f[:, 10:15], rvec, tvec)

    # ---- report
    wr = info["wand_residuals"]
    all_r = np.concatenate([br, wr]) if len(wr) else br
    err = _rms(all_r)
    on_floor = kinds_all == 1
    for i in range(C):
        rc = report_cams[i]
        mc = board_obs.cam == i if board_obs is not None else np.zeros(0, bool)
        mb, mf = mc & ~on_floor, mc & on_floor
        mw = wand_obs.cam == i if wand_obs is not None else np.zeros(0, bool)
        rc["board_points"] = int(mb.sum())
        rc["board_rms_px"] = _rms(br[mb]) if mb.any() else None
        rc["floor_points"] = int(mf.sum())
        rc["floor_rms_px"] = _rms(br[mf]) if mf.any() else None
        rc["wand_points"] = int(mw.sum())
        rc["wand_rms_px"] = _rms(wr[mw]) if mw.any() else None
        if noise is not None:  # the noise levels the adjustment weighted by (px)
            rc["noise_px"] = {k: noise[2][3 * i + j] for j, k in enumerate(("board", "floor", "wand"))
                              if 3 * i + j in noise[2]}
        rc["rms_px"] = _rms(np.concatenate([br[mc], wr[mw]]))
        rc["fx"], rc["fy"], rc["cx"], rc["cy"] = (float(x) for x in cams_f[i, 6:10])
        rc["reach"] = float(reach[i])
        rc["center_m"] = [float(x) for x in rig.centers[i]]
    timings["total"] = time.perf_counter() - t0
    report = {
        "cameras": report_cams, "error_px": err,
        "board_rms_px": _rms(br[~on_floor]) if (~on_floor).any() else None,
        "floor_rms_px": _rms(br[on_floor]) if on_floor.any() else None,
        "wand_rms_px": _rms(wr) if len(wr) else None,
        "board_views": len([v for v in pose_names if not _is_floor(v)]),
        "wand_frames": int(len(wand_frames)), "wand_ends_flipped": int(n_flipped),
        "initialised_from": init_by, "root_camera": names[root], "world_frame": world,
        "floor": bool(floor_names), "floor_board": floor_report, "intrinsics_refined": refined,
        "coarse_intrinsics": coarse, "k3_held": k3_held,
        "bundle_adjustment": {k: info[k] for k in ("iterations", "evaluations", "cost", "status",
                                                   "parameters", "residuals")},
        "intrinsics_only": False, "timings": dict(timings),
    }
    meta = {**base_meta, "error": err, "world": world, "intrinsics_only": False}
    return CalibrationResult(rig, meta, report, timings)


# ---------------------------------------------------------------------------------------- sessions
def _session_table(session_dir):
    """(root, session.toml path, its [calibration] table): the file is read and checked by
    `mocap.pipeline.session.load_session` (one-line FormatError naming the file for bad UTF-8, bad TOML,
    unknown tables or keys)."""
    from mocap.pipeline.session import load_session

    s = load_session(session_dir)
    root, path, doc = s.root, s.path, s.data
    cal = doc.get("calibration")
    if not isinstance(cal, dict):
        raise MocapError(f"{path}: no [calibration] table")
    if "board" not in cal and "wand" not in cal:
        raise MocapError(f"{path}: [calibration] needs board (and images) or wand")
    return root, path, cal


def _session_options(session_dir) -> CalibrateOptions:
    """`CalibrateOptions` from the option fields (by name) of session.toml's [calibration] table."""
    _, path, cal = _session_table(session_dir)
    names = {f.name for f in fields(CalibrateOptions)}
    try:
        return CalibrateOptions(**{k: v for k, v in cal.items() if k in names})
    except TypeError as e:
        raise MocapError(f"{path}: [calibration]: {e}") from None


def calibrate_session(session_dir, options: CalibrateOptions | None = None) -> CalibrationResult:
    """Calibrate from ``session.toml``'s ``[calibration]`` table: ``board``, ``images``, ``floor``, ``wand``,
    ``wand_spacing``, optionally ``intrinsics`` (paths relative to the session), ``floor_board`` (always
    read: it describes the floor images) and option fields of `CalibrateOptions` by name (used when
    ``options`` is None)."""
    root, path, cal = _session_table(session_dir)

    def rel(key):
        v = cal.get(key)
        if v is None:
            return None
        if not isinstance(v, str):
            raise MocapError(f"{path}: [calibration] {key}: expected a path string, found {v!r}")
        return root / v

    if options is None:
        options = _session_options(session_dir)
    elif options.floor_board is None and cal.get("floor_board") is not None:
        from dataclasses import replace  # the floor's board is an input of the session, options or not

        options = replace(options, floor_board=cal["floor_board"])
        options.validate()
    images = rel("images")
    floor = rel("floor")
    if floor is not None and not floor.is_dir():
        floor = None
    wand = rel("wand")
    if wand is not None and not wand.is_file():
        raise MocapError(f"{path}: [calibration] wand: {wand} not found")
    return calibrate(images, cal.get("board"), floor_dir=floor, wand=wand,
                     wand_spacing=cal.get("wand_spacing") if wand is not None else None,
                     intrinsics=rel("intrinsics"), intrinsics_only=bool(cal.get("intrinsics_only", False)),
                     options=options)

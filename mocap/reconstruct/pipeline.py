"""The reconstruct stage: 2D detections -> 3D points -> trajectories -> labels -> filled gaps.

`reconstruct` is the library entry point (see docs/architecture.md); `reconstruct_points` is its front
half (correspondence and triangulation, or triangulation alone for labelled detections);
`reconstruct_session` reads everything from a session folder. Metres, Z-up, seconds; pixels raw.
"""

from __future__ import annotations

import math
import os
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from mocap.cameras import CameraRig
from mocap.detections import Detections
from mocap.errors import FormatError, MocapError
from mocap.markerset import Markers
from mocap.reconstruct.options import ReconstructOptions
from mocap.reconstruct.points import Points3D

__all__ = ["ReconstructionResult", "PointsResult", "reconstruct", "reconstruct_points", "reconstruct_session",
           "align_cameras", "check_rate", "check_size"]


@dataclass(frozen=True, eq=False)
class ReconstructionResult:
    """markers: labelled (the marker set's names, else M001...) trajectories, metres, Z-up, ``filled``
    set where gaps were filled, ``residuals`` (metres) where reconstructed; report: JSON-serialisable
    summary; timings: seconds per step; points: the per-frame 3D points (`Points3D`); unsmoothed: the
    labelled trajectories before temporal smoothing and gap filling (the per-frame triangulation's
    samples; None when smoothing is off, then ``markers`` holds them)."""

    markers: Markers
    report: dict
    timings: dict
    points: Points3D | None = field(default=None)
    unsmoothed: Markers | None = field(default=None)


@dataclass(frozen=True, eq=False)
class PointsResult:
    """The front half's output: points (`Points3D`); views (P, C) detection rows used by each point (-1
    none); error (P, C) reprojection error of each used view, px (NaN where unused); residual_m (P,) the
    3D residual (RMS distance of the point from its rays, metres); stats: counts for the report."""

    points: Points3D
    views: np.ndarray
    error: np.ndarray
    residual_m: np.ndarray
    stats: dict


def check_rate(rate, where: str = "") -> float:
    """``rate`` as a positive finite float, else a `MocapError` saying the frame rate is missing."""
    try:
        r = float(rate) if rate is not None else math.nan
    except (TypeError, ValueError):
        r = math.nan
    if not (math.isfinite(r) and r > 0):
        found = "none given" if rate is None else f"found {rate!r}"
        raise MocapError(f"{where}frame rate missing or invalid ({found}): give --fps or the session's "
                         "[session] fps")
    return r


def check_size(detections: Detections, options: ReconstructOptions, source=None) -> None:
    """`MocapError` (one line naming ``source``, the file or folder the detections came from) when the
    detections span more than ``options.max_frames`` frames or hold more than
    ``options.max_detections_per_frame`` detections in one frame. Cheap (rows are sorted by frame): it
    runs before anything per frame is allocated."""
    where = f"{os.fspath(source)}: " if source is not None else "detections: "
    n = detections.n_frames
    if n > options.max_frames:
        raise MocapError(f"{where}frame index {n - 1} makes {n} frames, more than the limit of "
                         f"{options.max_frames} (raise it with --max-frames if the capture is that long)")
    frame = detections.frame
    if frame.size:
        starts = np.concatenate([[0], np.flatnonzero(frame[1:] != frame[:-1]) + 1])
        counts = np.diff(np.concatenate([starts, [frame.size]]))
        worst = int(counts.argmax())
        if counts[worst] > options.max_detections_per_frame:
            raise MocapError(f"{where}frame {int(frame[starts[worst]])} has {int(counts[worst])} detections, "
                             f"more than the limit of {options.max_detections_per_frame} per frame (raise it "
                             "with --max-detections if that many blobs are real)")


def align_cameras(detections: Detections, rig: CameraRig) -> Detections:
    """``detections`` with camera indices in the rig's order; `MocapError` naming a camera of the
    detections that the calibration lacks."""
    if tuple(detections.camera_names) == tuple(rig.names):
        return detections
    missing = [n for n in detections.camera_names if n not in rig.names]
    if missing:
        used = np.unique(detections.camera)
        named = [detections.camera_names[i] for i in used if detections.camera_names[i] in missing]
        if named or len(detections) == 0:
            bad = named[0] if named else missing[0]
            raise MocapError(f"detections name camera {bad!r}, which is not in the calibration (its cameras: "
                             f"{', '.join(rig.names)})")
    table = np.array([rig.names.index(n) if n in rig.names else -1 for n in detections.camera_names],
                     np.int64)
    return Detections(detections.frame, table[detections.camera] if len(detections) else detections.camera,
                      detections.xy, rig.names, detections.label, detections.label_names,
                      detections.confidence)


def _residual_m(rig: CameraRig, xyz: np.ndarray, error: np.ndarray, used: np.ndarray) -> np.ndarray:
    """RMS over the used views of the point's distance from the view's ray (pixel error * depth / f)."""
    R, t = np.asarray(rig.R), np.asarray(rig.tvec)
    Rz = R[:, 2, :]
    depth = xyz[:, 0:1] * Rz[:, 0] + xyz[:, 1:2] * Rz[:, 1] + xyz[:, 2:3] * Rz[:, 2] + t[:, 2]
    f = 0.5 * (rig.K[:, 0, 0] + rig.K[:, 1, 1])
    d = np.where(used, error * depth / f, 0.0)
    n = used.sum(axis=1)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.sqrt((d * d).sum(axis=1) / n)


def reconstruct_points(detections: Detections, rig: CameraRig, options: ReconstructOptions | None = None,
                       timings: dict | None = None, source=None) -> PointsResult:
    """3D points of every frame from ``detections`` (camera names as in ``rig``): labelled detections are
    triangulated per (frame, label); unlabelled ones go through correspondence first. ``source`` (the
    detections' file) is named in the size-limit errors (`check_size`)."""
    from mocap.reconstruct.correspondence import correspond
    from mocap.reconstruct.triangulation import (
        _cams_for,
        reprojection_errors,
        triangulate_labelled,
        undistort_detections,
    )

    opt = options or ReconstructOptions()
    opt.validate()
    check_size(detections, opt, source)
    timings = {} if timings is None else timings
    det = align_cameras(detections, rig)
    n_frames = det.n_frames
    labelled = det.labelled
    t = time.perf_counter()
    # labelled: the compiled triangulation undistorts in the same pass (xn=None); correspondence needs
    # the undistorted points of every detection first
    xn = None if labelled else undistort_detections(rig, det.camera, det.xy)
    timings["undistort"] = time.perf_counter() - t
    t = time.perf_counter()
    if labelled:
        fr, lab, res, V = triangulate_labelled(rig, det.frame, det.camera, det.label, det.xy, xn, n_frames,
                                               len(det.label_names), min_cameras=opt.labelled_min_cameras,
                                               outlier_px=opt.outlier_px, iterations=opt.iterations)
        keep = res.n_cameras >= 2
        fr, lab, V = fr[keep], lab[keep], V[keep]
        xyz, resid, ncam = res.xyz[keep], res.residual[keep], res.n_cameras[keep]
        stats = {"detections": len(det), "points": int(keep.sum()),
                 "unused_detections": int(len(det) - (V >= 0).sum())}
        timings["triangulation"] = time.perf_counter() - t
        points = Points3D(fr, xyz, resid, ncam, n_frames, label=lab, label_names=det.label_names)
    else:
        r = correspond(rig, det.frame, det.camera, det.xy, xn, n_frames, epipolar_px=opt.epipolar_px,
                       reprojection_px=opt.reprojection_px, min_cameras=opt.min_cameras,
                       max_residual_px=opt.max_residual_px, outlier_px=opt.outlier_px,
                       iterations=opt.iterations, passes=opt.passes, two_camera_gate=opt.two_camera_gate)
        V, xyz, stats = r.views, r.xyz, r.stats
        timings["correspondence"] = time.perf_counter() - t
        points = Points3D(r.frame, xyz, r.residual, r.n_cameras, n_frames)
    used = V >= 0
    Vi = np.maximum(V, 0)
    error = np.where(used, reprojection_errors(_cams_for(rig), xyz, det.xy[Vi]) if len(V) else
                     np.zeros(V.shape), np.nan)
    return PointsResult(points, V, error, _residual_m(rig, xyz, np.nan_to_num(error), used), stats)


def _point_hash(frame, xyz):
    b = np.ascontiguousarray(xyz, np.float64).view(np.uint64).reshape(-1, 3)
    h = np.asarray(frame, np.uint64) * np.uint64(0x9E3779B97F4A7C15)
    for k, m in enumerate((0xBF58476D1CE4E5B9, 0x94D049BB133111EB, 0xD6E8FEB86659FD93)):
        h = (h ^ b[:, k]) * np.uint64(m)
    return h


def _attach_residuals(markers: Markers, points: Points3D, residual_m: np.ndarray) -> Markers:
    """``markers`` with residuals (metres) of the samples that are exactly a reconstructed point (found
    by hashing frame and coordinates), NaN elsewhere (filled or moved samples)."""
    F, M = markers.n_frames, markers.n_markers
    res = np.full((F, M), np.nan)
    if len(points) and F and M:
        with np.errstate(over="ignore"):
            hp = _point_hash(points.frame, points.xyz)
            o = np.argsort(hp)
            hp = hp[o]
            vis = markers.visible()
            if markers.filled is not None:
                vis &= ~markers.filled
            fi, mi = np.nonzero(vis)
            q = _point_hash(fi, markers.positions[fi, mi])
        k = np.minimum(np.searchsorted(hp, q), hp.size - 1)
        cand = o[k]
        ok = ((hp[k] == q) & (points.frame[cand] == fi)
              & (points.xyz[cand] == markers.positions[fi, mi]).all(1))
        res[fi[ok], mi[ok]] = residual_m[cand[ok]]
    return Markers(markers.names, markers.positions, markers.rate, markers.frames, markers.times, res,
                   markers.filled)


def _labelled_markers(points: Points3D, rate: float, markerset) -> Markers:
    names = list(points.label_names)
    order = list(range(len(names)))
    if markerset is not None:
        in_set = [names.index(n) for n in markerset.names if n in names]
        order = in_set + [i for i in range(len(names)) if i not in in_set]
    col = np.empty(len(names), np.int64)
    col[order] = np.arange(len(order))
    pos = np.full((points.n_frames, len(names), 3), np.nan)
    pos[points.frame, col[points.label]] = points.xyz
    return Markers(tuple(names[i] for i in order), pos, rate)


def reconstruct(detections: Detections, rig: CameraRig, rate, *, markerset=None, skeleton=None,
                options: ReconstructOptions | None = None, source=None) -> ReconstructionResult:
    """Labelled 3D marker trajectories from 2D ``detections`` seen by the calibrated ``rig`` at ``rate``
    Hz. With ``markerset`` and ``skeleton`` the trajectories are labelled with the set's names, else
    named M001...; labelled detections skip correspondence, tracking and labelling. Each run of measured
    samples is smoothed in time (``options.smoothing``, `mocap.reconstruct.smoothing`), then gaps up to
    ``options.max_spline_gap`` frames are filled (flagged in ``Markers.filled``). ``source``: the file
    the detections came from, named when they exceed ``options.max_frames`` or
    ``options.max_detections_per_frame`` (checked first, before any allocation)."""
    from mocap.reconstruct.report import build_report

    t_all = time.perf_counter()
    opt = options or ReconstructOptions()
    opt.validate()
    rate = check_rate(rate)
    check_size(detections, opt, source)
    if markerset is not None and skeleton is None and not detections.labelled:
        raise MocapError("labelling unlabelled detections needs a skeleton with the marker set")
    timings: dict[str, float] = {}
    pr = reconstruct_points(detections, rig, opt, timings, source)
    points = pr.points
    info: dict = {}
    if points.label is not None:
        markers = _labelled_markers(points, rate, markerset)
    else:
        from mocap.reconstruct.tracking import track

        t = time.perf_counter()
        markers = track(points, rate)
        timings["tracking"] = time.perf_counter() - t
        info["trajectories"] = markers.n_markers
        if markerset is not None and skeleton is not None:
            from mocap.reconstruct.labelling import label_trajectories

            t = time.perf_counter()
            markers, linfo = label_trajectories(markers, markerset, skeleton)
            timings["labelling"] = time.perf_counter() - t
            info["labelling"] = linfo
    markers = _attach_residuals(markers, points, pr.residual_m)
    unsmoothed = None
    if opt.smoothing != "none":
        from mocap.reconstruct.smoothing import smooth_markers

        t = time.perf_counter()
        unsmoothed = markers
        markers, info["smoothing"] = smooth_markers(markers, method=opt.smoothing,
                                                    cutoff_hz=opt.smoothing_cutoff_hz,
                                                    order=opt.smoothing_order, min_run=opt.smoothing_min_run)
        timings["smoothing"] = time.perf_counter() - t
    if opt.fill_gaps:
        t = time.perf_counter()
        try:
            from mocap.reconstruct.gapfill import fill_gaps
        except ImportError:
            info["gap_filling"] = "unavailable"
        else:
            kw = {"max_rigid_gap": opt.max_rigid_gap} if opt.max_rigid_gap else {}
            markers = fill_gaps(markers, markerset=markerset, max_spline_gap=opt.max_spline_gap, **kw)
        timings["gap filling"] = time.perf_counter() - t
    t = time.perf_counter()
    report = build_report(detections, rig, rate, pr, markers, info, opt)
    timings["report"] = time.perf_counter() - t
    timings["total"] = time.perf_counter() - t_all
    report["timings_s"] = {k: float(v) for k, v in timings.items()}
    return ReconstructionResult(markers, report, timings, points, unsmoothed)


# -------------------------------------------------------------------------------------------------- session


def session_inputs(session_dir) -> dict:
    """The reconstruct stage's inputs named by ``SESSION/session.toml`` (read and checked by
    `mocap.pipeline.session.load_session`: unknown tables and keys, values that are not tables, bad
    rates are errors naming the line): detections, fps, marker set and skeleton (``[subject]``, else
    ``[truth]``), the BVH units, and ``[reconstruct]``'s options."""
    from mocap.pipeline.session import load_session

    s = load_session(session_dir)
    root, path = s.root, s.path

    def text(table, key):
        v = s.table(table).get(key)
        if v is not None and not (isinstance(v, str) and v):
            raise FormatError(str(path), f"[{table}] {key}: expected a file name (a string), found {v!r:.60}",
                              s.line_of(table, key))
        return v

    det = text("capture", "detections")
    if not det:
        raise FormatError(str(path), "[capture] detections: missing (the 2D detections to reconstruct)",
                          s.line_of("capture"))

    def pick(key):
        v = text("subject", key) or text("truth", key)
        return s.file(v) if v else None

    return {"root": root, "path": path, "detections": s.file(det), "fps": s.table("session").get("fps"),
            "markerset": pick("markerset"), "skeleton": pick("skeleton"),
            "bvh_units": text("subject", "bvh_units") or text("truth", "bvh_units") or "cm",
            "options": s.table("reconstruct")}


def session_options(ins: dict) -> ReconstructOptions:
    """`ReconstructOptions` from ``[reconstruct]`` of a session (``session_inputs``'s dict): unknown keys
    and values of the wrong type are errors naming the key."""
    import dataclasses

    fields = {f.name: f for f in dataclasses.fields(ReconstructOptions)}
    for k, v in ins["options"].items():
        if k not in fields:
            raise FormatError(str(ins["path"]), f"[reconstruct] {k}: unknown setting "
                              f"(expected one of {', '.join(sorted(fields))})")
        default = fields[k].default
        ok = (isinstance(v, str) if isinstance(default, str) else
              isinstance(v, bool) if isinstance(default, bool) else
              isinstance(v, int | float) and not isinstance(v, bool) if isinstance(default, float) else
              isinstance(v, int) and not isinstance(v, bool))
        if not ok:
            raise FormatError(str(ins["path"]), f"[reconstruct] {k}: expected {type(default).__name__}, "
                              f"found {v!r}")
    opt = ReconstructOptions(**ins["options"])
    opt.validate()
    return opt


def reconstruct_session(session_dir, calibration=None, options: ReconstructOptions | None = None
                        ) -> ReconstructionResult:
    """`reconstruct` with everything from the session folder: ``[capture] detections``, ``[session]
    fps``, the marker set and skeleton of ``[subject]`` (else ``[truth]``); ``calibration`` a path
    (default ``SESSION/output/calibration.toml``); ``options`` default from ``[reconstruct]``."""
    from mocap.io.calibration_toml import read_calibration
    from mocap.io.detections import read_detections

    ins = session_inputs(session_dir)
    rate = check_rate(ins["fps"], f"{ins['path']}: [session] fps: ")
    calib = Path(calibration) if calibration is not None else ins["root"] / "output" / "calibration.toml"
    if not calib.exists():
        raise MocapError(f"{calib}: calibration not found (run 'mocap calibrate' first or give one)")
    rig, _ = read_calibration(calib)
    if options is None:
        options = session_options(ins)
    det = read_detections(ins["detections"], camera_names=rig.names)
    markerset = skeleton = None
    if ins["markerset"] is not None:
        from mocap.io.markerset_toml import read_markerset

        markerset = read_markerset(ins["markerset"])
    if ins["skeleton"] is not None and not det.labelled:
        from mocap.io.bvh import read_bvh

        skeleton = read_bvh(ins["skeleton"], units=ins["bvh_units"]).skeleton
    if skeleton is None and not det.labelled:
        markerset = None  # nothing to label with: unnamed trajectories
    res = reconstruct(det, rig, rate, markerset=markerset, skeleton=skeleton, options=options,
                      source=ins["detections"])
    res.report["inputs"] = {"session": os.fspath(ins["root"]), "detections": os.fspath(ins["detections"]),
                            "calibration": os.fspath(calib)}
    return res

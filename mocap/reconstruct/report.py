"""The reconstruct stage's report: a JSON-serialisable dict (what ``mocap reconstruct`` prints and
``--json`` writes) and its text form."""

from __future__ import annotations

import numpy as np

__all__ = ["build_report", "format_report"]


def _jsonable(v):
    if isinstance(v, dict):
        return {str(k): _jsonable(x) for k, x in v.items()}
    if isinstance(v, list | tuple):
        return [_jsonable(x) for x in v]
    if isinstance(v, np.ndarray):
        return _jsonable(v.tolist())
    if isinstance(v, bool | np.bool_):
        return bool(v)
    if isinstance(v, int | np.integer):
        return int(v)
    if isinstance(v, float | np.floating):
        f = float(v)
        return f if np.isfinite(f) else None
    if v is None or isinstance(v, str):
        return v
    return str(v)


def _stats(a) -> dict:
    a = np.asarray(a, np.float64)
    a = a[np.isfinite(a)]
    if a.size == 0:
        return {"mean": None, "median": None, "min": None, "max": None}
    return {"mean": float(a.mean()), "median": float(np.median(a)), "min": float(a.min()),
            "max": float(a.max())}


def build_report(detections, rig, rate, pr, markers, info: dict, options) -> dict:
    """Counts and quality figures of a reconstruction: detections, points and markers per frame, residuals
    per camera (px), smoothing, gaps filled, labelling confidence, ghosts rejected."""
    pts = pr.points
    F = pts.n_frames
    per_frame = np.bincount(pts.frame, minlength=F) if F else np.zeros(0, np.int64)
    vis = markers.visible()
    filled = markers.filled if markers.filled is not None else np.zeros(vis.shape, bool)
    found = (vis & ~filled).sum(axis=1)
    cams = {}
    for c, name in enumerate(rig.names):
        e = pr.error[:, c] if pr.error.size else np.zeros(0)
        e = e[np.isfinite(e)]
        cams[name] = {"views": int(e.size), "rms_px": float(np.sqrt(np.mean(e * e))) if e.size else None,
                      "median_px": float(np.median(e)) if e.size else None,
                      "detections": int((detections.camera == detections.camera_names.index(name)).sum())
                      if name in detections.camera_names else 0}
    st = dict(pr.stats)
    n_det = len(detections)
    used = int((pr.views >= 0).sum())
    in_markers = int((vis & ~filled).sum())
    labelled_input = pts.label is not None
    report = {
        "input": {"detections": n_det, "frames": int(F), "cameras": rig.n_cameras, "rate_hz": float(rate),
                  "labelled": bool(labelled_input)},
        "points": {"total": len(pts), "per_frame": _stats(per_frame), "cameras_per_point": _stats(
            pts.n_cameras), "residual_px": _stats(pts.residual),
            "residual_mm": _stats(pr.residual_m * 1000.0)},
        "markers": {"names": list(markers.names), "count": markers.n_markers,
                    "found_per_frame": _stats(found),
                    "found_per_frame_list": [int(v) for v in found],
                    "samples": in_markers,
                    "per_marker_found": {n: int(v) for n, v in zip(markers.names, (vis & ~filled).sum(0),
                                                                     strict=True)}},
        "residuals_per_camera": cams,
        "gaps_filled": {"samples": int(filled.sum()),
                        "per_marker": {n: int(v) for n, v in zip(markers.names, filled.sum(0), strict=True)
                                       if v}},
        "ghosts_rejected": {"detections_unused": n_det - used,
                            "points_rejected": int(st.get("rejected_points", 0)),
                            "points_not_in_trajectories": int(max(len(pts) - in_markers, 0))},
        "correspondence": {k: int(v) for k, v in st.items()},
        "options": {k: getattr(options, k) for k in options.__dataclass_fields__},
    }
    if "labelling" in info:
        report["labelling"] = info["labelling"]
    if "trajectories" in info:
        report["trajectories"] = info["trajectories"]
    if "smoothing" in info:
        report["smoothing"] = info["smoothing"]
    if "gap_filling" in info:
        report["gaps_filled"]["note"] = info["gap_filling"]
    return _jsonable(report)


def format_report(report: dict) -> str:
    """A few lines of text for the terminal."""
    i, p, m = report["input"], report["points"], report["markers"]
    g = report["ghosts_rejected"]
    lines = [
        f"input      {i['detections']} detections, {i['frames']} frames at {i['rate_hz']:g} Hz, "
        f"{i['cameras']} cameras{' (labelled)' if i['labelled'] else ''}",
        f"points     {p['total']} ({_num(p['per_frame']['mean'])} per frame), "
        f"{_num(p['cameras_per_point']['mean'])} cameras per point, residual median "
        f"{_num(p['residual_px']['median'], 3)} px ({_num(p['residual_mm']['median'], 3)} mm)",
        f"markers    {m['count']}, found per frame {_num(m['found_per_frame']['mean'])} (min "
        f"{_num(m['found_per_frame']['min'], 0)}, max {_num(m['found_per_frame']['max'], 0)})",
        f"gaps       {report['gaps_filled']['samples']} samples filled"
        + (f" ({report['gaps_filled']['note']})" if "note" in report["gaps_filled"] else ""),
        f"ghosts     {g['detections_unused']} detections unused, {g['points_rejected']} points rejected, "
        f"{g['points_not_in_trajectories']} points left out of trajectories",
    ]
    sm = report.get("smoothing")
    if isinstance(sm, dict):
        fc = sm.get("cutoff_hz")
        cut = (f"cutoff {fc:g} Hz" if isinstance(fc, int | float) else
               f"cutoff median {_num(fc.get('median'))} Hz (10-90 %: {_num(fc.get('p10'))}-"
               f"{_num(fc.get('p90'))} Hz)" if isinstance(fc, dict) else "")
        lines.insert(3, f"smoothing  {sm['method']} (order {sm['order']}): {sm['runs']} runs, "
                        f"{sm['samples']} samples, {cut}, RMS change {_num(sm.get('rms_change_mm'), 3)} mm; "
                        f"{sm['samples_left']} samples in short runs left")
    lab = report.get("labelling")
    if isinstance(lab, dict):
        conf = lab.get("confidence")
        if isinstance(conf, dict):
            vals = [v for v in conf.values() if isinstance(v, int | float)]
            low = sorted((v, k) for k, v in conf.items() if isinstance(v, int | float))[:3]
            text = (f"mean {np.mean(vals):.3f}, lowest " + ", ".join(f"{k} {v:.3f}" for v, k in low)
                    if vals else "-")
        else:
            text = _num(conf, 3) if isinstance(conf, int | float) else str(conf)
        lines.append(f"labelling  confidence {text}")
    cams = report["residuals_per_camera"]
    lines.append("cameras    " + ", ".join(f"{n} {_num(c['rms_px'], 3)} px ({c['views']})"
                                          for n, c in cams.items()))
    t = report.get("timings_s", {})
    if t:
        lines.append("time       " + ", ".join(f"{k} {v:.2f} s" for k, v in t.items()))
    return "\n".join(lines)


def _num(v, d: int = 1) -> str:
    return "-" if v is None else f"{v:.{d}f}"

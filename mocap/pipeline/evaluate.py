"""Accuracy of a pipeline's outputs against the ground truth of a synthetic session (``mocap eval``).

Pure metric functions on the library's containers (metres, Z-up, radians inside; the reports give mm, px,
degrees and percent), and `evaluate` that reads the files of an output folder and a truth folder. Every
metric is defined in ``docs/pipeline.md``; in short:

- calibration, per camera matched by name: focal length error (% of the true fx, fy: the larger), principal
  point distance (px), camera centre distance (mm), orientation angle (degrees, geodesic); both raw and
  after the best-fit similarity (Umeyama, on the camera centres) that maps the estimated world frame onto
  the true one (a calibration without a floor board or a wand is only defined up to such a transform);
- markers: per reconstructed sample the distance to the nearest true marker of the same frame (RMSE, max);
  completeness: the share of true marker-frames (seen by >= 2 cameras, when that is known) that some
  reconstructed sample within ``match_tol`` has as nearest true marker; labelling accuracy: the share of
  matched samples whose name is that of their nearest true marker; ghosts: samples with no true marker
  within ``match_tol``;
- motion, joints matched by name, frames by index: joint position error (mean over joints and frames of
  the world-position distance, mm), joint angle RMSE per joint (geodesic angle between the local rotations,
  degrees);
- solve: marker RMS, the RMS distance between each observed marker and the same marker on the solved
  model (``p_joint + R_joint · offset``).
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

__all__ = [
    "umeyama",
    "calibration_errors",
    "marker_errors",
    "motion_errors",
    "solve_marker_rms",
    "model_markers",
    "seen_counts",
    "evaluate",
    "format_evaluation",
]


def _rms(x: np.ndarray) -> float | None:
    x = np.asarray(x, np.float64)
    return float(np.sqrt(np.mean(x * x))) if x.size else None


def _f(x) -> float | None:
    """A JSON-friendly float (None for NaN or no value)."""
    if x is None:
        return None
    x = float(x)
    return x if math.isfinite(x) else None


# ---------------------------------------------------------------------------------------------------------
# calibration

def umeyama(src: np.ndarray, dst: np.ndarray, *, scale: bool = True) -> tuple[float, np.ndarray, np.ndarray]:
    """Least-squares similarity dst ~ s R src + t (Umeyama 1991) of (N, 3) point sets; returns (s, R, t).

    Needs N >= 3 points not all on a line for a unique rotation. ``scale=False`` fixes s = 1. One fit of
    `mocap.rotations.rigid.rigid_fit` (batched) with this function's checks."""
    src = np.asarray(src, np.float64)
    dst = np.asarray(dst, np.float64)
    if src.shape != dst.shape or src.ndim != 2 or src.shape[1] != 3 or src.shape[0] < 3:
        raise ValueError("umeyama needs two (N, 3) point sets with N >= 3")
    from mocap.rotations.rigid import rigid_fit

    fit = rigid_fit(src, dst, scale=scale)
    return float(fit.scale), fit.R, fit.t


def _rotation_angle_deg(Ra: np.ndarray, Rb: np.ndarray) -> np.ndarray:
    """(C,) geodesic angle between rotation matrices (C, 3, 3), degrees (stable for tiny angles)."""
    from mocap.rotations import quat_angle, quat_from_matrix

    return np.degrees(quat_angle(quat_from_matrix(Ra), quat_from_matrix(Rb)))


def _match_cameras(names, truth_names) -> tuple[list[int], list[int]]:
    common = [n for n in names if n in set(truth_names)]
    if common:
        return [list(names).index(n) for n in common], [list(truth_names).index(n) for n in common]
    if len(names) == len(truth_names):  # renamed cameras: by order
        return list(range(len(names))), list(range(len(names)))
    raise ValueError(f"no camera names in common between the calibration ({', '.join(names)}) and the "
                     f"truth ({', '.join(truth_names)})")


def _camera_table(rig, truth, R: np.ndarray, centers: np.ndarray, ie: list[int], it: list[int]) -> dict:
    K, Kt = rig.K[ie], truth.K[it]
    focal = 100.0 * np.maximum(np.abs(K[:, 0, 0] / Kt[:, 0, 0] - 1), np.abs(K[:, 1, 1] / Kt[:, 1, 1] - 1))
    pp = np.linalg.norm(K[:, :2, 2] - Kt[:, :2, 2], axis=1)
    centre = 1000.0 * np.linalg.norm(centers - truth.centers[it], axis=1)
    angle = _rotation_angle_deg(R, truth.R[it])
    return {"focal_pct": focal, "principal_px": pp, "centre_mm": centre, "angle_deg": angle}


def calibration_errors(rig, truth) -> dict:
    """Per-camera errors of a `CameraRig` against the true one, raw and after the best-fit similarity.

    Returns {"cameras": [{name, focal_pct, principal_px, centre_mm, angle_deg, aligned_centre_mm,
    aligned_angle_deg}], "max": {...}, "mean": {...}, "alignment": {scale, rotation_deg, translation_mm}}."""
    ie, it = _match_cameras(rig.names, truth.names)
    raw = _camera_table(rig, truth, rig.R[ie], rig.centers[ie], ie, it)
    out = {"cameras": [], "max": {}, "mean": {}, "alignment": None}
    aligned = None
    if len(ie) >= 3:
        s, Q, t = umeyama(rig.centers[ie], truth.centers[it])
        # world_true = s Q world_est + t, so a camera's rotation in the true frame is R Q^T
        aligned = _camera_table(rig, truth, rig.R[ie] @ Q.T, (s * (Q @ rig.centers[ie].T)).T + t, ie, it)
        out["alignment"] = {"scale": float(s), "rotation_deg": float(_rotation_angle_deg(Q[None],
                                                                                          np.eye(3)[None])[0]),
                            "translation_mm": float(1000.0 * np.linalg.norm(t)),
                            "matrix": Q.tolist(), "translation_m": t.tolist()}
    for k, c in enumerate(ie):
        row = {"name": rig.names[c], "truth": truth.names[it[k]]}
        row.update({key: float(v[k]) for key, v in raw.items()})
        if aligned is not None:
            row["aligned_centre_mm"] = float(aligned["centre_mm"][k])
            row["aligned_angle_deg"] = float(aligned["angle_deg"][k])
        out["cameras"].append(row)
    keys = list(raw) + (["aligned_centre_mm", "aligned_angle_deg"] if aligned is not None else [])
    for key in keys:
        v = np.array([r[key] for r in out["cameras"]])
        out["max"][key] = float(v.max())
        out["mean"][key] = float(v.mean())
    out["missing_cameras"] = [n for n in truth.names if n not in set(truth.names[i] for i in it)]
    return out


# ---------------------------------------------------------------------------------------------------------
# 3D markers

def _frame_index(markers) -> np.ndarray:
    """(F,) 0-based frame index of each sample on the capture's time line (times x rate, rounded)."""
    return np.rint(np.asarray(markers.times) * markers.rate).astype(np.int64)


def marker_errors(markers, truth, *, seen: np.ndarray | None = None, match_tol: float = 0.01,
                  chunk_frames: int = 2048) -> dict:
    """Reconstructed `Markers` against the true `Markers` (same capture; frames aligned on time x rate).

    seen: (F_truth, M_truth) bool, the true marker-frames that count for completeness (e.g. seen by >= 2
    cameras); default every present true marker-frame. match_tol: metres. Distances in the report are mm."""
    if abs(markers.rate - truth.rate) > 1e-6 * truth.rate:
        raise ValueError(f"frame rates differ: {markers.rate:g} Hz reconstructed, {truth.rate:g} Hz true")
    fi, ft = _frame_index(markers), _frame_index(truth)
    order = np.argsort(ft, kind="stable")
    pos = np.clip(np.searchsorted(ft[order], fi), 0, max(ft.size - 1, 0))
    rows = (np.where(ft[order][pos] == fi, order[pos], -1) if ft.size
            else np.full(fi.shape, -1, np.int64))
    keep = rows >= 0
    est = markers.positions[keep]  # (F, Mo, 3)
    tru = truth.positions[rows[keep]]  # (F, Mt, 3)
    tpresent = np.isfinite(tru).all(-1)
    seen_t = tpresent if seen is None else (np.asarray(seen, bool)[rows[keep]] & tpresent)
    filled = (np.zeros(est.shape[:2], bool) if markers.filled is None
              else np.asarray(markers.filled)[keep])
    F, Mo, Mt = est.shape[0], est.shape[1], tru.shape[1]
    nearest = np.full((F, Mo), -1, np.int64)
    dist = np.full((F, Mo), np.nan)
    for a in range(0, F, chunk_frames):  # (chunk, Mo, Mt) distances, chunked for long takes
        e, t = est[a:a + chunk_frames], tru[a:a + chunk_frames]
        d = np.linalg.norm(e[:, :, None, :] - t[:, None, :, :], axis=-1)
        d = np.where(np.isfinite(d), d, np.inf)
        k = np.argmin(d, axis=2)
        dk = np.take_along_axis(d, k[..., None], axis=2)[..., 0]
        ok = np.isfinite(dk)
        nearest[a:a + chunk_frames] = np.where(ok, k, -1)
        dist[a:a + chunk_frames] = np.where(ok, dk, np.nan)
    present = np.isfinite(est).all(-1) & np.isfinite(dist)
    matched = present & (dist <= match_tol)
    ghosts = present & ~matched
    # completeness: a true marker-frame is reconstructed if some matched sample has it as nearest
    hit = np.zeros((F, Mt), bool)
    ff, mm = np.nonzero(matched)
    hit[ff, nearest[ff, mm]] = True
    # labelling: samples named like a true marker, among the matched ones
    tindex = {n: i for i, n in enumerate(truth.names)}
    label = np.array([tindex.get(n, -1) for n in markers.names], np.int64)
    named = matched & (label[None, :] >= 0)
    correct = named & (nearest == label[None, :])
    d_all = dist[matched] * 1000.0
    d_meas = dist[matched & ~filled] * 1000.0
    d_fill = dist[matched & filled] * 1000.0
    n_seen = int(seen_t.sum())
    out = {
        "frames": int(F),
        "markers": int(Mo),
        "true_markers": int(Mt),
        "samples": int(present.sum()),
        "matched": int(matched.sum()),
        "filled": int((present & filled).sum()),
        "rmse_mm": _rms(d_all),
        "rmse_measured_mm": _rms(d_meas),
        "rmse_filled_mm": _rms(d_fill),
        "max_mm": float(d_all.max()) if d_all.size else None,
        "p95_mm": float(np.percentile(d_all, 95)) if d_all.size else None,
        "seen_marker_frames": n_seen,
        "completeness": float((hit & seen_t).sum() / n_seen) if n_seen else None,
        "completeness_all": float(hit.sum() / max(int(tpresent.sum()), 1)),
        "ghosts": int(ghosts.sum()),
        "ghost_fraction": float(ghosts.sum() / max(int(present.sum()), 1)),
        "labelled": int(named.sum()),
        "label_accuracy": float(correct.sum() / named.sum()) if named.any() else None,
        "match_tol_mm": match_tol * 1000.0,
    }
    per = []
    for m, name in enumerate(markers.names):
        d = dist[matched[:, m], m] * 1000.0
        per.append({"name": name, "rmse_mm": _rms(d), "samples": int(present[:, m].sum()),
                    "label_accuracy": (float(correct[:, m].sum() / named[:, m].sum()) if named[:, m].any()
                                       else None)})
    out["per_marker"] = per
    return out


def seen_counts(rig, truth_markers, motion=None) -> np.ndarray:
    """(F, M) number of cameras that see each true marker (in front, in the image and the lens's field, and,
    given the true `Motion`, not hidden by the body: the synthetic capture's occlusion model)."""
    from mocap.synth.capture import body_capsules, marker_visibility

    X = np.asarray(truth_markers.positions)
    capsules = None
    if motion is not None:
        from mocap.kinematics import end_site_positions

        wq, wp = motion.forward_kinematics()
        n = min(motion.n_frames, X.shape[0])
        X = X[:n]
        capsules = body_capsules(motion.skeleton, wp[:n], end_site_positions(motion.skeleton, wq[:n], wp[:n]))
    vis = marker_visibility(rig, X, capsules)["visible"]
    counts = vis.sum(-1)
    if counts.shape[0] < truth_markers.n_frames:  # frames past the motion: no occlusion information
        counts = np.concatenate([counts, np.full((truth_markers.n_frames - counts.shape[0], counts.shape[1]),
                                                 rig.n_cameras)])
    return counts


# ---------------------------------------------------------------------------------------------------------
# motion

def _metres(motion):
    from mocap.motion import change_units, change_up

    return change_up(change_units(motion, "m"), "z")


def motion_errors(motion, truth, *, joints=None, align=None) -> dict:
    """A solved `Motion` against the true one: joints matched by name, frames by index (the shorter take).

    joints: names that count for the overall angle RMSE (default: every common joint). align: (s, Q, t), a
    similarity applied to the solved world (positions, and the roots' rotations) first. Errors in mm and
    degrees; per joint: position error mean, angle RMSE."""
    from mocap.rotations import quat_angle

    if abs(motion.fps - truth.fps) > 1e-6 * truth.fps:
        raise ValueError(f"frame rates differ: {motion.fps:g} fps solved, {truth.fps:g} fps true")
    a, b = _metres(motion), _metres(truth)
    common = [n for n in a.skeleton.names if n in set(b.skeleton.names)]
    if not common:
        raise ValueError("the solved and the true skeleton have no joint names in common")
    ia = np.array([a.skeleton.index(n) for n in common])
    ib = np.array([b.skeleton.index(n) for n in common])
    n = min(a.n_frames, b.n_frames)
    _, pa = a.forward_kinematics()
    _, pb = b.forward_kinematics()
    rot_a = np.asarray(a.rotations)
    if align is not None:
        from mocap.rotations import quat_from_matrix, quat_mul

        s, Q, t = align
        pa = s * pa @ np.asarray(Q).T + np.asarray(t)
        rot_a = rot_a.copy()
        roots = a.skeleton.roots
        rot_a[:, roots] = quat_mul(quat_from_matrix(np.asarray(Q)), rot_a[:, roots])
    pos = np.linalg.norm(pa[:n, ia] - pb[:n, ib], axis=-1) * 1000.0  # (F, J) mm
    ang = np.degrees(quat_angle(rot_a[:n, ia], b.rotations[:n, ib]))  # (F, J) degrees
    sel = np.ones(len(common), bool) if joints is None else np.isin(common, list(joints))
    per = [{"name": name, "position_mm": float(pos[:, j].mean()) if n else None,
            "angle_rmse_deg": _rms(ang[:, j])} for j, name in enumerate(common)]
    return {
        "frames": int(n),
        "frames_solved": int(motion.n_frames),
        "frames_true": int(truth.n_frames),
        "joints": len(common),
        "joint_position_mm": float(pos.mean()) if pos.size else None,
        "joint_position_max_mm": float(pos.max()) if pos.size else None,
        "joint_angle_rmse_deg": _rms(ang[:, sel]),
        "joint_angle_rmse_all_deg": _rms(ang),
        "angle_joints": int(sel.sum()),
        "per_joint": per,
    }


def model_markers(motion, markerset) -> np.ndarray:
    """(F, M, 3) metres, Z-up: each marker of ``markerset`` on the solved model (p_joint + R_joint offset)."""
    from mocap.rotations import quat_apply

    m = _metres(motion)
    idx = markerset.check(m.skeleton)
    wq, wp = m.forward_kinematics()
    return wp[:, idx] + quat_apply(wq[:, idx], np.asarray(markerset.offsets))


def solve_marker_rms(motion, markerset, markers) -> dict:
    """RMS (mm) of observed `Markers` minus the marker set's markers on the solved ``motion`` (frames by
    index; markers by name; missing samples skipped). Also the max and the RMS per marker."""
    model = model_markers(motion, markerset)
    names = [nm for nm in markerset.names if nm in set(markers.names)]
    if not names:
        raise ValueError("no marker of the marker set is in the marker file")
    im = np.array([markerset.names.index(nm) for nm in names])
    io = np.array([markers.names.index(nm) for nm in names])
    n = min(model.shape[0], markers.n_frames)
    d = np.linalg.norm(model[:n, im] - np.asarray(markers.positions)[:n, io], axis=-1) * 1000.0
    ok = np.isfinite(d)
    per = [{"name": nm, "rms_mm": _rms(d[ok[:, k], k])} for k, nm in enumerate(names)]
    return {"marker_rms_mm": _rms(d[ok]), "marker_max_mm": float(d[ok].max()) if ok.any() else None,
            "samples": int(ok.sum()), "per_marker": per}


def _marker_joints(skeleton, markerset) -> list[str]:
    """Joints whose local rotation moves at least one marker: a joint carrying markers and its ancestors."""
    keep = set()
    for j in markerset.joints:
        if j not in skeleton.names:
            continue
        k = skeleton.index(j)
        while k >= 0:
            keep.add(k)
            k = int(skeleton.parents[k])
    # a joint carrying markers turns them; a joint whose only marker-carrying descendant is itself still
    # counts, and leaves with no marker below them do not
    return [skeleton.names[k] for k in sorted(keep)]


# ---------------------------------------------------------------------------------------------------------
# files

def _truth_files(truth_dir: Path) -> dict[str, Path]:
    """The truth files: from a session folder's ``[truth]`` table, or a folder holding them by name."""
    truth_dir = Path(truth_dir)
    names = {"calibration": "calibration.toml", "markers": "markers.trc", "motion": "motion.bvh",
             "skeleton": "skeleton.bvh", "markerset": "markerset.toml"}
    toml = truth_dir / "session.toml"
    if toml.is_file():
        import tomllib

        table = tomllib.loads(toml.read_text(encoding="utf-8")).get("truth", {})
        return {k: truth_dir / table.get(k, f"truth/{v}") for k, v in names.items()}
    return {k: truth_dir / v for k, v in names.items()}


def _bvh_frame(out_dir: Path) -> dict:
    """Units and up axis the run's export wrote motion.bvh in (its report's settings), default cm, Y-up."""
    import json

    try:
        st = json.loads((out_dir / "reports" / "export.json").read_text(encoding="utf-8"))["settings"]
        return {"units": str(st.get("bvh_units", "cm")), "up": str(st.get("bvh_up", "y"))}
    except (OSError, ValueError, KeyError, TypeError):
        return {"units": "cm", "up": "y"}


def evaluate(output_dir, truth_dir, *, match_tol: float = 0.01, markerset=None) -> dict:
    """Every metric that the files present allow: ``output_dir`` holds calibration.toml, markers.trc
    (or .c3d), motion.bvh (any may be absent); ``truth_dir`` the truth files (or is a session folder).

    Returns {"calibration": ..., "markers": ..., "motion": ..., "solve": ..., "summary": {...}} with None
    for what could not be evaluated, and "skipped": {section: reason}."""
    from mocap.errors import MocapError
    from mocap.io.bvh import read_bvh
    from mocap.io.calibration_toml import read_calibration
    from mocap.io.markerset_toml import read_markerset
    from mocap.io.trc import read_trc

    out_dir, tdir = Path(output_dir), Path(truth_dir)
    if (out_dir / "session.toml").is_file() and (out_dir / "output").is_dir():
        out_dir = out_dir / "output"
    if not out_dir.is_dir():
        raise MocapError(f"{out_dir}: no such output folder")
    truth = _truth_files(tdir)
    if not any(p.is_file() for p in truth.values()):
        raise MocapError(f"{tdir}: no truth files (expected calibration.toml, markers.trc, motion.bvh, "
                         "markerset.toml)")
    res: dict = {"output": str(out_dir), "truth": str(tdir), "calibration": None, "markers": None,
                 "motion": None, "solve": None, "markers_aligned": None, "motion_aligned": None,
                 "skipped": {}}

    def read_markers(path: Path):
        if path.suffix.lower() == ".trc":
            return read_trc(path)
        from mocap.io.markers_file import read_markers as rm

        return rm(path)

    truth_rig = read_calibration(truth["calibration"])[0] if truth["calibration"].is_file() else None
    truth_motion = read_bvh(truth["motion"]) if truth["motion"].is_file() else None
    truth_markers = read_trc(truth["markers"]) if truth["markers"].is_file() else None
    ms_path = Path(markerset) if markerset else None
    if ms_path is None:
        for cand in (out_dir / "markerset.toml", truth["markerset"]):
            if cand.is_file():
                ms_path = cand
                break
    ms = read_markerset(ms_path) if ms_path is not None else None

    cal = out_dir / "calibration.toml"
    align = None
    if cal.is_file() and truth_rig is not None:
        res["calibration"] = calibration_errors(read_calibration(cal)[0], truth_rig)
        al = res["calibration"]["alignment"]
        if al is not None:
            align = (al["scale"], np.array(al["matrix"]), np.array(al["translation_m"]))
    else:
        res["skipped"]["calibration"] = f"no {cal.name} in the output" if not cal.is_file() else "no truth"

    mk = next((p for p in (out_dir / "markers.trc", out_dir / "markers.c3d") if p.is_file()), None)
    est_markers = read_markers(mk) if mk is not None else None
    if est_markers is not None and truth_markers is not None:
        seen = None
        if truth_rig is not None:
            seen = seen_counts(truth_rig, truth_markers, truth_motion) >= 2
        res["markers"] = marker_errors(est_markers, truth_markers, seen=seen, match_tol=match_tol)
        res["markers"]["completeness_basis"] = ("seen by >= 2 cameras" if seen is not None
                                                else "all true marker-frames")
        if align is not None:  # the same markers in the true world frame: reconstruction apart from it
            from mocap.markerset import Markers

            s, Q, t = align
            X = s * np.asarray(est_markers.positions) @ Q.T + t
            am = Markers(est_markers.names, X, est_markers.rate, frames=est_markers.frames,
                         times=est_markers.times, filled=est_markers.filled)
            res["markers_aligned"] = marker_errors(am, truth_markers, seen=seen, match_tol=match_tol)
    else:
        res["skipped"]["markers"] = "no markers.trc in the output" if mk is None else "no truth markers"

    mo = out_dir / "motion.bvh"
    if mo.is_file():
        motion = read_bvh(mo, **_bvh_frame(out_dir))
        if truth_motion is not None:
            joints = _marker_joints(truth_motion.skeleton, ms) if ms is not None else None
            res["motion"] = motion_errors(motion, truth_motion, joints=joints)
            if align is not None:
                res["motion_aligned"] = motion_errors(motion, truth_motion, joints=joints, align=align)
        else:
            res["skipped"]["motion"] = "no truth motion"
        observed = est_markers if est_markers is not None else truth_markers
        if ms is not None and observed is not None:
            try:
                res["solve"] = solve_marker_rms(motion, ms, observed)
                res["solve"]["markers_from"] = "output" if est_markers is not None else "truth"
            except (ValueError, MocapError) as e:
                res["skipped"]["solve"] = str(e)
    else:
        res["skipped"]["motion"] = "no motion.bvh in the output"
    res["summary"] = summary(res)
    return res


def summary(res: dict) -> dict:
    """The headline numbers of an evaluation (flat; None where not evaluated)."""
    c, m, mo, s = res.get("calibration"), res.get("markers"), res.get("motion"), res.get("solve")
    ma, moa = res.get("markers_aligned") or {}, res.get("motion_aligned") or {}
    cm = (c or {}).get("max", {})
    return {
        "focal_pct_max": _f(cm.get("focal_pct")),
        "principal_px_max": _f(cm.get("principal_px")),
        "centre_mm_max": _f(cm.get("centre_mm")),
        "angle_deg_max": _f(cm.get("angle_deg")),
        "aligned_centre_mm_max": _f(cm.get("aligned_centre_mm")),
        "aligned_angle_deg_max": _f(cm.get("aligned_angle_deg")),
        "marker_rmse_mm": _f((m or {}).get("rmse_mm")),
        "completeness": _f((m or {}).get("completeness")),
        "label_accuracy": _f((m or {}).get("label_accuracy")),
        "ghost_fraction": _f((m or {}).get("ghost_fraction")),
        "joint_position_mm": _f((mo or {}).get("joint_position_mm")),
        "joint_angle_rmse_deg": _f((mo or {}).get("joint_angle_rmse_deg")),
        "marker_rms_mm": _f((s or {}).get("marker_rms_mm")),
        # the same in the true world frame (after the calibration's best-fit similarity)
        "aligned_marker_rmse_mm": _f(ma.get("rmse_mm")),
        "aligned_completeness": _f(ma.get("completeness")),
        "aligned_label_accuracy": _f(ma.get("label_accuracy")),
        "aligned_ghost_fraction": _f(ma.get("ghost_fraction")),
        "aligned_joint_position_mm": _f(moa.get("joint_position_mm")),
        "aligned_joint_angle_rmse_deg": _f(moa.get("joint_angle_rmse_deg")),
    }


_LABELS = [
    ("focal_pct_max", "focal length error, max over cameras", "%", 4),
    ("principal_px_max", "principal point error, max", "px", 3),
    ("centre_mm_max", "camera centre error, max", "mm", 3),
    ("angle_deg_max", "camera orientation error, max", "deg", 4),
    ("aligned_centre_mm_max", "camera centre error after similarity, max", "mm", 3),
    ("aligned_angle_deg_max", "camera orientation error after similarity, max", "deg", 4),
    ("marker_rmse_mm", "3D marker RMSE", "mm", 3),
    ("completeness", "marker-frames reconstructed", "%", 3),
    ("label_accuracy", "labels correct", "%", 3),
    ("ghost_fraction", "ghost points", "%", 3),
    ("joint_position_mm", "joint position error, mean", "mm", 3),
    ("joint_angle_rmse_deg", "joint angle RMSE", "deg", 3),
    ("marker_rms_mm", "solve marker RMS", "mm", 3),
    ("aligned_marker_rmse_mm", "after similarity: 3D marker RMSE", "mm", 3),
    ("aligned_completeness", "after similarity: marker-frames reconstructed", "%", 3),
    ("aligned_label_accuracy", "after similarity: labels correct", "%", 3),
    ("aligned_ghost_fraction", "after similarity: ghost points", "%", 3),
    ("aligned_joint_position_mm", "after similarity: joint position error, mean", "mm", 3),
    ("aligned_joint_angle_rmse_deg", "after similarity: joint angle RMSE", "deg", 3),
]


def format_evaluation(res: dict) -> str:
    """A plain-text table of the summary (what ``mocap eval`` prints)."""
    s = res.get("summary") or summary(res)
    lines = []
    for key, label, unit, dec in _LABELS:
        v = s.get(key)
        if v is None:
            continue
        if unit == "%" and key != "focal_pct_max":
            v = 100.0 * v
        lines.append(f"  {label:<48} {v:>10.{dec}f} {unit}")
    for section, why in (res.get("skipped") or {}).items():
        lines.append(f"  ({section} not evaluated: {why})")
    return "\n".join(lines)

"""``mocap report``: one self-contained HTML page about a processed session (images embedded as base64).

Sections, each present when its inputs are: the run summary (stage statuses, times, headline numbers) and
the accuracy against the truth (synthetic sessions); the camera layout (top and side views, frustums, the
capture volume); reprojection error per camera (from the calibrate and reconstruct reports); marker
coverage and gaps over time; residuals (solve: observed minus model markers, per frame and per marker);
joint angle curves of the main joints; an animated GIF of the solved skeleton with its markers (front and
side views, drawn with Pillow). matplotlib is imported here only, with the Agg backend.
"""

from __future__ import annotations

import base64
import html
import io
import json
from pathlib import Path

import numpy as np

__all__ = ["write_report", "build_report"]

_MAIN_JOINTS = ("Hips", "Spine", "LeftUpLeg", "LeftLeg", "RightUpLeg", "RightLeg", "LeftArm", "LeftForeArm",
                "RightArm", "RightForeArm")


def _plt():
    import matplotlib

    matplotlib.use("Agg", force=True)
    import matplotlib.pyplot as plt

    return plt


def _png(fig) -> str:
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=90, bbox_inches="tight")
    _plt().close(fig)
    return "data:image/png;base64," + base64.b64encode(buf.getvalue()).decode()


def _img(uri: str, alt: str) -> str:
    return f'<img alt="{html.escape(alt)}" src="{uri}">'


def _frustum_lines(rig, c: int, depth: float) -> np.ndarray:
    """(8, 2, 3) segments of camera c's frustum to ``depth`` metres: centre to the 4 image corners, and the
    far rectangle (world, metres)."""
    w, h = rig.sizes[c]
    Kinv = np.linalg.inv(rig.K[c])
    px = np.array([[0, 0, 1], [w - 1, 0, 1], [w - 1, h - 1, 1], [0, h - 1, 1]], float)
    rays = px @ Kinv.T
    rays = rays / rays[:, 2:3] * depth  # camera frame, z = depth
    R = rig.R[c]
    C = rig.centers[c]
    far = rays @ R + C  # x_world = R^T x_cam + C
    segs = [np.stack([C, far[k]]) for k in range(4)]
    segs += [np.stack([far[k], far[(k + 1) % 4]]) for k in range(4)]
    return np.stack(segs)


def _camera_layout(rig, volume) -> str:
    plt = _plt()
    fig, axes = plt.subplots(1, 2, figsize=(11, 4.8))
    centers = rig.centers
    span = np.ptp(np.concatenate([centers, volume]), axis=0).max() if volume is not None else 5.0
    depth = 0.12 * span
    for ax, (i, j), title in ((axes[0], (0, 1), "top view (x, y)"), (axes[1], (0, 2), "side view (x, z)")):
        if volume is not None:
            lo, hi = volume
            ax.add_patch(plt.Rectangle((lo[i], lo[j]), hi[i] - lo[i], hi[j] - lo[j], fill=True, alpha=0.15,
                                       color="tab:green", label="capture volume"))
        for c in range(rig.n_cameras):
            for seg in _frustum_lines(rig, c, depth):
                ax.plot(seg[:, i], seg[:, j], color="tab:blue", lw=0.8)
            ax.plot(centers[c, i], centers[c, j], "o", color="tab:red", ms=4)
            ax.annotate(rig.names[c], (centers[c, i], centers[c, j]), fontsize=7, xytext=(3, 3),
                        textcoords="offset points")
        ax.set_aspect("equal")
        ax.set_title(title)
        ax.set_xlabel(f"{'xyz'[i]} (m)")
        ax.set_ylabel(f"{'xyz'[j]} (m)")
        ax.grid(alpha=0.3)
    if volume is not None:
        axes[0].legend(loc="upper right", fontsize=8)
    return _png(fig)


def _per_camera(report: dict | None) -> dict[str, float]:
    """{camera: RMS px} from a stage report: a "cameras" list of {name, rms_px ...}, or any dict of
    camera name -> number (or -> {..., rms_px}) under a key that mentions cameras."""
    out: dict[str, float] = {}
    if not isinstance(report, dict):
        return out
    cams = report.get("cameras")
    if isinstance(cams, list):
        for c in cams:
            if isinstance(c, dict) and "name" in c:
                v = next((c[k] for k in ("rms_px", "residual_px", "reprojection_px", "error_px")
                          if isinstance(c.get(k), int | float)), None)
                if v is not None:
                    out[str(c["name"])] = float(v)
    for k, v in report.items():
        if "camera" in k and isinstance(v, dict):
            for name, x in v.items():
                if isinstance(x, int | float) and not isinstance(x, bool):
                    out[str(name)] = float(x)
                elif isinstance(x, dict):
                    y = next((x[q] for q in x if "rms" in q and isinstance(x[q], int | float)), None)
                    if y is not None:
                        out[str(name)] = float(y)
    return out


def _reprojection(cal: dict, rec: dict) -> str | None:
    a, b = _per_camera(cal), _per_camera(rec)
    if not a and not b:
        return None
    plt = _plt()
    names = list(dict.fromkeys(list(a) + list(b)))
    x = np.arange(len(names))
    fig, ax = plt.subplots(figsize=(max(5, 0.6 * len(names) + 2), 3.2))
    wdt = 0.4 if a and b else 0.7
    if a:
        ax.bar(x - (wdt / 2 if b else 0), [a.get(n, np.nan) for n in names], wdt, label="calibration")
    if b:
        ax.bar(x + (wdt / 2 if a else 0), [b.get(n, np.nan) for n in names], wdt, label="reconstruction")
    ax.set_xticks(x, names, rotation=45, fontsize=8)
    ax.set_ylabel("RMS reprojection error (px)")
    ax.legend(fontsize=8)
    ax.grid(axis="y", alpha=0.3)
    return _png(fig)


def _coverage(markers) -> str:
    plt = _plt()
    vis = markers.visible()
    state = np.where(vis, 2, 0).astype(float)
    if markers.filled is not None:
        state[np.asarray(markers.filled) & vis] = 1
    fig, (ax0, ax1) = plt.subplots(2, 1, figsize=(11, 2.2 + 0.12 * markers.n_markers), sharex=True,
                                   gridspec_kw={"height_ratios": [1, 4]})
    t = np.asarray(markers.times)
    ax0.plot(t, vis.sum(1), lw=1)
    ax0.set_ylabel("markers")
    ax0.set_ylim(0, markers.n_markers + 1)
    ax0.grid(alpha=0.3)
    from matplotlib.colors import ListedColormap

    ax1.imshow(state.T, aspect="auto", interpolation="nearest", cmap=ListedColormap(["#d62728", "#ff7f0e",
                                                                                      "#2ca02c"]),
               vmin=0, vmax=2,
               extent=(t[0], t[-1] if len(t) > 1 else t[0] + 1, markers.n_markers - 0.5, -0.5))
    ax1.set_yticks(np.arange(markers.n_markers), markers.names, fontsize=6)
    ax1.set_xlabel("time (s)")
    ax1.set_title("green: measured, orange: filled, red: missing", fontsize=9)
    return _png(fig)


def _gap_table(markers) -> str:
    vis = markers.visible()
    rows = []
    for m, name in enumerate(markers.names):
        v = vis[:, m].astype(np.int8)
        d = np.diff(np.concatenate([[1], v, [1]]))
        starts, ends = np.flatnonzero(d == -1), np.flatnonzero(d == 1)
        lengths = ends - starts
        if lengths.size:
            rows.append((name, int(lengths.size), int(lengths.sum()), int(lengths.max())))
    if not rows:
        return "<p>No gaps: every marker is present in every frame.</p>"
    rows.sort(key=lambda r: -r[2])
    body = "".join(f"<tr><td>{html.escape(n)}</td><td>{g}</td><td>{f}</td><td>{mx}</td></tr>"
                   for n, g, f, mx in rows[:15])
    return ("<table><tr><th>marker</th><th>gaps</th><th>missing frames</th><th>longest gap</th></tr>"
            f"{body}</table>")


def _residuals(motion, markerset, markers) -> str | None:
    from mocap.pipeline.evaluate import model_markers

    model = model_markers(motion, markerset)
    names = [n for n in markerset.names if n in set(markers.names)]
    if not names:
        return None
    im = [markerset.names.index(n) for n in names]
    io_ = [markers.names.index(n) for n in names]
    n = min(model.shape[0], markers.n_frames)
    d = np.linalg.norm(model[:n, im] - np.asarray(markers.positions)[:n, io_], axis=-1) * 1000.0
    plt = _plt()
    fig, (ax0, ax1) = plt.subplots(1, 2, figsize=(11, 3.4), gridspec_kw={"width_ratios": [3, 2]})
    t = np.arange(n) / markers.rate
    import warnings

    with np.errstate(invalid="ignore"), warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # a marker never seen: an empty mean, NaN
        ax0.plot(t, np.sqrt(np.nanmean(d * d, axis=1)), lw=1, label="RMS")
        ax0.plot(t, np.nanmax(d, axis=1), lw=0.8, alpha=0.7, label="max")
        per = np.sqrt(np.nanmean(d * d, axis=0))
    ax0.set_xlabel("time (s)")
    ax0.set_ylabel("marker residual (mm)")
    ax0.legend(fontsize=8)
    ax0.grid(alpha=0.3)
    order = np.argsort(-np.nan_to_num(per))[:20]
    ax1.barh(np.arange(order.size), per[order])
    ax1.set_yticks(np.arange(order.size), [names[k] for k in order], fontsize=7)
    ax1.invert_yaxis()
    ax1.set_xlabel("RMS per marker (mm), largest 20")
    ax1.grid(axis="x", alpha=0.3)
    return _png(fig)


def _joint_angles(motion) -> str | None:
    from mocap.motion import change_up
    from mocap.rotations import quat_to_euler_continuous

    motion = change_up(motion, "y")  # the BVH file's axes: the angles are its channel values
    sk = motion.skeleton
    joints = [j for j in _MAIN_JOINTS if j in sk.names]
    if not joints:  # another skeleton: the first joints with children
        joints = [sk.names[j] for j in range(sk.n_joints) if len(sk.children(j))][:8]
    plt = _plt()
    cols = 2
    rows = (len(joints) + 1) // 2
    fig, axes = plt.subplots(rows, cols, figsize=(11, 2.0 * rows), sharex=True, squeeze=False)
    t = np.arange(motion.n_frames) * motion.frame_time
    for k, name in enumerate(joints):
        ax = axes[k // cols][k % cols]
        j = sk.index(name)
        order = sk.rotation_order(j)
        order = order if len(order) == 3 else "ZXY"
        ang = quat_to_euler_continuous(motion.rotations[:, j], order, degrees=True)
        for a in range(3):
            ax.plot(t, ang[:, a], lw=1, label=f"{order[a]}")
        ax.set_title(name, fontsize=9)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7, loc="upper right")
        ax.set_ylabel("deg")
    for k in range(len(joints), rows * cols):
        axes[k // cols][k % cols].axis("off")
    for ax in axes[-1]:
        ax.set_xlabel("time (s)")
    return _png(fig)


def animation_gif(motion, markers=None, *, max_frames: int = 90, size: int = 320, fps: float = 15.0) -> bytes:
    """An animated GIF of the skeleton (bones as lines) and markers (dots): front (x, z) and side (y, z)
    views side by side, every k-th frame so that at most ``max_frames`` are drawn."""
    from PIL import Image, ImageDraw

    wp = motion.world_positions() * {"m": 1.0, "cm": 0.01, "mm": 0.001}.get(motion.skeleton.units, 1.0)
    parents = motion.skeleton.parents
    step = max(1, int(np.ceil(motion.n_frames / max_frames)))
    frames = np.arange(0, motion.n_frames, step)
    mk = None
    if markers is not None:
        n = min(markers.n_frames, motion.n_frames)
        mk = np.asarray(markers.positions)[:n]
    pts = wp.reshape(-1, 3)
    if mk is not None:
        pts = np.concatenate([pts, mk.reshape(-1, 3)])
    pts = pts[np.isfinite(pts).all(1)]
    lo, hi = pts.min(0), pts.max(0)
    scale = (size - 20) / max(float(np.max(hi - lo)), 1e-6)
    images = []
    for f in frames:
        img = Image.new("RGB", (2 * size, size), (250, 250, 250))
        d = ImageDraw.Draw(img)
        for view, (a, b) in enumerate(((0, 2), (1, 2))):
            ox = view * size

            def xy(p, a=a, b=b, ox=ox):
                return (ox + 10 + (p[a] - lo[a]) * scale, size - 10 - (p[b] - lo[b]) * scale)

            d.line([xy([lo[0], lo[1], 0.0]), xy([hi[0], hi[1], 0.0])], fill=(200, 200, 200))
            for j, p in enumerate(parents):
                if p >= 0:
                    d.line([xy(wp[f, p]), xy(wp[f, j])], fill=(31, 119, 180), width=3)
            if mk is not None and f < mk.shape[0]:
                for m in mk[f][np.isfinite(mk[f]).all(1)]:
                    x, y = xy(m)
                    d.ellipse([x - 2, y - 2, x + 2, y + 2], fill=(214, 39, 40))
            d.text((ox + 6, 4), ("front (x, z)", "side (y, z)")[view], fill=(60, 60, 60))
        d.text((2 * size - 70, 4), f"{f * motion.frame_time:6.2f} s", fill=(60, 60, 60))
        images.append(img.convert("P", palette=Image.Palette.ADAPTIVE, colors=32))
    buf = io.BytesIO()
    images[0].save(buf, format="GIF", save_all=True, append_images=images[1:], duration=int(1000 / fps),
                   loop=0, optimize=False)
    return buf.getvalue()


_CSS = """body{font-family:system-ui,sans-serif;margin:2em;max-width:1150px;color:#222}
h1{font-size:1.5em}h2{font-size:1.2em;border-bottom:1px solid #ccc;padding-bottom:.2em;margin-top:1.6em}
table{border-collapse:collapse;font-size:.9em}td,th{border:1px solid #ddd;padding:.25em .6em;text-align:left}
th{background:#f4f4f4}img{max-width:100%}.note{color:#666;font-size:.9em}"""


def _table(rows) -> str:
    return "<table>" + "".join("<tr>" + "".join(f"<td>{html.escape(str(c))}</td>" for c in r) + "</tr>"
                               for r in rows) + "</table>"


def build_report(session_dir, *, animation: bool = True) -> str:
    """The report of ``session_dir`` (after ``mocap run``) as an HTML string."""
    from mocap.errors import MocapError
    from mocap.io.bvh import read_bvh
    from mocap.io.calibration_toml import read_calibration
    from mocap.io.markerset_toml import read_markerset
    from mocap.pipeline.session import load_session

    s = load_session(session_dir)
    out = s.root / "output"
    if not out.is_dir():
        raise MocapError(f"{s.root}: no output folder; run 'mocap run {s.root}' first")
    reports = {}
    for p in sorted((out / "reports").glob("*.json")) if (out / "reports").is_dir() else []:
        try:
            reports[p.stem] = json.loads(p.read_text(encoding="utf-8"))
        except ValueError:
            pass
    parts = [f"<h1>mocap report: {html.escape(s.root.name)}</h1>",
             f'<p class="note">{html.escape(str(s.root.resolve()))}</p>']

    # run summary
    rows = [("stage", "seconds", "headline")]
    for name in ("calibrate", "reconstruct", "solve", "edit", "export"):
        r = reports.get(name)
        if r:
            head = ", ".join(f"{k} {v:.4g}" if isinstance(v, float) else f"{k} {v}"
                             for k, v in list((r.get("report") or {}).items())[:12]
                             if isinstance(v, int | float | str) and not isinstance(v, bool))
            rows.append((name, f"{r.get('seconds', 0):.2f}", head))
    parts.append("<h2>Stages</h2>" + (_table(rows) if len(rows) > 1 else "<p>No stage has run yet.</p>"))

    if s.table("truth"):
        try:
            from mocap.pipeline.evaluate import evaluate, format_evaluation

            ev = evaluate(out, s.root)
            parts.append("<h2>Accuracy against the ground truth</h2><pre>"
                         + html.escape(format_evaluation(ev)) + "</pre>")
        except (MocapError, ValueError) as e:
            parts.append("<h2>Accuracy against the ground truth</h2><p>not evaluated: "
                         f"{html.escape(str(e))}</p>")

    markers = motion = None
    if (out / "markers.trc").is_file():
        from mocap.io.trc import read_trc

        markers = read_trc(out / "markers.trc")
    if (out / "motion.bvh").is_file():
        from mocap.pipeline.evaluate import _bvh_frame

        motion = read_bvh(out / "motion.bvh", **_bvh_frame(out))

    if (out / "calibration.toml").is_file():
        rig, _ = read_calibration(out / "calibration.toml")
        vol = None
        if markers is not None and np.isfinite(markers.positions).any():
            p = np.asarray(markers.positions).reshape(-1, 3)
            p = p[np.isfinite(p).all(1)]
            vol = np.stack([p.min(0), p.max(0)])
        parts.append("<h2>Camera layout</h2>" + _img(_camera_layout(rig, vol), "camera layout"))
        rep = _reprojection((reports.get("calibrate") or {}).get("report"),
                            (reports.get("reconstruct") or {}).get("report"))
        parts.append("<h2>Reprojection error per camera</h2>"
                     + (_img(rep, "reprojection error") if rep
                        else "<p>No per-camera errors in the reports.</p>"))
    if markers is not None:
        parts.append("<h2>Marker coverage and gaps</h2>" + _img(_coverage(markers), "marker coverage")
                     + _gap_table(markers))
    if motion is not None:
        ms_path = out / "markerset.toml"
        if ms_path.is_file() and markers is not None:
            try:
                res = _residuals(motion, read_markerset(ms_path), markers)
                if res:
                    parts.append("<h2>Solve residuals</h2>" + _img(res, "residuals"))
            except (MocapError, ValueError) as e:
                parts.append(f"<h2>Solve residuals</h2><p>not available: {html.escape(str(e))}</p>")
        ja = _joint_angles(motion)
        if ja:
            parts.append("<h2>Joint angles</h2><p class=\"note\">each joint's local rotation as the BVH "
                         "file's channels: Euler angles in its channel order, Y-up axes (degrees)</p>"
                         + _img(ja, "joint angles"))
        if animation:
            gif = animation_gif(motion, markers)
            uri = "data:image/gif;base64," + base64.b64encode(gif).decode()
            parts.append("<h2>Animation</h2>" + _img(uri, "animation of the solved skeleton"))
    return (f"<!DOCTYPE html><html><head><meta charset=\"utf-8\"><title>mocap report: "
            f"{html.escape(s.root.name)}</title><style>{_CSS}</style></head><body>"
            + "\n".join(parts) + "</body></html>\n")


def write_report(session_dir, path=None, *, animation: bool = True, overwrite: bool = True) -> Path:
    """Write the report (default ``SESSION/output/report.html``) atomically; returns its path."""
    from mocap.io.atomic import check_output_path, write_bytes_atomic

    session_dir = Path(session_dir)
    path = Path(path) if path else session_dir / "output" / "report.html"
    check_output_path(path, overwrite=overwrite)
    return write_bytes_atomic(path, build_report(session_dir, animation=animation).encode("utf-8"),
                              overwrite=overwrite)

"""A whole synthetic session on disk (``mocap synth``): the layout every later stage reads.

    SESSION/
      session.toml                 # fps, units, up, board spec, wand spacing, what is where
      calibration/images/CAM/*.png # the board waved through the volume and close to each camera
      calibration/floor/CAM/*.png  # the floor board at several places (floor.png's corner 0: the origin)
      calibration/wand.csv         # 2D wand detections: frame,camera,x,y[,marker]
      capture/detections.csv       # 2D marker centroids: frame,camera,x,y[,label]
      capture/images/CAM/*.png     # with images=True: infrared-style frames of the first frames
      truth/calibration.toml  truth/markers.trc  truth/motion.bvh  truth/skeleton.bvh  truth/markerset.toml

The session is built in a temporary folder beside SESSION and renamed into place at the end, so a failure
leaves no half-written session (and an existing one untouched unless ``force``).
"""

from __future__ import annotations

import os
import shutil
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from mocap.errors import MocapError, UsageError

__all__ = ["SynthOptions", "make_session", "DEFAULT_BOARD", "DEFAULT_FLOOR_BOARD"]

DEFAULT_BOARD = "charuco:7x5:0.16:0.12:DICT_4X4_50"
# the floor board, seen at 70-80 degrees from its normal from 6-9 m: a floor mat of 2.4 x 1.68 m (54 inner
# corners; squares of 0.24 m stay detectable that steeply), larger than a board one waves about
DEFAULT_FLOOR_BOARD = "charuco:10x7:0.24:0.18:DICT_4X4_50"


@dataclass(frozen=True)
class SynthOptions:
    """Every choice of a synthetic session (the command line's options)."""

    motion: str = "walk"  # a preset name, or the path of a BVH file
    markerset: str | None = None  # marker set TOML for a BVH motion (default: placed automatically)
    bvh_units: str = "cm"
    cameras: int = 8
    resolution: tuple[int, int] = (2048, 1088)
    duration: float | None = None  # seconds (default: the preset's, or the whole file)
    fps: float | None = None  # default 120 for presets, the file's rate for a BVH
    noise_px: float = 0.2
    ghost_rate: float = 0.05
    dropout: float = 0.01
    labelled: bool = False
    images: bool = False
    image_frames: int = 24
    board: str = DEFAULT_BOARD
    calib_poses: int = 100  # board poses: a fifth waved through the volume, the rest close to each camera
    wand_duration: float = 20.0
    floor_board: str | None = DEFAULT_FLOOR_BOARD  # None: the calibration board lies on the floor
    floor_positions: int = 3  # floor placements: the first at the origin, the others across the floor
    calibration: bool = True  # False: no board images, floor or wand (a capture-only session)
    seed: int = 0
    extra: dict = field(default_factory=dict)

    def validate(self) -> None:
        if not 1 <= self.cameras <= 32:
            raise UsageError(f"--cameras must be between 1 and 32, not {self.cameras}")
        w, h = self.resolution
        if not (16 <= w <= 16384 and 16 <= h <= 16384):
            raise UsageError(f"--resolution must be WxH with sides between 16 and 16384 px, not {w}x{h}")
        if self.duration is not None and not self.duration > 0:
            raise UsageError(f"--duration must be a positive number of seconds, not {self.duration}")
        if self.fps is not None and not 1 <= self.fps <= 2000:
            raise UsageError(f"--fps must be between 1 and 2000, not {self.fps}")
        if not 0 <= self.noise_px <= 10:
            raise UsageError(f"--noise-px must be between 0 and 10 pixels, not {self.noise_px}")
        if not 0 <= self.ghost_rate <= 100:
            raise UsageError(f"--ghost-rate must be between 0 and 100 per camera per frame, "
                             f"not {self.ghost_rate}")
        if not 0 <= self.dropout < 1:
            raise UsageError(f"--dropout must be a probability in [0, 1), not {self.dropout}")
        if not 1 <= self.calib_poses <= 1000:
            raise UsageError(f"--calib-poses must be between 1 and 1000, not {self.calib_poses}")
        if not 1 <= self.wand_duration <= 600:
            raise UsageError(f"--wand-duration must be between 1 and 600 s, not {self.wand_duration}")
        if not 1 <= self.floor_positions <= 50:
            raise UsageError(f"floor_positions must be between 1 and 50, not {self.floor_positions}")
        if self.image_frames < 1:
            raise UsageError(f"--image-frames must be at least 1, not {self.image_frames}")


def _load_motion(opt: SynthOptions):
    """(motion, markerset, source) in the library frame (metres, Z-up)."""
    from mocap.synth import motions, subject

    presets = ("walk", "jumping-jacks", "rom")
    if opt.motion in presets:
        motion = motions.make_motion(opt.motion, duration=opt.duration, fps=opt.fps or 120.0)
        markerset = subject.load_markerset()
        if opt.markerset:
            from mocap.io.markerset_toml import read_markerset

            markerset = read_markerset(opt.markerset)
        return motion, markerset, f"preset {opt.motion}"
    path = Path(opt.motion)
    if not path.suffix.lower() == ".bvh":
        raise UsageError(f"--motion must be one of {', '.join(presets)} or a .bvh file, not {opt.motion!r}")
    from mocap.io.bvh import read_bvh

    motion = read_bvh(path, units=opt.bvh_units)
    if opt.fps is not None and abs(motion.fps - opt.fps) > 1e-9 * opt.fps:
        from mocap.edit import resample

        motion = resample(motion, opt.fps)
    if opt.duration is not None:
        n = min(motion.n_frames, int(round(opt.duration * motion.fps)) + 1)
        motion = motion.replace(rotations=motion.rotations[:n], positions=motion.positions[:n])
    if opt.markerset:
        from mocap.io.markerset_toml import read_markerset

        markerset = read_markerset(opt.markerset)
    else:
        from mocap.synth.markers import place_markers

        markerset = place_markers(motion.skeleton, seed=opt.seed)
    return motion, markerset, f"file {path.name}"


def _rest_motion(motion):
    """One frame of the skeleton at rest (zero rotations, positions at the offsets)."""
    from mocap.motion import Motion
    from mocap.rotations import quat_identity

    sk = motion.skeleton
    rot = quat_identity((1, sk.n_joints))
    pos = sk.offsets[sk.position_joints][None]
    return Motion(sk, rot, pos, motion.frame_time)


def _toml_value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int | np.integer):
        return str(int(v))
    if isinstance(v, float | np.floating):
        return repr(float(v))
    if isinstance(v, str):
        return '"' + v.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(v, list | tuple):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    raise TypeError(f"cannot write {type(v).__name__} to TOML")


def format_session_toml(tables: dict[str, dict]) -> str:
    lines = ["# mocap session: paths are relative to this file's folder; lengths in metres, Z up."]
    for name, table in tables.items():
        if table is None:
            continue
        lines.append("")
        lines.append(f"[{name}]")
        for k, v in table.items():
            if v is not None:
                lines.append(f"{k} = {_toml_value(v)}")
    return "\n".join(lines) + "\n"


def make_session(out: str | os.PathLike, opt: SynthOptions, *, force: bool = False, progress=None) -> dict:
    """Build the session folder ``out``; returns a summary dict (counts, seconds per stage).

    progress(stage: str, done: int, total: int) is called as the work advances."""
    opt.validate()
    out = Path(out)
    if out.exists() and not force:
        raise MocapError(f"{out}: already exists (use --force to replace it)")
    if not out.parent.exists():
        raise MocapError(f"{out}: folder {out.parent} does not exist")
    from mocap.calibrate.boards import parse_board

    try:
        board = parse_board(opt.board)
    except ValueError as e:
        raise UsageError(f"--board: {e}") from None
    try:
        floor_board = parse_board(opt.floor_board) if opt.floor_board is not None else board
    except ValueError as e:
        raise UsageError(f"floor_board: {e}") from None

    tmp = Path(tempfile.mkdtemp(prefix=f".{out.name}.", suffix=".partial", dir=out.parent))
    try:
        summary = _build(tmp, out.name, opt, board, floor_board, progress or (lambda *a: None))
        _move_into_place(tmp, out)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return summary


def _move_into_place(tmp: Path, out: Path) -> None:
    if out.exists():
        old = out.with_name(f".{out.name}.old-{os.getpid()}")
        os.replace(out, old)
        os.replace(tmp, out)
        shutil.rmtree(old, ignore_errors=True)
    else:
        os.replace(tmp, out)
    os.chmod(out, 0o777 & ~_umask())


def _umask() -> int:
    m = os.umask(0)
    os.umask(m)
    return m


def _build(root: Path, name: str, opt: SynthOptions, board, floor_board, progress) -> dict:
    from mocap import __version__
    from mocap.io.bvh import write_bvh
    from mocap.io.calibration_toml import write_calibration
    from mocap.io.detections import write_detections
    from mocap.io.markerset_toml import write_markerset
    from mocap.io.trc import write_trc
    from mocap.kinematics import end_site_positions
    from mocap.markerset import Markers
    from mocap.synth.calibration_data import DEFAULT_WAND_SPACING
    from mocap.synth.capture import body_capsules, simulate_capture
    from mocap.synth.markers import marker_positions
    from mocap.synth.rig import make_rig

    timings: dict[str, float] = {}
    t0 = time.perf_counter()
    progress("motion", 0, 1)
    motion, markerset, source = _load_motion(opt)
    try:
        markerset.check(motion.skeleton)
    except (KeyError, ValueError) as e:
        raise MocapError(f"marker set does not fit the skeleton: {e}") from None
    markers = marker_positions(motion, markerset)  # (F, M, 3) metres
    wq, wp = motion.forward_kinematics()
    ends = end_site_positions(motion.skeleton, wq, wp)
    pts = np.concatenate([markers.reshape(-1, 3), wp.reshape(-1, 3)])
    vmin, vmax = np.nanmin(pts, axis=0), np.nanmax(pts, axis=0)
    vmin[2] = min(vmin[2], 0.0)  # the floor is part of the volume
    timings["motion"] = time.perf_counter() - t0

    t = time.perf_counter()
    rig = make_rig(vmin, vmax, n_cameras=opt.cameras, resolution=opt.resolution, seed=opt.seed)
    capsules = body_capsules(motion.skeleton, wp, ends)
    progress("capture", 0, 1)
    det, info = simulate_capture(rig, markers, capsules, noise_px=opt.noise_px, dropout=opt.dropout,
                                 ghost_rate=opt.ghost_rate, labelled=opt.labelled, seed=opt.seed,
                                 marker_names=markerset.names)
    timings["capture"] = time.perf_counter() - t

    t = time.perf_counter()
    for d in ("calibration/images", "calibration/floor", "capture", "truth") if opt.calibration else \
            ("capture", "truth"):
        (root / d).mkdir(parents=True, exist_ok=True)
    write_detections(root / "capture" / "detections.csv", det)
    write_calibration(root / "truth" / "calibration.toml", rig,
                      {"units": "m", "up": "z", "error": 0.0, "source": "mocap synth (ground truth)"})
    write_trc(root / "truth" / "markers.trc", Markers(markerset.names, markers, motion.fps))
    write_bvh(motion, root / "truth" / "motion.bvh")
    write_bvh(_rest_motion(motion), root / "truth" / "skeleton.bvh")
    write_markerset(markerset, root / "truth" / "markerset.toml")
    timings["truth files"] = time.perf_counter() - t

    images, floor, wand = [], [], None
    if opt.calibration:
        images, floor, wand = _calibration_data(root, opt, board, floor_board, rig, vmin, vmax, motion.fps,
                                                timings, progress)

    ir_written = 0
    if opt.images:
        from mocap.synth.ir_images import write_ir_frames

        t = time.perf_counter()
        k = min(opt.image_frames, motion.n_frames)
        progress("capture images", 0, k)
        ir_written = len(write_ir_frames(root / "capture" / "images", rig, markers[:k],
                                         info["visible_mask"][:k], seed=opt.seed))
        timings["capture images"] = time.perf_counter() - t

    session = {
        "session": {"name": name, "created_by": f"mocap synth {__version__}", "seed": opt.seed,
                    "fps": float(motion.fps), "frames": motion.n_frames, "units": "m", "up": "z",
                    "motion": source, "cameras": list(rig.names), "resolution": list(opt.resolution)},
        "calibration": None if not opt.calibration else {
                        "board": board.spec, "images": "calibration/images", "floor": "calibration/floor",
                        "floor_board": floor_board.spec if floor_board.spec != board.spec else None,
                        "wand": "calibration/wand.csv",
                        "wand_spacing": [float(x) for x in DEFAULT_WAND_SPACING],
                        "wand_fps": float(motion.fps)},
        "capture": {"detections": "capture/detections.csv", "labelled": opt.labelled,
                    "noise_px": opt.noise_px, "ghost_rate": opt.ghost_rate, "dropout": opt.dropout,
                    "images": "capture/images" if opt.images else None},
        "truth": {"calibration": "truth/calibration.toml", "markers": "truth/markers.trc",
                  "motion": "truth/motion.bvh", "skeleton": "truth/skeleton.bvh",
                  "markerset": "truth/markerset.toml", "bvh_units": "cm", "bvh_up": "y"},
    }
    from mocap.io.atomic import write_bytes_atomic

    write_bytes_atomic(root / "session.toml", format_session_toml(session).encode())
    counts = {k: int(v) for k, v in info.items() if isinstance(v, int | np.integer)}
    return {"frames": motion.n_frames, "fps": motion.fps, "markers": len(markerset.names),
            "cameras": rig.n_cameras, "detections": int(det.frame.size), "capture": counts,
            "board_images": len(images), "floor_images": len(floor),
            "wand_detections": len(wand) if wand is not None else 0,
            "ir_images": ir_written, "seconds": timings}

def _calibration_data(root, opt, board, floor_board, rig, vmin, vmax, fps, timings, progress):
    """Board images (waved through the volume, then close to each camera), the floor board (at the origin,
    then at ``floor_positions - 1`` more places across the floor) and the wand wave through the space the
    cameras look into."""
    from mocap.io.wand_csv import write_wand_csv
    from mocap.synth.calibration_data import (
        DEFAULT_WAND_SPACING,
        RenderJob,
        calibration_board_poses,
        floor_poses,
        render_calibration_sets,
        wand_detections,
        wand_volume,
        wand_wave,
    )

    t = time.perf_counter()
    poses, _ = calibration_board_poses(vmin, vmax, rig, board, n_poses=opt.calib_poses, seed=opt.seed,
                                       max_tilt_deg=60.0)
    fposes, fnames = floor_poses(floor_board, vmin, vmax, opt.floor_positions, seed=opt.seed)
    # one pass over the cameras for both sets: each camera's ray map is built once
    images, floor = render_calibration_sets(
        rig, [RenderJob(board, poses, root / "calibration" / "images", opt.seed),
              RenderJob(floor_board, fposes, root / "calibration" / "floor", opt.seed + 1, fnames, 0.1)],
        progress=lambda done, total: progress("board images", done, total))
    timings["board images"] = time.perf_counter() - t

    t = time.perf_counter()
    progress("wand", 0, 1)
    wlo, whi = wand_volume(rig, vmin, vmax)
    wand_world = wand_wave(wlo, whi, duration_s=opt.wand_duration, fps=fps,
                           spacing=DEFAULT_WAND_SPACING, seed=opt.seed)
    wand = wand_detections(rig, wand_world, noise_px=opt.noise_px, seed=opt.seed)
    write_wand_csv(root / "calibration" / "wand.csv", wand, rig.names)
    timings["wand"] = time.perf_counter() - t

    return images, floor, wand

"""``mocap synth``: make a synthetic multi-camera session with exact ground truth."""

from __future__ import annotations

import sys

from mocap.errors import UsageError


def register(sub) -> None:
    p = sub.add_parser(
        "synth", help="make a synthetic multi-camera capture session with ground truth",
        description="Make a synthetic session: a subject performing a motion, filmed by a camera rig "
                    "(2D marker detections with occlusion, merging, dropouts, noise and ghosts), "
                    "calibration board images, a floor board and a wand wave, plus the ground truth "
                    "(calibration, 3D markers, motion). Deterministic for a given --seed.")
    p.add_argument("session", help="folder to create (session.toml and the layout in docs/formats.md)")
    p.add_argument("--motion", default="walk",
                   help="preset walk, jumping-jacks or rom, or a BVH file (default walk)")
    p.add_argument("--markerset", help="marker set TOML (default: the built-in Plug-in Gait set for presets, "
                                       "placed automatically for a BVH)")
    p.add_argument("--bvh-units", default="cm", choices=("m", "dm", "cm", "mm", "in", "ft"),
                   help="length unit of a --motion BVH file (default cm)")
    p.add_argument("--cameras", type=int, default=8, help="number of cameras, 1 to 32 (default 8)")
    p.add_argument("--resolution", default="2048x1088", help="image size WxH in pixels (default 2048x1088)")
    p.add_argument("--duration", type=float, help="seconds of motion (default: the preset's, or the file)")
    p.add_argument("--fps", type=float, help="frame rate (default 120 for presets, the file's for a BVH)")
    p.add_argument("--noise-px", type=float, default=0.2, help="centroid noise, pixels (default 0.2)")
    p.add_argument("--ghost-rate", type=float, default=0.05,
                   help="stray reflections per camera per frame (default 0.05)")
    p.add_argument("--dropout", type=float, default=0.01, help="probability a blob is lost (default 0.01)")
    p.add_argument("--labelled", action="store_true", help="add the true marker labels to the detections")
    p.add_argument("--images", action="store_true",
                   help="also render infrared-style frames of the first --image-frames frames")
    p.add_argument("--image-frames", type=int, default=24, help="frames rendered with --images (default 24)")
    p.add_argument("--board", default=None,
                   help="calibration board spec (default charuco:7x5:0.16:0.12:DICT_4X4_50)")
    p.add_argument("--calib-poses", type=int, default=100,
                   help="board poses: a fifth waved through the volume, the rest close to each camera (100)")
    p.add_argument("--floor-board", metavar="SPEC", default=None,
                   help="the board laid on the floor for the world frame (default "
                        "charuco:10x7:0.24:0.18:DICT_4X4_50, a 2.4 x 1.68 m mat; 'same': the --board board)")
    p.add_argument("--floor-positions", type=int, default=3,
                   help="places the floor board is laid at, the first at the origin (default 3)")
    p.add_argument("--wand-duration", type=float, default=20.0, help="seconds of wand wave (default 20)")
    p.add_argument("--no-calibration", action="store_true",
                   help="no board images, floor board or wand wave (a capture-only session)")
    p.add_argument("--seed", type=int, default=0, help="random seed (default 0)")
    p.add_argument("--force", action="store_true", help="replace SESSION if it exists")
    p.add_argument("--quiet", action="store_true", help="no progress on stderr")
    p.set_defaults(run=run_synth)


def _resolution(text: str) -> tuple[int, int]:
    try:
        w, h = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise UsageError(f"--resolution must look like 2048x1088, not {text!r}") from None
    return w, h


class _Progress:
    """One status line on stderr, rewritten in place when it is a terminal."""

    def __init__(self, quiet: bool):
        self.quiet = quiet
        self.tty = sys.stderr.isatty()
        self.last = None

    def __call__(self, stage: str, done: int, total: int) -> None:
        if self.quiet:
            return
        if self.tty:
            pct = f" {done}/{total}" if total > 1 else ""
            sys.stderr.write(f"\r{stage}{pct}\x1b[K")
            sys.stderr.flush()
        elif stage != self.last:
            print(f"{stage} ...", file=sys.stderr)
        self.last = stage

    def close(self) -> None:
        if self.tty and not self.quiet and self.last is not None:
            sys.stderr.write("\r\x1b[K")


def run_synth(args) -> int:
    from mocap.synth.session import DEFAULT_BOARD, DEFAULT_FLOOR_BOARD, SynthOptions, make_session

    opt = SynthOptions(motion=args.motion, markerset=args.markerset, bvh_units=args.bvh_units,
                       cameras=args.cameras, resolution=_resolution(args.resolution), duration=args.duration,
                       fps=args.fps, noise_px=args.noise_px, ghost_rate=args.ghost_rate, dropout=args.dropout,
                       labelled=args.labelled, images=args.images, image_frames=args.image_frames,
                       board=args.board or DEFAULT_BOARD, calib_poses=args.calib_poses,
                       floor_board=(DEFAULT_FLOOR_BOARD if args.floor_board is None else
                                    None if args.floor_board == "same" else args.floor_board),
                       floor_positions=args.floor_positions,
                       wand_duration=args.wand_duration, calibration=not args.no_calibration,
                       seed=args.seed)
    progress = _Progress(args.quiet)
    try:
        s = make_session(args.session, opt, force=args.force, progress=progress)
    finally:
        progress.close()
    if not args.quiet:
        c = s["capture"]
        print(f"wrote {args.session}: {s['frames']} frames at {s['fps']:g} fps, {s['markers']} markers, "
              f"{s['cameras']} cameras, {s['detections']} detections ({c.get('occluded', 0)} occluded, "
              f"{c.get('merged', 0)} merged, {c.get('ghosts', 0)} ghosts), {s['board_images']} board images, "
              f"{s['floor_images']} floor images", file=sys.stderr)
        times = ", ".join(f"{k} {v:.1f} s" for k, v in s["seconds"].items())
        print(f"time: {times}", file=sys.stderr)
    return 0

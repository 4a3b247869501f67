"""Board detection in calibration images: one folder of PNG/JPEG images, or one video file, per camera.

Views are named by the image's file stem (``0007.png`` -> ``"0007"``) or, for a video, by the frame number
(``frame_000120``); the same name in two cameras is the same board pose seen at the same time. Detection
runs in parallel processes (one task per image, or per video), with a tqdm progress bar on stderr.

Corners are raw (distorted) pixels, OpenCV's convention (origin at the centre of the top-left pixel), ids
as `BoardSpec.object_points` orders them.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from mocap.calibrate.boards import BoardSpec
from mocap.errors import MocapError

__all__ = ["View", "CameraViews", "find_inputs", "detect_board", "detect_all", "IMAGE_EXTS", "VIDEO_EXTS"]

IMAGE_EXTS = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff")
VIDEO_EXTS = (".mp4", ".avi", ".mov", ".mkv", ".m4v", ".mpg", ".mpeg", ".wmv")
SKIP_REASONS = ("no_board", "too_few_corners", "blurred", "refinement_failed", "unreadable", "wrong_size")


@dataclass(frozen=True)
class View:
    """One detected board view: ``ids`` (n,) int64 corner ids, ``xy`` (n, 2) float64 raw pixels."""

    name: str
    ids: np.ndarray
    xy: np.ndarray


@dataclass
class CameraViews:
    """Detections of one camera: image ``size`` (width, height) px, usable ``views``, and what was skipped:
    ``skipped[reason]`` lists the view names (reasons in `SKIP_REASONS`)."""

    name: str
    size: tuple[int, int] | None
    views: list[View] = field(default_factory=list)
    images: int = 0
    skipped: dict[str, list[str]] = field(default_factory=dict)
    source: str = ""

    def skip(self, reason: str, name: str) -> None:
        self.skipped.setdefault(reason, []).append(name)


def find_inputs(images_dir) -> dict[str, tuple[str, list[Path]]]:
    """``{camera: ("images", [paths]) | ("video", [path])}``: sub-folders of ``images_dir`` holding images
    (the folder name is the camera name), and video files directly in it (the stem is the camera name).
    Sorted by camera name."""
    root = Path(images_dir)
    if not root.is_dir():
        raise MocapError(f"{root}: calibration image folder not found")
    out: dict[str, tuple[str, list[Path]]] = {}
    for p in sorted(root.iterdir()):
        if p.is_dir():
            files = sorted(f for f in p.iterdir() if f.is_file() and f.suffix.lower() in IMAGE_EXTS)
            if files:
                out[p.name] = ("images", files)
        elif p.is_file() and p.suffix.lower() in VIDEO_EXTS:
            if p.stem in out:
                raise MocapError(f"{p}: camera {p.stem!r} has both an image folder and a video")
            out[p.stem] = ("video", [p])
    if not out:
        raise MocapError(f"{root}: no camera folders with images ({', '.join(IMAGE_EXTS)}) and no videos "
                         f"({', '.join(VIDEO_EXTS)}); expected one folder (or video) per camera")
    return dict(sorted(out.items()))


# ----------------------------------------------------------------------------------------- one image
_DETECTORS: dict = {}


# For strongly foreshortened markers (a board on the floor seen at 70-80 degrees from its normal): markers
# a few px tall pass the size filter, wider adaptive-threshold windows, and 8 px per bit cell when the
# marker is unwarped to read its bits (4 px aliases the thin rows). The bit-error tolerances stay at their
# defaults, so no more false markers are accepted.
GRAZING_PARAMETERS = {"minMarkerPerimeterRate": 0.01, "minMarkerDistanceRate": 0.01,
                      "adaptiveThreshWinSizeMin": 3, "adaptiveThreshWinSizeMax": 53,
                      "adaptiveThreshWinSizeStep": 4, "perspectiveRemovePixelPerCell": 8}


def _charuco_detector(spec: BoardSpec, grazing: bool = False):
    import cv2

    det = _DETECTORS.get((spec, grazing))
    if det is None:
        params = cv2.aruco.DetectorParameters()
        # the default 0.1 px stops the corner refinement early (docs/synth.md, detector notes)
        params.cornerRefinementMinAccuracy = 1e-3
        params.cornerRefinementMaxIterations = 100
        if grazing:
            for k, v in GRAZING_PARAMETERS.items():
                setattr(params, k, v)
        cparams = cv2.aruco.CharucoParameters()
        cparams.tryRefineMarkers = True
        det = cv2.aruco.CharucoDetector(spec.cv_board(), cparams, params)
        _DETECTORS[(spec, grazing)] = det
    return det


def detect_board(image: np.ndarray, spec: BoardSpec, *, min_corners: int = 6, max_blur: float = 0.25,
                 grazing: bool = False):
    """Find the board's inner corners in a grey uint8 image: ``(ids, xy, status)``, status "ok" or a
    reason of `SKIP_REASONS` (ids and xy None then). Checkerboards: ``findChessboardCornersSB`` (sub-pixel
    by design), else ``findChessboardCorners`` + ``cornerSubPix``; ChArUco: ``CharucoDetector`` with tight
    corner refinement. ``max_blur``: the largest mean edge width (``estimateChessboardSharpness``)
    accepted for checkerboards, as a fraction of the median corner spacing (0: no check). ``grazing`` (the
    board on the floor): a ChArUco board found only in part is looked for again with `GRAZING_PARAMETERS`
    (foreshortened markers), and the detection with more corners kept."""
    import cv2

    if image.ndim == 3:
        image = cv2.cvtColor(image, cv2.COLOR_BGR2GRAY)
    if spec.kind == "charuco":
        xy, ids, _, _ = _charuco_detector(spec).detectBoard(image)
        if grazing and (ids is None or len(ids) < spec.n_corners):
            xy2, ids2, _, _ = _charuco_detector(spec, grazing=True).detectBoard(image)
            if ids2 is not None and len(ids2) > (0 if ids is None else len(ids)):
                xy, ids = xy2, ids2
        if ids is None or len(ids) == 0:
            return None, None, "no_board"
        ids = ids.reshape(-1).astype(np.int64)
        xy = xy.reshape(-1, 2).astype(np.float64)
        if len(ids) < max(min_corners, 4):
            return None, None, "too_few_corners"
        if not np.all(np.isfinite(xy)):
            return None, None, "refinement_failed"
        order = np.argsort(ids, kind="stable")
        return ids[order], xy[order], "ok"
    pattern = spec.corner_grid
    n = spec.n_corners
    # the classic detector is ~20x faster; the sector-based one finds boards it misses (blur, glare)
    ok, corners = cv2.findChessboardCorners(
        image, pattern, flags=cv2.CALIB_CB_ADAPTIVE_THRESH | cv2.CALIB_CB_NORMALIZE_IMAGE)
    if ok:
        before = corners.reshape(-1, 2).astype(np.float64)
        # a window of a third of the smallest corner spacing keeps neighbouring corners out of it
        win = int(np.clip(_min_spacing(before, pattern) / 3.0, 2, 11))
        crit = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 100, 1e-4)
        corners = cv2.cornerSubPix(image, corners.astype(np.float32), (win, win), (-1, -1), crit)
        moved = np.linalg.norm(corners.reshape(-1, 2) - before, axis=1)
        if not np.all(np.isfinite(corners)) or np.any(moved > win):
            return None, None, "refinement_failed"
    else:
        flags = cv2.CALIB_CB_EXHAUSTIVE | cv2.CALIB_CB_ACCURACY | cv2.CALIB_CB_NORMALIZE_IMAGE
        ok, corners = cv2.findChessboardCornersSB(image, pattern, flags=flags)
        if not ok:
            return None, None, "no_board"
    xy = corners.reshape(-1, 2).astype(np.float64)
    if xy.shape[0] != n or not np.all(np.isfinite(xy)):
        return None, None, "refinement_failed"
    if max_blur > 0:
        # mean edge width (px) relative to the corner spacing: scale-free, so it holds at any resolution
        width = cv2.estimateChessboardSharpness(image, pattern, corners.astype(np.float32))[0][0]
        if width > max_blur * _median_spacing(xy, pattern):
            return None, None, "blurred"
    return np.arange(n, dtype=np.int64), xy, "ok"


def _spacings(xy: np.ndarray, pattern) -> np.ndarray:
    nx, ny = pattern
    g = xy.reshape(ny, nx, 2)
    return np.concatenate([np.linalg.norm(np.diff(g, axis=1), axis=-1).ravel(),
                           np.linalg.norm(np.diff(g, axis=0), axis=-1).ravel()])


def _min_spacing(xy: np.ndarray, pattern) -> float:
    return float(_spacings(xy, pattern).min())


def _median_spacing(xy: np.ndarray, pattern) -> float:
    return float(np.median(_spacings(xy, pattern)))


# ---------------------------------------------------------------------------------------- the tasks
def _image_task(args):
    path, spec, min_corners, max_blur, grazing = args
    import cv2

    from mocap.io.images import read_image

    cv2.setNumThreads(1)
    img, _ = read_image(path, cv2.IMREAD_GRAYSCALE)  # damaged files: no decoder messages on the terminal
    if img is None:
        return str(path), None, None, None, "unreadable"
    ids, xy, status = detect_board(img, spec, min_corners=min_corners, max_blur=max_blur, grazing=grazing)
    return str(path), (img.shape[1], img.shape[0]), ids, xy, status


def _video_task(args):
    """All sampled frames of one video: [(name, size, ids, xy, status)]."""
    path, spec, min_corners, max_blur, max_frames, grazing = args
    import cv2

    cv2.setNumThreads(1)
    cap = cv2.VideoCapture(str(path))
    if not cap.isOpened():
        return str(path), None
    n = int(cap.get(cv2.CAP_PROP_FRAME_COUNT) or 0)
    step = max(1, -(-n // max_frames)) if n > 0 else 1
    out, i = [], 0
    while True:
        ok = cap.grab()
        if not ok:
            break
        if i % step == 0:
            ok, frame = cap.retrieve()
            name = f"frame_{i:06d}"
            if not ok or frame is None:
                out.append((name, None, None, None, "unreadable"))
            else:
                g = cv2.cvtColor(frame, cv2.COLOR_BGR2GRAY) if frame.ndim == 3 else frame
                ids, xy, status = detect_board(g, spec, min_corners=min_corners, max_blur=max_blur,
                                               grazing=grazing)
                out.append((name, (g.shape[1], g.shape[0]), ids, xy, status))
        i += 1
    cap.release()
    return str(path), out


def _pool_map(fn, tasks, workers: int, progress: bool, desc: str):
    """Results of fn over tasks, in order; in worker processes when workers > 1. The workers come from a
    fork server (a clean process): forking the caller directly can deadlock when it already runs OpenCV or
    JAX threads (seen under pytest and in ``mocap run``)."""
    from tqdm import tqdm

    bar = tqdm(total=len(tasks), desc=desc, unit="img", disable=not progress, leave=False)
    try:
        if workers <= 1 or len(tasks) < 4:
            out = []
            for t in tasks:
                out.append(fn(t))
                bar.update()
            return out
        import multiprocessing as mp
        from concurrent.futures import ProcessPoolExecutor

        methods = mp.get_all_start_methods()
        ctx = mp.get_context("forkserver" if "forkserver" in methods else "spawn")
        with ProcessPoolExecutor(max_workers=workers, mp_context=ctx) as ex:
            out = []
            for r in ex.map(fn, tasks, chunksize=max(1, len(tasks) // (workers * 8))):
                out.append(r)
                bar.update()
            return out
    finally:
        bar.close()


def detect_all(images_dir, spec: BoardSpec, *, cameras=None, workers: int | None = None,
               progress: bool = False, min_corners: int = 6, max_blur: float = 0.25,
               video_frames: int = 200, grazing: bool = False) -> dict[str, CameraViews]:
    """Detect the board in every camera's images (or video) under ``images_dir``: ``{camera: CameraViews}``
    in camera-name order (or the order of ``cameras``, which then must all be present). Unreadable images
    and images of another size than the camera's first are skipped and counted. ``grazing``: images of
    the board on the floor, seen at steep angles (`detect_board`)."""
    inputs = find_inputs(images_dir)
    if cameras is not None:
        missing = [c for c in cameras if c not in inputs]
        if missing:
            raise MocapError(f"{images_dir}: no images for camera(s) {', '.join(missing)}")
        inputs = {c: inputs[c] for c in cameras}
    if workers is None:
        workers = min(os.cpu_count() or 1, 8)
    result = {c: CameraViews(c, None, source=kind) for c, (kind, _) in inputs.items()}
    image_tasks = [(c, p) for c, (kind, paths) in inputs.items() if kind == "images" for p in paths]
    video_tasks = [(c, paths[0]) for c, (kind, paths) in inputs.items() if kind == "video"]
    records: list[tuple[str, str, tuple | None, np.ndarray | None, np.ndarray | None, str]] = []
    if image_tasks:
        res = _pool_map(_image_task, [(p, spec, min_corners, max_blur, grazing) for _, p in image_tasks],
                        workers, progress, "detecting board")
        for (c, p), (_, size, ids, xy, status) in zip(image_tasks, res, strict=True):
            records.append((c, Path(p).stem, size, ids, xy, status))
    if video_tasks:
        res = _pool_map(_video_task, [(p, spec, min_corners, max_blur, video_frames, grazing)
                                      for _, p in video_tasks], workers, progress, "detecting (videos)")
        for (c, p), (_, frames) in zip(video_tasks, res, strict=True):
            if frames is None:
                result[c].images += 1
                result[c].skip("unreadable", Path(p).name)
                continue
            records.extend((c, *f) for f in frames)
    for c, name, size, ids, xy, status in records:
        cv = result[c]
        cv.images += 1
        if size is not None:
            if cv.size is None:
                cv.size = (int(size[0]), int(size[1]))
            elif tuple(size) != cv.size:
                cv.skip("wrong_size", name)
                continue
        if status != "ok":
            cv.skip(status, name)
            continue
        cv.views.append(View(name, ids, xy))
    return result

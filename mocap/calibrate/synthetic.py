"""Board detections without images, for tests and benchmarks: the true corner projections of a synthetic
rig (`mocap.synth`) plus Gaussian noise, in the `CameraViews` form the detector returns."""

from __future__ import annotations

import numpy as np

from mocap.calibrate.detect import CameraViews, View

__all__ = ["synthetic_views"]


def synthetic_views(spec, rig, poses, *, noise_px: float = 0.1, seed: int = 0, min_visible: float = 0.3,
                    names=None) -> dict[str, CameraViews]:
    """{camera: CameraViews} of board poses (rvec, tvec board -> world) seen by ``rig``: the visible inner
    corners (`mocap.synth.board_render.visible_corners`) of views with at least ``min_visible`` of them,
    projected exactly and moved by N(0, noise_px) per axis. View names: ``names[i]`` or ``NNNN``."""
    from mocap.synth.board_render import visible_corners

    rng = np.random.default_rng(seed)
    poses = list(poses)
    stems = [f"{i:04d}" for i in range(len(poses))] if names is None else list(names)
    out = {}
    n = spec.n_corners
    for c, cam in enumerate(rig.names):
        cv = CameraViews(cam, (int(rig.sizes[c, 0]), int(rig.sizes[c, 1])), source="synthetic")
        for i, pose in enumerate(poses):
            uv, ok = visible_corners(spec, rig, c, pose)
            noise = rng.normal(0.0, noise_px, (n, 2))  # drawn for every view, so views stay independent
            cv.images += 1
            if ok.mean() < min_visible:
                cv.skip("no_board", stems[i])
                continue
            ids = np.flatnonzero(ok)
            cv.views.append(View(stems[i], ids, uv[ids] + noise[ids]))
        out[cam] = cv
    return out

"""`CameraRig`: calibrated pinhole cameras with OpenCV's distortion model, in the library's world frame.

Per camera c: image size (width, height) in pixels; intrinsic matrix K = [[fx, 0, cx], [0, fy, cy], [0, 0, 1]]
in pixels (OpenCV convention: the origin is the centre of the top-left pixel); distortion (k1, k2, p1, p2,
k3); extrinsics as a Rodrigues rotation vector ``rvec`` and translation ``tvec`` (metres) taking world
points to the camera: x_cam = R(rvec) X + tvec. The world is metres, Z-up; the camera looks along +z_cam
with x_cam to the right of the image and y_cam down.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["CameraRig"]


def _ro(a: np.ndarray) -> np.ndarray:
    a = np.array(a)  # a copy, keeping the dtype
    a.setflags(write=False)
    return a


@dataclass(frozen=True, eq=False)
class CameraRig:
    """names: (C,) unique camera names; sizes: (C, 2) int (width, height); K: (C, 3, 3); dist: (C, 5)
    (k1, k2, p1, p2, k3); rvec: (C, 3) world-to-camera Rodrigues vectors; tvec: (C, 3) metres."""

    names: tuple[str, ...]
    sizes: np.ndarray
    K: np.ndarray
    dist: np.ndarray
    rvec: np.ndarray
    tvec: np.ndarray

    def __post_init__(self):
        names = tuple(str(n) for n in self.names)
        n = len(names)
        sizes = np.array(self.sizes, dtype=np.int64).reshape(n, 2)
        K = np.array(self.K, dtype=np.float64).reshape(n, 3, 3)
        dist = np.array(self.dist, dtype=np.float64).reshape(n, -1)
        if dist.shape[1] < 5:  # Pose2Sim-style 4 coefficients: k3 = 0
            dist = np.concatenate([dist, np.zeros((n, 5 - dist.shape[1]))], axis=1)
        if dist.shape[1] != 5:
            raise ValueError(f"distortion must have 4 or 5 coefficients (k1 k2 p1 p2 [k3]), "
                             f"not {dist.shape[1]}")
        rvec = np.array(self.rvec, dtype=np.float64).reshape(n, 3)
        tvec = np.array(self.tvec, dtype=np.float64).reshape(n, 3)
        if len(set(names)) != n:
            raise ValueError("camera names must be unique")
        for arr, what in ((K, "K"), (dist, "dist"), (rvec, "rvec"), (tvec, "tvec")):
            if not np.all(np.isfinite(arr)):
                raise ValueError(f"camera {what} has non-finite values")
        if np.any(sizes <= 0):
            raise ValueError("image sizes must be positive")
        for name, value in (("names", names), ("sizes", _ro(sizes)), ("K", _ro(K)), ("dist", _ro(dist)),
                            ("rvec", _ro(rvec)), ("tvec", _ro(tvec))):
            object.__setattr__(self, name, value)

    @property
    def n_cameras(self) -> int:
        return len(self.names)

    def index(self, name: str) -> int:
        try:
            return self.names.index(name)
        except ValueError:
            raise KeyError(f"no camera named {name!r}") from None

    @property
    def R(self) -> np.ndarray:
        """(C, 3, 3) world-to-camera rotation matrices."""
        from mocap.rotations import quat_from_rotvec, quat_to_matrix

        return quat_to_matrix(quat_from_rotvec(self.rvec))

    @property
    def centers(self) -> np.ndarray:
        """(C, 3) camera centres in the world: -R^T t."""
        return -np.einsum("cji,cj->ci", self.R, self.tvec)

    def subset(self, cameras) -> CameraRig:
        idx = [self.index(c) if isinstance(c, str) else int(c) for c in cameras]
        return CameraRig(tuple(self.names[i] for i in idx), self.sizes[idx], self.K[idx], self.dist[idx],
                         self.rvec[idx], self.tvec[idx])

    def __repr__(self) -> str:
        return f"CameraRig({self.n_cameras} cameras: {', '.join(self.names)})"

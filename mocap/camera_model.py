"""The OpenCV pinhole camera model with (k1, k2, p1, p2, k3) distortion, vectorised, for numpy and JAX.

World points X (metres, Z-up) go to camera coordinates x_cam = R(rvec) X + tvec (z_cam forward, x_cam right,
y_cam down), to normalised coordinates (x, y) = (x_cam / z_cam, y_cam / z_cam), through the distortion

    r2 = x^2 + y^2,  radial = 1 + k1 r2 + k2 r2^2 + k3 r2^3
    x'' = x radial + 2 p1 x y + p2 (r2 + 2 x^2)
    y'' = y radial + p1 (r2 + 2 y^2) + 2 p2 x y

and to raw (distorted) pixels u = fx x'' + s y'' + cx, v = fy y'' + cy (origin at the centre of the top-left
pixel). With zero skew s (every rig we make, every OpenCV calibration) this is exactly ``cv2.projectPoints``,
which ignores K[0, 1].

Camera parameters come as a `CameraRig` or a mapping with arrays ``K`` (C, 3, 3), ``dist`` (C, 4 or 5),
``rvec`` (C, 3), ``tvec`` (C, 3): a pytree, so bundle adjustment can ``jax.jit`` / ``jax.grad`` through
`project_points`. The functions are written once against an array namespace (``mocap.rotations._backend``):
jax arrays in, jax arrays out; no in-place updates.
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np

from mocap.cameras import CameraRig
from mocap.rotations import quat_from_rotvec, quat_to_matrix
from mocap.rotations._backend import asarray, namespace

__all__ = [
    "camera_params",
    "to_camera",
    "points_in_camera",
    "distort",
    "project_points",
    "undistort_points",
    "distortion_valid_radius",
]

_Z_MIN = 1e-12  # |z_cam| below this is clamped (keeps values and gradients finite at the camera centre)


def camera_params(cams, camera=None) -> dict:
    """``{"K", "dist", "rvec", "tvec"}`` of a `CameraRig` or mapping; ``dist`` padded to 5 coefficients.

    ``camera`` (index, or name for a rig) picks one camera: the arrays then lose their leading C axis.
    """
    if isinstance(cams, CameraRig):
        if isinstance(camera, str):
            camera = cams.index(camera)
        p = {"K": cams.K, "dist": cams.dist, "rvec": cams.rvec, "tvec": cams.tvec}
    elif isinstance(cams, Mapping):
        if isinstance(camera, str):
            raise TypeError("a camera name needs a CameraRig; pass an index with a parameter mapping")
        p = {k: cams[k] for k in ("K", "dist", "rvec", "tvec")}
    else:
        raise TypeError(f"expected a CameraRig or mapping of K, dist, rvec, tvec, not {type(cams).__name__}")
    xp = namespace(*p.values())
    p = {k: asarray(v, xp) for k, v in p.items()}
    n = p["dist"].shape[-1]
    if n == 4:
        p["dist"] = xp.concatenate([p["dist"], xp.zeros(p["dist"].shape[:-1] + (1,), p["dist"].dtype)], -1)
    elif n != 5:
        raise ValueError(f"distortion must have 4 or 5 coefficients (k1 k2 p1 p2 [k3]), not {n}")
    if camera is not None:
        p = {k: v[camera] for k, v in p.items()}
    return p


def _rotation(rvec):
    return quat_to_matrix(quat_from_rotvec(rvec))


def _camera_coords(p, X, single: bool):
    xp = namespace(p["rvec"], X)
    X = asarray(X, xp)
    R = _rotation(p["rvec"])
    if single:
        return xp.einsum("ij,...j->...i", R, X) + p["tvec"]
    return xp.einsum("cij,...j->...ci", R, X) + p["tvec"]


def to_camera(cams, X, camera=None):
    """Camera coordinates (..., C, 3) of world points X (..., 3) (or (..., 3) for one ``camera``), metres."""
    return _camera_coords(camera_params(cams, camera), X, camera is not None)


def points_in_camera(cams, X, camera=None):
    """Depths z_cam (C, ...) of world points X (..., 3) along each camera's axis (metres; <= 0: behind).

    With ``camera`` given: (...,) for that camera.
    """
    z = to_camera(cams, X, camera)[..., 2]
    if camera is not None:
        return z
    return namespace(z).moveaxis(z, -1, 0)


def distort(dist, xn):
    """Distorted normalised coordinates (..., 2) of undistorted ones xn (..., 2); dist (..., 5) broadcasts."""
    xp = namespace(dist, xn)
    dist = asarray(dist, xp)
    xn = asarray(xn, xp)
    k1, k2, p1, p2, k3 = (dist[..., i] for i in range(5))
    x, y = xn[..., 0], xn[..., 1]
    r2 = x * x + y * y
    radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
    xy2 = 2.0 * x * y
    xd = x * radial + p1 * xy2 + p2 * (r2 + 2.0 * x * x)
    yd = y * radial + p1 * (r2 + 2.0 * y * y) + p2 * xy2
    return xp.stack([xd, yd], axis=-1)


def _to_pixels(K, xd, xp):
    fx, fy, cx, cy, s = K[..., 0, 0], K[..., 1, 1], K[..., 0, 2], K[..., 1, 2], K[..., 0, 1]
    u = fx * xd[..., 0] + s * xd[..., 1] + cx
    v = fy * xd[..., 1] + cy
    return xp.stack([u, v], axis=-1)


def project_points(cams, X, camera=None):
    """Raw (distorted) pixels (..., C, 2) of world points X (..., 3), or (..., 2) for one ``camera``.

    Points behind a camera get the formula's (meaningless) values, as in OpenCV: mask them with
    `points_in_camera`. Equal to ``cv2.projectPoints`` (zero skew) to about 1e-12 px.
    """
    p = camera_params(cams, camera)
    xc = _camera_coords(p, X, camera is not None)
    xp = namespace(xc)
    z = xc[..., 2:3]
    z = xp.where(xp.abs(z) < _Z_MIN, xp.where(z < 0, -_Z_MIN, _Z_MIN), z)
    xn = xc[..., :2] / z
    return _to_pixels(p["K"], distort(p["dist"], xn), xp)


def undistort_points(cams, camera, xy, iterations: int = 12):
    """Undistorted normalised coordinates (..., 2) (x_cam / z_cam, y_cam / z_cam) of raw pixels xy (..., 2)
    seen by ``camera`` (index or name): the inverse of the distortion by Newton's method, started at the
    distorted point (``iterations`` fixed steps; converges to ~1e-15 inside the image of a realistic lens).
    Points beyond the fold of the radial polynomial (see `distortion_valid_radius`) have no inverse.
    """
    p = camera_params(cams, camera)
    xp = namespace(p["K"], xy)
    xy = asarray(xy, xp)
    K, dist = p["K"], p["dist"]
    fx, fy, cx, cy, s = K[0, 0], K[1, 1], K[0, 2], K[1, 2], K[0, 1]
    yd = (xy[..., 1] - cy) / fy
    xd = (xy[..., 0] - cx - s * yd) / fx
    k1, k2, p1, p2, k3 = (dist[i] for i in range(5))

    def step(_, xy_):
        x, y = xy_
        r2 = x * x + y * y
        radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
        drad = k1 + r2 * (2.0 * k2 + 3.0 * k3 * r2)  # d radial / d r2
        fx_ = x * radial + 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x) - xd
        fy_ = y * radial + p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y - yd
        jxx = radial + 2.0 * x * x * drad + 2.0 * p1 * y + 6.0 * p2 * x
        jxy = 2.0 * x * y * drad + 2.0 * p1 * x + 2.0 * p2 * y
        jyy = radial + 2.0 * y * y * drad + 6.0 * p1 * y + 2.0 * p2 * x
        det = jxx * jyy - jxy * jxy
        det = xp.where(xp.abs(det) < 1e-12, 1e-12, det)
        return x - (jyy * fx_ - jxy * fy_) / det, y - (jxx * fy_ - jxy * fx_) / det

    if xp is np:
        x, y = xd, yd
        for i in range(iterations):
            x, y = step(i, (x, y))
    else:  # a real loop: unrolled, XLA's fusion would recompute shared terms exponentially often
        import jax

        x, y = jax.lax.fori_loop(0, iterations, step, (xd, yd))
    return xp.stack([x, y], axis=-1)


def distortion_valid_radius(dist, r_max: float = 3.0, samples: int = 3001) -> np.ndarray:
    """(...,) the undistorted normalised radius up to which the radial mapping r -> r (1 + k1 r^2 + k2 r^4 +
    k3 r^6) keeps increasing (capped at ``r_max``), for dist (..., 4 or 5). Beyond it the model folds back
    and a point far outside the field of view can land in the image. numpy only."""
    dist = np.asarray(dist, dtype=np.float64)
    k1, k2 = dist[..., 0:1], dist[..., 1:2]
    k3 = dist[..., 4:5] if dist.shape[-1] > 4 else np.zeros_like(k1)
    r = np.linspace(0.0, r_max, samples)
    r2 = r * r
    slope = 1.0 + r2 * (3.0 * k1 + r2 * (5.0 * k2 + 7.0 * k3 * r2))  # d/dr of r * radial(r)
    bad = slope <= 0.0
    first = np.where(bad.any(-1), bad.argmax(-1), samples - 1)
    return r[first]

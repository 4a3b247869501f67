"""Render the grey image a camera of a `CameraRig` takes of a calibration board (checkerboard or ChArUco).

Model (inverse mapping, per output pixel): the pixel is undistorted to its normalized ray through the full
OpenCV model (exact to ~1e-6 px; once per camera, cached); a per-pose homography takes the ray to the board
plane and on to the texture: the printed board (``generateImage`` at ``TEXELS_PER_SQUARE`` texels per square,
with a white paper margin) in a pyramid of box-filtered levels, of which the one whose texels are about a
third of a pixel where the board is seen is sampled bilinearly. A pixel whose 3x3 neighbourhood is uniform
keeps its one centre sample; elsewhere (edges) it is the mean of ``SUPERSAMPLE`` x ``SUPERSAMPLE`` samples
(area sampling: sharp edges, no aliasing). Rays that miss the sheet see a uniform mid-grey background. Then
optical blur (Gaussian, image space), exposure (gain, offset) and sensor noise (Gaussian read noise plus
signal-dependent shot noise), rounded and clipped to uint8. Only the bounding box of the sheet is sampled.

Grey levels at exposure 1 (DN): paper ``WHITE``, ink ``BLACK``, background ``BACKGROUND``, the back of the
sheet ``BACK``. Frames: board pose = (rvec, tvec) board -> world, x_world = R(rvec) x_board + tvec (the board
frame of `mocap.calibrate.boards`); a camera sees the printed face when it looks along the board's +z.
"""

from __future__ import annotations

import functools

import cv2
import numpy as np

from mocap.calibrate.boards import BoardSpec
from mocap.camera_model import distort, project_points
from mocap.cameras import CameraRig

__all__ = ["render_board_view", "board_texture", "visible_corners", "undistort_pixels",
           "camera_rays", "project_world", "fov_radius", "board_to_camera"]

TEXELS_PER_SQUARE = 256
WHITE, BLACK, BACKGROUND, BACK = 225, 22, 110, 190
NEAR = 0.05  # metres: a board closer to the camera plane than this is not rendered
SUPERSAMPLE = 3  # samples per pixel along each axis
MIP_BIAS = 1.5  # > 1: a coarser pyramid level (texels up to 1.33 samples): less aliasing where foreshortened
_REMAP_COLS = 4096
_CHUNK = 1 << 18  # points per undistortion chunk (bounds the temporaries)
_COARSE = 8  # px: step of the per-camera coarse ray grid used to find the board's bounding box
_NOISE_SEED = 0x6D6F636170  # the fixed noise field; per-image offsets into it come from the caller's rng


# ---------------------------------------------------------------------------------------------- camera model
def _rect_outline(x0: float, y0: float, x1: float, y1: float, n: int) -> np.ndarray:
    """(4n, 2) points around the rectangle [x0, x1] x [y0, y1], n per side, corners included."""
    t = np.linspace(0.0, 1.0, n, endpoint=False)
    one = np.ones_like(t)
    dx, dy = t * (x1 - x0), t * (y1 - y0)
    return np.concatenate([np.stack([x0 + dx, y0 * one], 1), np.stack([x1 * one, y0 + dy], 1),
                           np.stack([x1 - dx, y1 * one], 1), np.stack([x0 * one, y1 - dy], 1)])


def undistort_pixels(px: np.ndarray, K: np.ndarray, dist: np.ndarray, tol_px: float = 1e-6):
    """(N, 2) pixel coordinates -> ((N, 2) float64 normalized undistorted coordinates, (N,) bool valid).

    OpenCV's iteration as a start, then Newton steps on the distortion model; valid where the result
    reprojects within ``tol_px`` (a few pixels beyond the fold of a strong barrel distortion have no
    inverse: NaN, invalid)."""
    px = np.asarray(px, dtype=np.float64).reshape(-1, 2)
    K = np.asarray(K, dtype=np.float64)
    dist = np.asarray(dist, dtype=np.float64)
    fx, fy, cx, cy = K[0, 0], K[1, 1], K[0, 2], K[1, 2]
    target = np.stack([(px[:, 0] - cx) / fx, (px[:, 1] - cy) / fy], axis=1)
    crit = (cv2.TERM_CRITERIA_COUNT + cv2.TERM_CRITERIA_EPS, 30, 1e-10)
    xy = cv2.undistortPoints(px.reshape(-1, 1, 2), K, dist, criteria=crit).reshape(-1, 2)
    k1, k2, p1, p2, k3 = dist
    for _ in range(4):
        x, y = xy[:, 0], xy[:, 1]
        r2 = x * x + y * y
        rad = 1 + r2 * (k1 + r2 * (k2 + r2 * k3))
        drad = k1 + r2 * (2 * k2 + 3 * k3 * r2)  # d rad / d r2
        ex = x * rad + 2 * p1 * x * y + p2 * (r2 + 2 * x * x) - target[:, 0]
        ey = y * rad + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y - target[:, 1]
        a = rad + 2 * x * x * drad + 2 * p1 * y + 6 * p2 * x
        b = 2 * x * y * drad + 2 * p1 * x + 2 * p2 * y
        d = rad + 2 * y * y * drad + 6 * p1 * y + 2 * p2 * x
        det = a * d - b * b
        with np.errstate(divide="ignore", invalid="ignore"):
            xy = xy - np.stack([(d * ex - b * ey) / det, (a * ey - b * ex) / det], axis=1)
    err = (distort(dist, xy) - target) * [fx, fy]
    with np.errstate(invalid="ignore"):
        valid = np.all(np.isfinite(xy), axis=1) & (np.hypot(err[:, 0], err[:, 1]) < tol_px) & (det > 0)
    xy[~valid] = np.nan
    return xy, valid


class _CameraGeom:
    """Per-camera cache: ``padded`` (H + 2, W + 2, 2) float32 normalized ray of every pixel and of a 1-pixel
    ring around the image (invalid: 0), ``rays`` its (H, W, 2) image part, the invalid mask (None when every
    pixel is valid), the coarse grid and the largest imaged radius."""

    def __init__(self, size, K, dist):
        w, h = int(size[0]), int(size[1])
        self.w, self.h = w, h
        u, v = np.meshgrid(np.arange(-1, w + 1, dtype=np.float64), np.arange(-1, h + 1, dtype=np.float64))
        px = np.stack([u.ravel(), v.ravel()], axis=1)
        xy = np.zeros((len(px), 2), np.float32)
        valid = np.zeros(len(px), bool)
        for a in range(0, len(px), _CHUNK):  # chunks of a quarter million pixels, each vectorised
            xy_a, valid[a:a + _CHUNK] = undistort_pixels(px[a:a + _CHUNK], K, dist)
            xy[a:a + _CHUNK] = np.where(valid[a:a + _CHUNK, None], xy_a, 0.0)
        self.padded = xy.reshape(h + 2, w + 2, 2)
        self.rays = self.padded[1:-1, 1:-1]
        valid = valid.reshape(h + 2, w + 2)[1:-1, 1:-1]
        self.invalid = None if valid.all() else ~valid
        self.r_max = float(np.sqrt(np.max(np.sum(self.rays.astype(np.float64) ** 2, axis=2))))
        gy = np.unique(np.r_[np.arange(0, h, _COARSE), h - 1])
        gx = np.unique(np.r_[np.arange(0, w, _COARSE), w - 1])
        self.coarse_shape = (len(gy), len(gx))
        self.coarse_px = np.stack(np.meshgrid(gx, gy), axis=-1).reshape(-1, 2)
        self.coarse_rays = self.rays[self.coarse_px[:, 1], self.coarse_px[:, 0]].reshape(-1, 1, 2)
        self.coarse_valid = valid[self.coarse_px[:, 1], self.coarse_px[:, 0]]


@functools.lru_cache(maxsize=4)
def _geom_cached(key: bytes) -> _CameraGeom:
    a = np.frombuffer(key, dtype=np.float64)
    return _CameraGeom(a[:2], a[2:11].reshape(3, 3), a[11:16])


def _geom(rig: CameraRig, c: int) -> _CameraGeom:
    key = np.concatenate([rig.sizes[c].astype(np.float64), rig.K[c].ravel(), rig.dist[c]]).tobytes()
    return _geom_cached(key)


def camera_rays(rig: CameraRig, c: int) -> np.ndarray:
    """(H, W, 2) float32 normalized undistorted ray (x/z, y/z) of every pixel of camera c (cached; pixels
    without an inverse hold 0)."""
    return _geom(rig, c).rays


@functools.lru_cache(maxsize=64)
def _fov_radius_cached(key: bytes) -> float:
    a = np.frombuffer(key, dtype=np.float64)
    border = _rect_outline(0.0, 0.0, a[0] - 1, a[1] - 1, 256)
    xy, valid = undistort_pixels(border, a[2:11].reshape(3, 3), a[11:16])
    if not valid.all():  # the image reaches past the model's fold: use the whole valid map
        return _geom_cached(key).r_max
    return float(np.sqrt(np.max(np.sum(xy * xy, axis=1))))


def fov_radius(rig: CameraRig, c: int) -> float:
    """The largest normalized undistorted radius sqrt((x/z)^2 + (y/z)^2) that camera c images: points
    beyond it are outside its field of view (where the polynomial model may fold back into the image)."""
    key = np.concatenate([rig.sizes[c].astype(np.float64), rig.K[c].ravel(), rig.dist[c]]).tobytes()
    return _fov_radius_cached(key)


def project_world(rig: CameraRig, c: int, X: np.ndarray):
    """(N, 3) world points (metres) -> ((N, 2) pixels through the full model, (N,) bool: in front of the
    camera and within its field of view; not checked: inside the image rectangle)."""
    X = np.asarray(X, dtype=np.float64).reshape(-1, 3)
    Xc = X @ rig.R[c].T + rig.tvec[c]
    uv = project_points(rig, X, camera=c)
    z = Xc[:, 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        r = np.hypot(Xc[:, 0], Xc[:, 1]) / z
    ok = (z > NEAR) & (r <= fov_radius(rig, c) * (1 + 1e-9))
    return uv.reshape(-1, 2), ok


def board_to_camera(rig: CameraRig, c: int, board_pose) -> tuple[np.ndarray, np.ndarray]:
    """(R (3, 3), t (3,)) board -> camera c: x_cam = R x_board + t."""
    rvec, tvec = board_pose
    Rb, _ = cv2.Rodrigues(np.asarray(rvec, dtype=np.float64).reshape(3))
    Rc = rig.R[c]
    return Rc @ Rb, Rc @ np.asarray(tvec, dtype=np.float64).reshape(3) + rig.tvec[c]


# ----------------------------------------------------------------------------------------------- the board
class _Texture:
    """levels[L]: uint8 texture with TEXELS_PER_SQUARE / 2**L texels per square; texel (i, j) at level L
    covers board x in [i, i + 1) / ppm_L - margin (metres)."""

    def __init__(self, spec: BoardSpec):
        p = TEXELS_PER_SQUARE
        sx, sy = spec.squares
        mq = 1.0 if spec.kind == "checkerboard" else 0.5  # white paper margin, in squares
        m = int(round(mq * p))
        if spec.kind == "charuco":
            pattern = spec.cv_board().generateImage((sx * p, sy * p), marginSize=0, borderBits=1)
        else:
            i = np.arange(sx * p) // p
            j = np.arange(sy * p) // p
            pattern = np.where((i[None, :] + j[:, None]) % 2 == 0, 0, 255).astype(np.uint8)
        img = np.full((sy * p + 2 * m, sx * p + 2 * m), 255, np.uint8)
        img[m:m + sy * p, m:m + sx * p] = pattern
        lut = np.round(BLACK + (WHITE - BLACK) * np.arange(256) / 255.0).astype(np.uint8)
        levels = [cv2.LUT(img, lut)]
        while min(levels[-1].shape) >= 64 and (m >> len(levels)) << len(levels) == m:
            prev = levels[-1]
            half = (prev.shape[1] // 2, prev.shape[0] // 2)
            levels.append(cv2.resize(prev, half, interpolation=cv2.INTER_AREA))
        self.levels = levels
        self.ppm = p / spec.square  # texels per metre at level 0
        self.margin = m / self.ppm  # metres
        self.extent = (img.shape[1] / self.ppm, img.shape[0] / self.ppm)  # metres, with margins

    def outline(self, n: int = 64) -> np.ndarray:
        """(4n, 3) points on the outer edge of the printed sheet, board frame, metres."""
        m = self.margin
        w, h = self.extent
        pts = _rect_outline(-m, -m, w - m, h - m, n)
        return np.concatenate([pts, np.zeros((len(pts), 1))], axis=1)

    def to_texel(self, level: int) -> np.ndarray:
        """3x3: board (x, y, 1) metres -> texel coordinates (OpenCV pixel-centre convention) at a level."""
        s = self.ppm / 2 ** level
        return np.array([[s, 0, self.margin * s - 0.5], [0, s, self.margin * s - 0.5], [0, 0, 1.0]])


@functools.lru_cache(maxsize=4)
def board_texture(spec: BoardSpec) -> _Texture:
    """The board's texture pyramid (cached per spec)."""
    return _Texture(spec)


def visible_corners(spec: BoardSpec, rig: CameraRig, c: int, board_pose, *, border_px: float = 5.0,
                    max_view_angle_deg: float = 80.0):
    """((N, 2) true pixel projections of the inner corners through camera c, (N,) bool visible): in front,
    in the field of view, at least ``border_px`` inside the image, printed side facing the camera at less
    than ``max_view_angle_deg`` from the board normal."""
    Rbc, tbc = board_to_camera(rig, c, board_pose)
    obj = spec.object_points()
    rvec, tvec = board_pose
    Rb, _ = cv2.Rodrigues(np.asarray(rvec, dtype=np.float64).reshape(3))
    Xw = obj @ Rb.T + np.asarray(tvec, dtype=np.float64).reshape(3)
    uv, ok = project_world(rig, c, Xw)
    w, h = rig.sizes[c]
    ok &= (uv[:, 0] >= border_px) & (uv[:, 0] <= w - 1 - border_px)
    ok &= (uv[:, 1] >= border_px) & (uv[:, 1] <= h - 1 - border_px)
    Xc = obj @ Rbc.T + tbc  # the printed face looks along -z_board: toward the camera when z_b . X_c > 0
    cos_view = (Xc @ Rbc[:, 2]) / np.linalg.norm(Xc, axis=1)
    ok &= cos_view > np.cos(np.radians(max_view_angle_deg))
    return uv, ok


# -------------------------------------------------------------------------------------------------- render
def _noise_field(n: int) -> tuple[np.ndarray, float]:
    """A fixed standard-normal float32 field of at least n + 2**20 values (read-only) and its minimum."""
    return _noise_field_cached(-(-n // (1 << 20)) * (1 << 20) + (1 << 20))


@functools.lru_cache(maxsize=1)
def _noise_field_cached(n: int) -> tuple[np.ndarray, float]:
    a = np.random.default_rng(_NOISE_SEED).standard_normal(n, dtype=np.float32)
    a.setflags(write=False)
    return a, float(a.min())


def _bbox(geom: _CameraGeom, tex: _Texture, rig, c, board_pose, Hn2b, pad: int):
    """Pixel bounding box (x0, y0, x1, y1), exclusive ends, of the projected sheet, or None."""
    rvec, tvec = board_pose
    Rb, _ = cv2.Rodrigues(np.asarray(rvec, dtype=np.float64).reshape(3))
    outline_w = tex.outline() @ Rb.T + np.asarray(tvec, dtype=np.float64).reshape(3)
    uv, ok = project_world(rig, c, outline_w)
    pts = [np.clip(uv[ok], [0, 0], [geom.w - 1, geom.h - 1])]
    bxy = cv2.perspectiveTransform(geom.coarse_rays.astype(np.float64), Hn2b).reshape(-1, 2)
    m = tex.margin
    w, h = tex.extent
    inside = geom.coarse_valid & (bxy[:, 0] >= -m) & (bxy[:, 0] <= w - m)
    inside &= (bxy[:, 1] >= -m) & (bxy[:, 1] <= h - m)
    pts.append(geom.coarse_px[inside].astype(np.float64))
    pts = np.concatenate(pts)
    if len(pts) == 0:
        return None, bxy, inside
    lo = np.floor(pts.min(axis=0)).astype(int) - pad
    hi = np.ceil(pts.max(axis=0)).astype(int) + pad + 1
    x0, y0 = max(lo[0], 0), max(lo[1], 0)
    x1, y1 = min(hi[0], geom.w), min(hi[1], geom.h)
    if x1 <= x0 or y1 <= y0:
        return None, bxy, inside
    return (x0, y0, x1, y1), bxy, inside


def _sample(geom: _CameraGeom, src: np.ndarray, H: np.ndarray, box, s: int) -> np.ndarray:
    """Area-sample the texture ``src`` (homography H: normalized ray -> texel) over the pixel box
    (x0, y0, x1, y1): one bilinear sample per pixel centre; where the 3x3 neighbourhood of those is not
    uniform (edges), the mean of s x s samples at sub-pixel offsets instead, their texel coordinates from
    the pixel's own and the central differences of its neighbours' (exact to ~1e-4 px)."""
    x0, y0, x1, y1 = box
    mp = cv2.perspectiveTransform(geom.padded[y0:y1 + 2, x0:x1 + 2], H)  # pixels x0 - 1 .. x1, y0 - 1 .. y1
    one = cv2.remap(src, mp, None, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=BACKGROUND)
    if s > 1:
        k3 = np.ones((3, 3), np.uint8)
        edge = cv2.dilate(one, k3) != cv2.erode(one, k3)
        edge[0], edge[-1], edge[:, 0], edge[:, -1] = False, False, False, False
        i = np.flatnonzero(edge)
        if i.size:
            one.reshape(-1)[i] = _supersample(src, mp, i, s)
    return one[1:-1, 1:-1]


def _supersample(src: np.ndarray, mp: np.ndarray, i: np.ndarray, s: int) -> np.ndarray:
    """(M,) uint8 means of s x s bilinear samples of ``src`` around the pixels of flat indices ``i`` into the
    (h, w, 2) texel map ``mp`` (none on its border)."""
    flat = mp.reshape(-1)  # interleaved x, y
    ix, row = 2 * i, 2 * mp.shape[1]
    cx, cy = flat[ix], flat[ix + 1]
    jxx, jxy = (flat[ix + 2] - flat[ix - 2]) * 0.5, (flat[ix + 3] - flat[ix - 1]) * 0.5  # d texel / d pixel x
    jyx, jyy = (flat[ix + row] - flat[ix - row]) * 0.5, (flat[ix + row + 1] - flat[ix - row + 1]) * 0.5
    d = ((np.arange(s) + 0.5) / s - 0.5).astype(np.float32)
    n, k2 = i.size, s * s
    size = -(-n * k2 // _REMAP_COLS) * _REMAP_COLS  # remap wants fewer than 32767 rows and columns
    X, Y = np.zeros(size, np.float32), np.zeros(size, np.float32)
    for a in range(s):  # s * s sample offsets (rows a, columns b), each over all M pixels at once
        for b in range(s):
            k = (a * s + b) * n
            X[k:k + n] = cx + d[a] * jyx + d[b] * jxx
            Y[k:k + n] = cy + d[a] * jyy + d[b] * jxy
    vals = cv2.remap(src, X.reshape(-1, _REMAP_COLS), Y.reshape(-1, _REMAP_COLS), cv2.INTER_LINEAR,
                     borderMode=cv2.BORDER_CONSTANT, borderValue=BACKGROUND)
    vals = vals.reshape(-1)[:n * k2].reshape(k2, n)
    return ((vals.sum(axis=0, dtype=np.uint32) + k2 // 2) // k2).astype(np.uint8)


def _mip_level(geom: _CameraGeom, tex: _Texture, bxy: np.ndarray, inside: np.ndarray, s: int) -> int:
    """The pyramid level whose texels are about one sample (1/s pixel) where the board is seen: from the
    median over the coarse grid of the larger singular value of d texel / d sample, times MIP_BIAS."""
    gw = geom.coarse_shape[1]
    g = bxy.reshape(-1, gw, 2) * tex.ppm
    px = geom.coarse_px.reshape(-1, gw, 2).astype(np.float64)
    ins = inside.reshape(-1, gw)
    dx = (g[:, 1:] - g[:, :-1]) / (px[:, 1:, :1] - px[:, :-1, :1])
    dy = (g[1:] - g[:-1]) / (px[1:, :, 1:] - px[:-1, :, 1:])
    J = np.stack([dx[:-1, :], dy[:, :-1]], axis=-1)[ins[:-1, :-1] & ins[1:, :-1] & ins[:-1, 1:]]
    if len(J) == 0:
        return len(tex.levels) - 1
    fro2 = np.sum(J * J, axis=(1, 2))
    det = J[:, 0, 0] * J[:, 1, 1] - J[:, 0, 1] * J[:, 1, 0]
    smax = np.sqrt(0.5 * (fro2 + np.sqrt(np.maximum(fro2 * fro2 - 4 * det * det, 0.0)))) / s
    level = int(np.floor(np.log2(max(float(np.median(smax)) * MIP_BIAS, 1.0))))
    return min(level, len(tex.levels) - 1)


def render_board_view(spec: BoardSpec, rig: CameraRig, cam_index: int, board_pose, *,
                      blur_sigma_px: float = 0.7, noise_std: float = 2.0, shot_noise: float = 0.03,
                      exposure=1.0, rng: np.random.Generator | None = None,
                      supersample: int = SUPERSAMPLE) -> np.ndarray | None:
    """The (H, W) uint8 image camera ``cam_index`` takes of the board at ``board_pose`` = (rvec, tvec),
    board -> world (metres); None when the sheet is not entirely in front of the camera or not in its image.

    blur_sigma_px: Gaussian optical blur (pixels, 0: none); noise_std: read noise (DN); shot_noise: shot
    noise variance per DN of signal; exposure: gain or (gain, offset DN) applied to the scene's grey levels;
    rng: picks the noise (an offset into a fixed Gaussian field; None: no noise)."""
    c = int(cam_index)
    geom = _geom(rig, c)
    tex = board_texture(spec)
    Rbc, tbc = board_to_camera(rig, c, board_pose)
    corners = tex.outline(1) @ Rbc.T + tbc
    if np.any(corners[:, 2] <= NEAR):
        return None
    G = np.column_stack([Rbc[:, 0], Rbc[:, 1], tbc])  # board (x, y, 1) -> camera ray
    Hn2b = np.linalg.inv(G)
    pad = int(np.ceil(4 * blur_sigma_px)) + 2
    box, bxy, inside = _bbox(geom, tex, rig, c, board_pose, Hn2b, pad)
    patch = None
    if box is not None:
        x0, y0, x1, y1 = box
        front = float(tbc @ Rbc[:, 2]) > 0  # camera on the printed side (-z_board)
        level = _mip_level(geom, tex, bxy, inside, supersample)
        H = tex.to_texel(level) @ Hn2b
        src = tex.levels[level] if front else _back(tex, level)
        patch = _sample(geom, src, H, box, supersample)
        if geom.invalid is not None:
            patch[geom.invalid[y0:y1, x0:x1]] = BACKGROUND
        if blur_sigma_px > 0:
            patch = cv2.GaussianBlur(patch, (0, 0), blur_sigma_px, borderType=cv2.BORDER_REPLICATE)
    return _expose(patch, box, (geom.h, geom.w), exposure, noise_std, shot_noise, rng)


def _expose(patch, box, shape, exposure, noise_std: float, shot_noise: float, rng) -> np.ndarray:
    """The uint8 image: the background everywhere but in ``box``, where the clean ``patch`` is; times the
    gain plus the offset, plus noise of variance noise_std^2 + shot_noise * signal, rounded and clipped."""
    gain, offset = (float(exposure), 0.0) if np.isscalar(exposure) else (float(v) for v in exposure)
    mean = np.clip(gain * np.arange(256, dtype=np.float64) + offset, 0, 255)
    if rng is None or (noise_std <= 0 and shot_noise <= 0):
        out = np.full(shape, int(np.round(mean[BACKGROUND])), np.uint8)
        if patch is not None:
            out[box[1]:box[3], box[0]:box[2]] = cv2.LUT(patch, np.round(mean).astype(np.uint8))
        return out
    sd = np.sqrt(noise_std ** 2 + shot_noise * mean)
    n = shape[0] * shape[1]
    field, lo = _noise_field(n)
    start = int(rng.integers(0, len(field) - n + 1))
    noise = field[start:start + n].reshape(shape)
    if mean[BACKGROUND] + sd[BACKGROUND] * lo >= 0:  # never negative: |x| is x, one pass for the background
        out = cv2.convertScaleAbs(noise, alpha=float(sd[BACKGROUND]), beta=float(mean[BACKGROUND]))
    else:
        out = cv2.add(np.full(shape, mean[BACKGROUND], np.float32), noise * np.float32(sd[BACKGROUND]),
                      dtype=cv2.CV_8U)
    if patch is not None:
        x0, y0, x1, y1 = box
        m_img = cv2.LUT(patch, mean.astype(np.float32))
        s_img = cv2.LUT(patch, sd.astype(np.float32))
        out[y0:y1, x0:x1] = cv2.add(m_img, cv2.multiply(s_img, noise[y0:y1, x0:x1]), dtype=cv2.CV_8U)
    return out


def _back(tex: _Texture, level: int) -> np.ndarray:
    """The back of the sheet: plain, the same size as the level."""
    return _back_cached(tex.levels[level].shape)


@functools.lru_cache(maxsize=8)
def _back_cached(shape) -> np.ndarray:
    return np.full(shape, BACK, np.uint8)

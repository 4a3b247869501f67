"""Fast numpy kernels for the editing hot paths (the filters) on long takes.

The same quaternion maths as ``mocap.rotations`` (which the tests compare them with), laid out for speed:
arrays are component-major, ``(4, ..., n)`` quaternions (w, x, y, z) and ``(3, ..., n)`` rotation vectors
(any middle axes, e.g. joints; each component's rows contiguous along the last axis, possibly strided
views such as ``(J, 4, F).transpose(1, 0, 2)``), processed in cache-sized pieces of the last axis with
preallocated buffers, so a 100,000-frame, 60-joint take is a few hundred milliseconds of work instead of
seconds. Frames run along the last axis; ``transpose`` moves frames between the first and the last axis in
cache-sized blocks.
"""

from __future__ import annotations

import numpy as np

from mocap._numba import cpu_threads, import_kernels
from mocap._numba import enabled as numba_enabled

__all__ = [
    "joint_chunks",
    "parallel_map",
    "to_component_major",
    "transpose",
    "frames_last",
    "frames_first",
    "continuous",
    "normalize",
    "log_residual",
    "apply_residual",
    "odd_pad",
    "jit",
]

_PIECE = 32768  # samples per piece of the elementwise kernels (a few hundred kB per array: in cache)
_CHUNK = 1 << 19  # samples (frames x joints) per joint chunk
_BLOCK = 512  # frames per block of a transpose: the block's source rows and destination runs stay in cache
_JIT_MODULE = None  # the compiled kernels (``mocap.edit._jit``), False where unavailable


def jit():
    """The compiled kernels (``mocap.edit._jit``), or None (``MOCAP_NUMBA=0``, NUMBA_DISABLE_JIT or numba
    broken: the numpy code runs; `mocap._numba`)."""
    global _JIT_MODULE
    if not numba_enabled():
        return None
    if _JIT_MODULE is None:
        _JIT_MODULE = import_kernels("mocap.edit._jit", "edit")
    return _JIT_MODULE or None


def joint_chunks(n_joints: int, n_frames: int, per_joint: int = 4):
    """Slices of joints (or channels: ``per_joint`` 1), each about ``_CHUNK`` quaternion samples (``4 _CHUNK``
    values) in total, so a chunk's rows are wide enough for cache-friendly transposes."""
    step = max(1, (4 * _CHUNK) // (per_joint * max(n_frames, 1)))
    return [slice(j, min(j + step, n_joints)) for j in range(0, n_joints, step)]


def parallel_map(fn, items) -> list:
    """``[fn(item) for item in items]``, on up to two threads (numpy and scipy's filters release the GIL;
    each item is independent, so results do not depend on the scheduling)."""
    items = list(items)
    workers = min(len(items), 2, cpu_threads())
    if workers <= 1:
        return [fn(item) for item in items]
    from concurrent.futures import ThreadPoolExecutor

    with ThreadPoolExecutor(max_workers=workers) as pool:
        return list(pool.map(fn, items))


def to_component_major(rot: np.ndarray, joints) -> np.ndarray:
    """(C, J', F) contiguous copy of ``rot[:, joints]`` for frames (F, J, C) (a slice or an index array)."""
    src = rot[:, joints]
    out = np.empty(src.shape[::-1])
    frames_last(out, src)
    return out


def transpose(src: np.ndarray, dst: np.ndarray | None = None, block: int = _BLOCK) -> np.ndarray:
    """``dst[...] = src.T`` for 2-D arrays (either way round: frames first to frames last or back), in blocks
    of ``block`` along the longer axis (several times faster than one strided copy of a long take); ``dst``
    defaults to a new C-contiguous array."""
    if dst is None:
        dst = np.empty(src.shape[::-1], dtype=src.dtype)
    r, c = src.shape
    if r >= c:
        for a in range(0, r, block):
            dst[:, a:a + block] = src[a:a + block].T
    else:
        for a in range(0, c, block):
            dst[a:a + block] = src[:, a:a + block].T
    return dst


def frames_last(dst: np.ndarray, src: np.ndarray, block: int = 1024) -> np.ndarray:
    """``dst[...] = src.T`` for ``src`` with frames first and ``dst`` with frames last, in blocks of frames
    (several times faster than one strided copy of a long take)."""
    f = src.shape[0]
    for a in range(0, f, block):
        dst[..., a:a + block] = src[a:a + block].T
    return dst


def frames_first(dst: np.ndarray, src: np.ndarray, block: int = 1024) -> np.ndarray:
    """``dst[...] = src.T`` for ``src`` with frames last and ``dst`` with frames first, in blocks."""
    if src.ndim == 3:  # (C, J, F) -> (F, J, C): one 2-D transpose per component (C is short)
        for c in range(src.shape[0]):
            frames_first(dst[..., c], src[c], block)
        return dst
    f = src.shape[-1]
    for a in range(0, f, block):
        dst[a:a + block] = src[..., a:a + block].T
    return dst


def continuous(x: np.ndarray) -> np.ndarray:
    """Flip signs in place along the last axis of (4, ..., F) quaternions so consecutive dots are >= 0."""
    if x.shape[-1] < 2:
        return x
    dots = np.einsum("c...f,c...f->...f", x[..., 1:], x[..., :-1])
    neg = dots < 0
    if not neg.any():  # the usual case for a smooth take: nothing to flip, no further passes
        return x
    flips = np.cumsum(neg, axis=-1, dtype=np.int32) & 1
    sign = 1.0 - 2.0 * flips
    x[..., 1:] *= sign
    return x


def normalize(x: np.ndarray) -> np.ndarray:
    """(4, ...) quaternions scaled to unit norm in place (a zero quaternion becomes the identity)."""
    n = np.sqrt(np.einsum("c...,c...->...", x, x))
    zero = n == 0
    if zero.any():
        x[0][zero] = 1.0
        n[zero] = 1.0
    x /= n
    return x


def _pieces(shape: tuple):
    """Slices of the last axis of an array of ``shape`` (..., n), each about ``_PIECE`` samples in all."""
    n = shape[-1]
    rows = int(np.prod(shape[:-1], dtype=np.int64)) if len(shape) > 1 else 1
    step = max(256, _PIECE // max(rows, 1))
    return [slice(s, min(s + step, n)) for s in range(0, n, step)]


def log_residual(m: np.ndarray, q: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
    """(3, ..., n) rotation vectors ``log(m^-1 q)`` (angle in [0, pi]) of (4, ..., n) unit quaternions m, q
    (``out``: where to write them, any (3, ..., n) array or view). The result depends on the directions of
    m and q only: either may have any non-zero length."""
    if out is None:
        out = np.empty((3,) + q.shape[1:])
    for s in _pieces(q.shape[1:]):
        _log_residual(m[..., s], q[..., s], out[..., s])
    return out


def _log_residual(m, q, out):
    mw, mx, my, mz = m
    qw, qx, qy, qz = q
    t = np.empty(qw.shape)
    w = mw * qw
    np.multiply(mx, qx, out=t)
    w += t
    np.multiply(my, qy, out=t)
    w += t
    np.multiply(mz, qz, out=t)
    w += t
    x, y, z = out
    # vector part of conj(m) q: mw qv - qw mv - mv x qv
    np.multiply(mw, qx, out=x)
    np.multiply(qw, mx, out=t)
    x -= t
    np.multiply(my, qz, out=t)
    x -= t
    np.multiply(mz, qy, out=t)
    x += t
    np.multiply(mw, qy, out=y)
    np.multiply(qw, my, out=t)
    y -= t
    np.multiply(mz, qx, out=t)
    y -= t
    np.multiply(mx, qz, out=t)
    y += t
    np.multiply(mw, qz, out=z)
    np.multiply(qw, mz, out=t)
    z -= t
    np.multiply(mx, qy, out=t)
    z -= t
    np.multiply(my, qx, out=t)
    z += t
    s2 = x * x
    np.multiply(y, y, out=t)
    s2 += t
    np.multiply(z, z, out=t)
    s2 += t
    s = np.sqrt(s2)
    # 2 atan2(s, |w|) / s, signed by w (the shortest representative, w >= 0); below 2e-3 rad by its series
    aw = np.abs(w)
    small = s < 1e-3 * aw
    f = np.arctan2(s, aw)
    if small.any():
        np.divide(f, np.where(small, 1.0, s), out=f)
        ws = np.where(small, aw, 1.0)
        x2 = s2 / (ws * ws)
        f = np.where(small, (1.0 - x2 / 3.0 + x2 * x2 / 5.0) / ws, f)
    else:
        np.divide(f, s, out=f)
    np.copysign(f, w, out=f)
    f *= 2.0
    out *= f


def apply_residual(m: np.ndarray, r: np.ndarray, out: np.ndarray | None = None,
                   unit: bool = False) -> np.ndarray:
    """(4, ..., n) quaternions ``m exp(r)`` of (4, ..., n) unit quaternions and (3, ..., n) rotation vectors
    (``out``: where to write them, any (4, ..., n) array or view). ``unit``: scaled to unit length while
    each piece is in cache (then ``m`` may have any non-zero length: only its direction matters)."""
    if out is None:
        out = np.empty((4,) + r.shape[1:])
    for s in _pieces(r.shape[1:]):
        _apply_residual(m[..., s], r[..., s], out[..., s])
        if unit:
            o = out[..., s]
            n = np.sqrt(np.einsum("c...,c...->...", o, o))
            o /= n
    return out


def _apply_residual(m, r, out):
    rx, ry, rz = r
    t = np.empty(rx.shape)
    t2 = rx * rx
    np.multiply(ry, ry, out=t)
    t2 += t
    np.multiply(rz, rz, out=t)
    t2 += t
    half = np.sqrt(t2)
    half *= 0.5
    sin_h = np.sin(half)
    c = np.cos(half) if half.max(initial=0.0) > 1.5 else np.sqrt(np.maximum(1.0 - sin_h * sin_h, 0.0))
    small = half < 5e-4
    if small.any():
        k = np.divide(sin_h, np.where(small, 1.0, 2.0 * half), out=sin_h)  # sin(|r|/2) / |r|
        k = np.where(small, 0.5 - t2 / 48.0 + t2 * t2 / 3840.0, k)
        c = np.where(small, 1.0 - t2 / 8.0 + t2 * t2 / 384.0, c)
    else:
        half *= 2.0
        k = np.divide(sin_h, half, out=sin_h)
    ex = rx * k
    ey = ry * k
    ez = rz * k
    mw, mx, my, mz = m
    ow, ox, oy, oz = out
    np.multiply(mw, c, out=ow)
    np.multiply(mx, ex, out=t)
    ow -= t
    np.multiply(my, ey, out=t)
    ow -= t
    np.multiply(mz, ez, out=t)
    ow -= t
    np.multiply(mw, ex, out=ox)
    np.multiply(mx, c, out=t)
    ox += t
    np.multiply(my, ez, out=t)
    ox += t
    np.multiply(mz, ey, out=t)
    ox -= t
    np.multiply(mw, ey, out=oy)
    np.multiply(mx, ez, out=t)
    oy -= t
    np.multiply(my, c, out=t)
    oy += t
    np.multiply(mz, ex, out=t)
    oy += t
    np.multiply(mw, ez, out=oz)
    np.multiply(mx, ey, out=t)
    oz += t
    np.multiply(my, ex, out=t)
    oz -= t
    np.multiply(mz, c, out=t)
    oz += t


def odd_pad(x: np.ndarray, pad: int) -> np.ndarray:
    """``x`` extended by ``pad`` samples at both ends of the last axis by point reflection about the end
    samples (``2 x[0] - x[k]``): linear trends continue, so filters and splines do not bend at the ends."""
    n = x.shape[-1]
    pad = min(pad, n - 1)
    if pad <= 0:
        return x.copy()
    left = 2.0 * x[..., :1] - x[..., pad:0:-1]
    right = 2.0 * x[..., -1:] - x[..., -2:-pad - 2:-1]
    return np.concatenate([left, x, right], axis=-1)

"""Sampling a motion between its frames: rotations by slerp or by a cubic, positions by a cubic.

- ``cubic``: the interpolating cubic B-spline (C2, through every frame) of the hemisphere-continuous
  quaternion components, renormalised; positions use the same spline. Past the ends the motion is continued
  by point reflection (``2 x[0] - x[k]``), so trends do not bend towards the last value.
- ``slerp``: between the two neighbouring frames along the shortest arc, at constant angular speed.

The spline's coefficients come from tridiagonal solves (LAPACK ``dpttrs``, frames last) over chunks of
channels, and sampling is one sparse matrix (4 weights per output frame, shared by every channel) applied
to them laid out frames first, (F, J * 4) and (F, P * 3): no loops over frames; chunks of channels of the
solve run on up to two threads.
"""

from __future__ import annotations

import numpy as np

from mocap.edit import _kernels as K
from mocap.errors import UsageError
from mocap.motion import Motion

__all__ = ["METHODS", "sample", "sample_rotations", "sample_positions", "spline_coefficients", "cubic_matrix"]

METHODS = ("cubic", "slerp")
_SLERP_PIECE = 512  # output frames per piece of the slerp (its temporaries stay in cache)


def check_method(method: str) -> str:
    if method not in METHODS:
        raise UsageError(f"--method must be one of {', '.join(METHODS)}, not {method!r}")
    return method


def _cells(src: np.ndarray, n: int):
    """(i, u): the interval i (0 .. n - 2) and fraction u of each source position (clipped to the frames)."""
    s = np.clip(np.asarray(src, dtype=np.float64), 0.0, n - 1)
    i = np.minimum(np.floor(s).astype(np.intp), n - 2)
    return i, s - i


_PAD = 24  # reflected frames at each end: the spline's end effects decay as 0.268^k, below 1e-13 here


_COLUMNS = 32  # channels per chunk of the spline solve (threads take chunks)


def _tridiagonal(n: int):
    """LDL^T factors (``dpttrf``) of the interpolating cubic B-spline's matrix tridiag(1, 4, 1) / 6."""
    from scipy.linalg.lapack import dpttrf

    d, e, info = dpttrf(np.full(n, 4.0 / 6.0), np.full(n - 1, 1.0 / 6.0))
    if info != 0:  # cannot happen: the matrix is diagonally dominant
        raise RuntimeError(f"dpttrf failed ({info})")
    return d, e


def spline_coefficients(x: np.ndarray):
    """(coefficients (F + 2 pad, C), pad) of the interpolating cubic B-spline of frames x (F, C).

    Per chunk of channels (up to two threads): a blocked transpose to frames last (LAPACK's layout), the
    point reflection of ``pad`` frames at both ends, one tridiagonal solve (``dpttrs``) in place, and a
    blocked transpose back (sampling wants each frame's coefficients contiguous)."""
    from scipy.linalg.lapack import dpttrs

    f, c = x.shape
    pad = min(_PAD, f - 1)
    n = f + 2 * pad
    d, e = _tridiagonal(n)
    coef = np.empty((n, c))

    def work(a):
        cols = slice(a, min(a + _COLUMNS, c))
        xt = np.empty((cols.stop - a, n))  # (channels, frames): Fortran order (frames, channels) for LAPACK
        K.transpose(x[:, cols], xt[:, pad:pad + f])
        if pad:
            xt[:, :pad] = 2.0 * xt[:, pad:pad + 1] - xt[:, 2 * pad:pad:-1]
            xt[:, pad + f:] = 2.0 * xt[:, pad + f - 1:pad + f] - xt[:, pad + f - 2:f - 2:-1]
        sol, info = dpttrs(d, e, xt.T, overwrite_b=True)
        if info != 0:
            raise RuntimeError(f"dpttrs failed ({info})")
        K.transpose(sol.T, coef[:, cols])

    K.parallel_map(work, range(0, c, _COLUMNS))
    return coef, pad


def cubic_matrix(src: np.ndarray, n: int):
    """(K, n + 2 pad) sparse matrix of cubic B-spline weights: ``W @ coef`` samples the spline of n frames
    at ``src`` (K,) from its coefficients (``spline_coefficients``)."""
    from scipy.sparse import csr_matrix

    pad = min(_PAD, n - 1)
    s = np.clip(np.asarray(src, dtype=np.float64), 0.0, n - 1) + pad
    m = n + 2 * pad
    i = np.clip(np.floor(s).astype(np.intp), 1, m - 3)
    u = s - i
    u2, u3 = u * u, u * u * u
    w = np.stack([(1.0 - u) ** 3, 3 * u3 - 6 * u2 + 4, -3 * u3 + 3 * u2 + 3 * u + 1, u3], axis=1) / 6.0
    cols = i[:, None] + np.arange(-1, 3)
    k = s.size
    return csr_matrix((w.reshape(-1), cols.reshape(-1), np.arange(0, 4 * k + 1, 4)), shape=(k, m))


def _cubic(x: np.ndarray, src: np.ndarray, matrix=None) -> np.ndarray:
    """(K, C) cubic spline of frames x (F, C >= 1) at ``src``."""
    f = x.shape[0]
    if f < 3:  # one or two frames: linear
        i, u = _cells(src, f)
        return x[i] * (1.0 - u)[:, None] + x[i + 1] * u[:, None] if f == 2 else np.repeat(x, src.size, 0)
    coef, _ = spline_coefficients(x)
    w = cubic_matrix(src, f) if matrix is None else matrix
    return w @ coef


def _continuous(rot: np.ndarray) -> np.ndarray:
    """(F, J, 4) with signs flipped so consecutive frames of each joint have non-negative dot products."""
    if rot.shape[0] < 2:
        return rot
    dots = np.einsum("fjc,fjc->fj", rot[1:], rot[:-1])
    if not (dots < 0).any():
        return rot
    flips = np.cumsum(dots < 0, axis=0, dtype=np.int32) & 1
    sign = np.concatenate([np.ones((1, rot.shape[1])), 1.0 - 2.0 * flips], axis=0)
    return rot * sign[..., None]


def _normalized(q: np.ndarray) -> np.ndarray:
    n = np.sqrt(np.einsum("...c,...c->...", q, q))
    q /= n[..., None]
    return q


def sample_rotations(rot: np.ndarray, src: np.ndarray, method: str = "cubic", matrix=None) -> np.ndarray:
    """(K, J, 4) unit quaternions at fractional frames ``src`` (K,) of rotations (F, J, 4)."""
    check_method(method)
    f, j = rot.shape[:2]
    src = np.asarray(src, dtype=np.float64)
    if f == 1:
        return np.repeat(rot, src.size, axis=0)
    q = _continuous(rot)
    if method == "cubic":
        return _normalized(_cubic(q.reshape(f, -1), src, matrix).reshape(src.size, j, 4))
    i, u = _cells(src, f)
    om, sin_o = _arcs(q)
    out = np.empty((src.size, j, 4))
    for a in range(0, src.size, _SLERP_PIECE):
        sl = slice(a, a + _SLERP_PIECE)
        ii = i[sl]
        out[sl] = _slerp(q[ii], q[ii + 1], u[sl, None], om[ii], sin_o[ii])
    return out


def _arcs(q: np.ndarray):
    """(om, sin_o) (F - 1, J): the angle between consecutive hemisphere-aligned unit quaternions q (F, J, 4)
    and its sine (1 where the angle is below 1e-6), once per interval however many outputs it holds."""
    n = q.shape[0] - 1
    om = np.empty((n, q.shape[1]))
    for a in range(0, n, _SLERP_PIECE):
        q0, q1 = q[a:min(a + _SLERP_PIECE, n)], q[a + 1:a + 1 + _SLERP_PIECE]
        d = q1 - q0
        s = q1 + q0
        om[a:a + _SLERP_PIECE] = 2.0 * np.arctan2(np.sqrt(np.einsum("kjc,kjc->kj", d, d)),
                                                   np.sqrt(np.einsum("kjc,kjc->kj", s, s)))
    return om, np.sin(np.where(om < 1e-6, 1.0, om))


def _slerp(q0: np.ndarray, q1: np.ndarray, u: np.ndarray, om: np.ndarray, sin_o: np.ndarray) -> np.ndarray:
    """(K, J, 4) slerp of hemisphere-aligned unit quaternions q0, q1 (K, J, 4) at fractions u (K, 1), the
    arcs between them ``om`` (K, J) with their sines ``sin_o`` (``_arcs``)."""
    small = om < 1e-6
    a = np.where(small, 1.0 - u, np.sin((1.0 - u) * om) / sin_o)
    b = np.where(small, u, np.sin(u * om) / sin_o)
    out = np.empty(q0.shape)
    t = np.empty(a.shape)
    for c in range(q0.shape[-1]):
        o = out[..., c]
        np.multiply(q0[..., c], a, out=o)
        np.multiply(q1[..., c], b, out=t)
        o += t
    return _normalized(out)


def sample_positions(pos: np.ndarray, src: np.ndarray, matrix=None) -> np.ndarray:
    """(K, P, 3) positions at fractional frames ``src`` (K,) of positions (F, P, 3), by the cubic."""
    f, p = pos.shape[:2]
    src = np.asarray(src, dtype=np.float64)
    if f == 1 or p == 0:
        return np.repeat(pos[:1], src.size, axis=0) if f else np.zeros((src.size, p, 3))
    return _cubic(pos.reshape(f, -1), src, matrix).reshape(src.size, p, 3)


def sample(motion: Motion, src, frame_time: float | None = None, method: str = "cubic") -> Motion:
    """The motion sampled at fractional source frames ``src`` (K,), as a K-frame motion with ``frame_time``
    (default: the motion's)."""
    src = np.asarray(src, dtype=np.float64)
    w = cubic_matrix(src, motion.n_frames) if motion.n_frames > 2 else None
    return Motion(motion.skeleton, sample_rotations(motion.rotations, src, method, w),
                  sample_positions(motion.positions, src, w),
                  motion.frame_time if frame_time is None else frame_time)

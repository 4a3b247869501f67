"""Sampling a motion between its frames: rotations by slerp or by a cubic, positions by a cubic.

- ``cubic``: the interpolating cubic B-spline (C2, through every frame) of the hemisphere-continuous
  quaternion components, renormalised; positions use the same spline. Past the ends the motion is continued
  by point reflection (``2 x[0] - x[k]``), so trends do not bend towards the last value.
- ``slerp``: between the two neighbouring frames along the shortest arc, at constant angular speed.

The spline's coefficients come from one tridiagonal solve over all channels at once (the LDL^T factors of
LAPACK's ``dpttrf``, applied by a compiled kernel, ``mocap.edit._jit.spline_solve``, or by ``dpttrs``
without numba), and sampling is one sparse matrix (4 weights per output frame, shared by every channel)
applied to them as they are laid out, (F, J * 4) and (F, P * 3) (compiled: ``spline_eval``, which also
renormalises the quaternions as it writes them): no Python loops over frames. Rotations and positions
are sampled on two threads side by side. After a low-pass (``sample_lowpassed``) the filtered channels
go, chunk by chunk and still frames last, straight into the solve.
"""

from __future__ import annotations

import threading

import numpy as np

from mocap.edit import _kernels as K
from mocap.errors import UsageError
from mocap.motion import Motion

__all__ = ["METHODS", "sample", "sample_lowpassed", "sample_rotations", "sample_positions",
           "spline_coefficients", "cubic_matrix"]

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


def _run(jobs, size: int) -> list:
    """The results of the callables ``jobs``: on up to two threads where the work (``size`` values) is
    large enough to pay for them, else in turn."""
    if size < 1 << 20:
        return [job() for job in jobs]
    return K.parallel_map(lambda job: job(), jobs)


def _tridiagonal(n: int):
    """LDL^T factors (``dpttrf``) of the interpolating cubic B-spline's matrix tridiag(1, 4, 1) / 6."""
    from scipy.linalg.lapack import dpttrf

    d, e, info = dpttrf(np.full(n, 4.0 / 6.0), np.full(n - 1, 1.0 / 6.0))
    if info != 0:  # cannot happen: the matrix is diagonally dominant
        raise RuntimeError(f"dpttrf failed ({info})")
    return d, e


def _solve_padded(xt: np.ndarray, f: int, pad: int, factors) -> np.ndarray:
    """Spline coefficients (n, c) (Fortran order: a view of ``xt``) of the rows of ``xt`` (c, n = f + 2 pad),
    which hold the frames at ``[:, pad:pad + f]``: the point reflection written into the pads, then one
    tridiagonal solve in place."""
    from scipy.linalg.lapack import dpttrs

    if pad:
        xt[:, :pad] = 2.0 * xt[:, pad:pad + 1] - xt[:, 2 * pad:pad:-1]
        xt[:, pad + f:] = 2.0 * xt[:, pad + f - 1:pad + f] - xt[:, pad + f - 2:f - 2:-1]
    sol, info = dpttrs(*factors, xt.T, overwrite_b=True)
    if info != 0:
        raise RuntimeError(f"dpttrs failed ({info})")
    return sol


def _store(coef: np.ndarray, cols, sol: np.ndarray) -> None:
    """``coef[:, cols] = sol`` for coefficients (n, c) in Fortran order (a blocked transpose for a slice)."""
    if isinstance(cols, slice):
        K.transpose(sol.T, coef[:, cols])
    else:
        coef[:, cols] = sol


def _copy_rows(dst: np.ndarray, src: np.ndarray, block: int = 512) -> np.ndarray:
    """``dst[:] = src`` in blocks of rows: between row-major and column-major layouts this is several
    times faster than one strided copy."""
    for r in range(0, src.shape[0], block):
        dst[r:r + block] = src[r:r + block]
    return dst


def spline_coefficients(x: np.ndarray):
    """(coefficients (F + 2 pad, C), pad) of the interpolating cubic B-spline of frames x (F, C): the frames
    copied in blocks into LAPACK's column-major layout with ``pad`` frames of point reflection at both ends,
    one tridiagonal solve (``dpttrs``) over all channels in place, and a blocked copy back to row-major
    (sampling wants each frame's coefficients contiguous)."""
    from scipy.linalg.lapack import dpttrs

    f, c = x.shape
    pad = min(_PAD, f - 1)
    n = f + 2 * pad
    jit = K.jit()
    if jit is not None:  # padding and solve in one compiled pass, straight into the row-major layout
        coef = np.empty((n, c))
        jit.spline_solve(x.T, np.arange(c, dtype=np.int64), pad, *_tridiagonal(n), coef)
        return coef, pad
    xp = np.empty((n, c), order="F")  # LAPACK's layout: the solve then works in place
    _copy_rows(xp[pad:pad + f], x)
    if pad:
        xp[:pad] = 2.0 * x[:1] - x[pad:0:-1]
        xp[pad + f:] = 2.0 * x[-1:] - x[-2:-pad - 2:-1]
    coef, info = dpttrs(*_tridiagonal(n), xp, overwrite_b=True)
    if info != 0:
        raise RuntimeError(f"dpttrs failed ({info})")
    return _copy_rows(np.empty((n, c)), coef), pad


def _index_columns(idx: np.ndarray, width: int):
    """Columns ``width * i + k`` (k < width) of the items ``idx``: a slice where they are contiguous."""
    if idx[-1] - idx[0] + 1 == idx.size:
        return slice(int(idx[0]) * width, (int(idx[-1]) + 1) * width)
    return (width * idx[:, None] + np.arange(width)).reshape(-1)


def sample_lowpassed(motion: Motion, src, frame_time: float, fn, mean_window: int) -> Motion:
    """``sample(filtered, src, frame_time, "cubic")`` for ``filtered`` the motion with the row filter ``fn``
    applied to every joint's rotations (``mocap.edit.filters.filter_rotations`` with ``mean_window``) and
    to every position channel, fused: each chunk of filtered channels goes, still frames last, straight into
    the spline's tridiagonal solve, which saves two transposes of the whole take."""
    from mocap.edit.filters import filter_frames, filter_rotations

    src = np.asarray(src, dtype=np.float64)
    f = motion.n_frames
    if f < 3:
        raise ValueError("sample_lowpassed needs at least 3 frames")
    pad = min(_PAD, f - 1)
    n = f + 2 * pad
    factors = _tridiagonal(n)
    w = cubic_matrix(src, f)
    nj, npos = motion.rotations.shape[1], motion.positions.shape[1]

    jit = K.jit()
    local = threading.local()

    def _work(c: int) -> np.ndarray:
        """(n, c) work space of the solve, one per thread, reused between chunks (a fresh 16 MB array per
        chunk measured ~0.2 s of page faults per call on a 100,000-frame take)."""
        flat = getattr(local, "flat", None)
        if flat is None or flat.size < n * c:
            flat = local.flat = np.empty(n * c)
        return flat[:n * c].reshape(n, c)

    def solver(coef, width, rotations):
        def sink(idx, rows):
            if not idx.size:
                return
            if rotations:
                K.continuous(rows.transpose(1, 0, 2))  # hemisphere-continuous per joint, as the spline wants
            rows = rows.reshape(-1, f)
            if jit is not None:  # padding, solve and sampling of the chunk in one compiled pass (no GIL)
                cols = _index_columns(idx, width)
                cols = np.arange(cols.start, cols.stop) if isinstance(cols, slice) else cols
                jit.spline_solve_eval(np.ascontiguousarray(rows), pad, factors[0], factors[1], start, wts,
                                      coef, cols.astype(np.int64), rotations, _work(rows.shape[0]))
                return
            xt = np.empty((rows.shape[0], n))
            xt[:, pad:pad + f] = rows
            _store(coef, _index_columns(idx, width), _solve_padded(xt, f, pad, factors))
        return sink

    if jit is not None:  # each chunk is sampled as it is solved: ``coef`` is then the output (K, C)
        start, wts = w.indices[::4].astype(np.int64), w.data.reshape(src.size, 4)
        rows_of = lambda c: src.size  # noqa: E731
    else:
        rows_of = lambda c: n  # noqa: E731

    def rotations():
        coef = np.empty((rows_of(4), nj * 4))
        filter_rotations(motion.rotations, fn, mean_window, sink=solver(coef, 4, True))
        if jit is not None:
            return coef.reshape(src.size, nj, 4)
        return _apply(w, coef, quat=True).reshape(src.size, nj, 4)

    def positions():
        if not npos:
            return np.zeros((src.size, 0, 3))
        coef = np.empty((rows_of(1), npos * 3))
        filter_frames(motion.positions.reshape(f, -1), fn, sink=solver(coef, 1, False))
        if jit is not None:
            return coef.reshape(src.size, npos, 3)
        return _apply(w, coef).reshape(src.size, npos, 3)

    # one after the other: each splits its channels over two threads already (running them side by side
    # as well measured no faster)
    return Motion(motion.skeleton, rotations(), positions(), frame_time)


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


def _apply(w, coef: np.ndarray, quat: bool = False) -> np.ndarray:
    """``w @ coef`` (K, C) for the sampling matrix w (``cubic_matrix``) and coefficients (n, C); ``quat``:
    every 4 channels renormalised. Compiled: one fused pass over the output on up to two threads."""
    jit = K.jit()
    if jit is None:
        out = w @ coef
        if quat:
            out = _normalized(out.reshape(out.shape[0], -1, 4)).reshape(out.shape)
        return out
    k = w.shape[0]
    out = np.empty((k, coef.shape[1]))
    start = w.indices[::4].astype(np.int64)
    wts = w.data.reshape(k, 4)
    step = max(1, -(-k // 8))
    parts = [slice(a, min(a + step, k)) for a in range(0, k, step)]
    _run([lambda sl=sl: jit.spline_eval(coef, start[sl], wts[sl], out[sl], quat) for sl in parts],
         out.size)
    return out


def _cubic(x: np.ndarray, src: np.ndarray, matrix=None, quat: bool = False) -> np.ndarray:
    """(K, C) cubic spline of frames x (F, C >= 1) at ``src``."""
    f = x.shape[0]
    if f < 3:  # one or two frames: linear
        i, u = _cells(src, f)
        return x[i] * (1.0 - u)[:, None] + x[i + 1] * u[:, None] if f == 2 else np.repeat(x, src.size, 0)
    coef, _ = spline_coefficients(x)
    w = cubic_matrix(src, f) if matrix is None else matrix
    return _apply(w, coef, quat)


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
        if f < 3:
            return _normalized(_cubic(q.reshape(f, -1), src, matrix).reshape(src.size, j, 4))
        return _cubic(q.reshape(f, -1), src, matrix, quat=True).reshape(src.size, j, 4)
    i, u = _cells(src, f)
    om, inv_sin = _arcs(q)
    jit = K.jit()
    if jit is not None:
        out = np.empty((src.size, j, 4))
        qc = np.ascontiguousarray(q)
        jit.slerp_eval(qc, i.astype(np.int64), u, om, inv_sin, out)
        return out
    out = np.empty((src.size, j, 4))
    n = min(_SLERP_PIECE, src.size)
    q0, q1 = np.empty((n, j, 4)), np.empty((n, j, 4))
    o_k, s_k, a, b = (np.empty((n, j)) for _ in range(4))
    for start in range(0, src.size, _SLERP_PIECE):
        sl = slice(start, start + _SLERP_PIECE)
        ii = i[sl]
        k = ii.size
        np.take(q, ii, axis=0, out=q0[:k])
        np.take(q, ii + 1, axis=0, out=q1[:k])
        np.take(om, ii, axis=0, out=o_k[:k])
        np.take(inv_sin, ii, axis=0, out=s_k[:k])
        _slerp(q0[:k], q1[:k], u[sl, None], o_k[:k], s_k[:k], a[:k], b[:k], out[sl])
    return out


def _arcs(q: np.ndarray):
    """(om, inv_sin) (F - 1, J): the angle between consecutive hemisphere-aligned unit quaternions q (F, J, 4)
    and the inverse of its sine (0 where the angle is below 1e-6: there the slerp is the lerp), once per
    interval however many outputs it holds."""
    n = q.shape[0] - 1
    om = np.empty((n, q.shape[1]))
    for a in range(0, n, _SLERP_PIECE):
        q0, q1 = q[a:min(a + _SLERP_PIECE, n)], q[a + 1:a + 1 + _SLERP_PIECE]
        d = q1 - q0
        s = q1 + q0
        om[a:a + _SLERP_PIECE] = 2.0 * np.arctan2(np.sqrt(np.einsum("kjc,kjc->kj", d, d)),
                                                   np.sqrt(np.einsum("kjc,kjc->kj", s, s)))
    small = om < 1e-6
    inv_sin = 1.0 / np.sin(np.where(small, 1.0, om))
    inv_sin[small] = 0.0
    return om, inv_sin


def _slerp(q0: np.ndarray, q1: np.ndarray, u: np.ndarray, om: np.ndarray, inv_sin: np.ndarray,
           a: np.ndarray, b: np.ndarray, out: np.ndarray) -> np.ndarray:
    """``out`` (K, J, 4) = the slerp of hemisphere-aligned unit quaternions q0, q1 (K, J, 4) at fractions u
    (K, 1), the arcs between them ``om`` (K, J) with the inverses of their sines ``inv_sin`` (``_arcs``; 0
    marks an arc below 1e-6, where the slerp is the lerp); ``a``, ``b`` (K, J) are work space."""
    np.multiply(om, 1.0 - u, out=a)
    np.sin(a, out=a)
    a *= inv_sin
    np.multiply(om, u, out=b)
    np.sin(b, out=b)
    b *= inv_sin
    small = inv_sin == 0.0
    if small.any():
        np.copyto(a, 1.0 - u, where=small)
        np.copyto(b, np.broadcast_to(u, b.shape), where=small)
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
    # rotations and positions are independent: on two threads (numpy, LAPACK and the sparse product
    # release the GIL)
    jobs = [lambda: sample_rotations(motion.rotations, src, method, w),
            lambda: sample_positions(motion.positions, src, w)]
    rot, pos = _run(jobs, src.size * (motion.rotations.shape[1] * 4 + motion.positions.shape[1] * 3))
    return Motion(motion.skeleton, rot, pos, motion.frame_time if frame_time is None else frame_time)

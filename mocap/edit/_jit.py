"""Compiled (numba) kernels of the editing filters: the per-sample work around the row filter, fused and
reading / writing the motion's own (frames, joints, 4) layout, so no transposes of the whole take.

- ``gather_rotations``: (F, J, 4) -> (j, 4, F) rows of the chosen joints, made hemisphere-continuous on the
  way (the sign of each frame flipped where its dot with the previous original frame is negative, as
  ``_kernels.continuous``), with a flag per joint for "not constant".
- ``log_rows``: rotation vectors ``log(m^-1 q)`` (j, 3, F) around the local mean m (a zero mean becomes the
  identity, in place), and the largest squared residual per joint.
- ``exp_scatter``: ``m exp(r)`` renormalised, written straight into (F, J, 4) columns (or into any
  strided view, e.g. the frames-last rows the resampling spline wants).
- ``despike_rows`` / ``median_rows``: the Hampel filter and the running median over windows of 3 or 5
  frames, one sorting network per window in registers (the same comparisons as the numpy code:
  bit-identical).

Each kernel handles whole joints or rows, so a thread pool (``_kernels.parallel_map``) shares joint chunks
between cores (``nogil``). No fastmath: strict IEEE arithmetic, the numpy code's operations in the same
order, so results do not depend on the split; loops over frames run in blocks so the strided side of the
(F, J, 4) layout stays in cache. Imported lazily (numba's start-up is paid by commands that filter only).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

_JIT = {"cache": True, "nogil": True, "error_model": "numpy"}
_BLOCK = 256  # frames per block: the block's (F, J, 4) rows (256 x 1.9 kB for 60 joints) stay in L2


@njit(**_JIT)
def gather_rotations(rot, joints, x, moving):
    """x[k] (4, F) = the hemisphere-continuous components of joint ``joints[k]`` of rot (F, J, 4);
    moving[k]: whether any component differs from its first frame."""
    f = rot.shape[0]
    nj = joints.size
    sign = np.ones(nj)
    for k in range(nj):
        moving[k] = False
    for a in range(0, f, _BLOCK):
        b = min(a + _BLOCK, f)
        for k in range(nj):
            j = joints[k]
            s = sign[k]
            mv = moving[k]
            w0, x0, y0, z0 = rot[0, j, 0], rot[0, j, 1], rot[0, j, 2], rot[0, j, 3]
            for t in range(a, b):
                qw, qx, qy, qz = rot[t, j, 0], rot[t, j, 1], rot[t, j, 2], rot[t, j, 3]
                if t > 0:
                    d = (qw * rot[t - 1, j, 0] + qx * rot[t - 1, j, 1] + qy * rot[t - 1, j, 2]
                         + qz * rot[t - 1, j, 3])
                    if d < 0:
                        s = -s
                if qw != w0 or qx != x0 or qy != y0 or qz != z0:
                    mv = True
                x[k, 0, t] = qw * s
                x[k, 1, t] = qx * s
                x[k, 2, t] = qy * s
                x[k, 3, t] = qz * s
            sign[k] = s
            moving[k] = mv


@njit(**_JIT)
def log_rows(m, q, r, big):
    """r (j, 3, F) = log(m^-1 q) (angle in [0, pi]) of (j, 4, F) quaternions m (any non-zero length; a zero
    one is set to the identity) and unit q; big[k] = the largest |r|^2 of joint k. ``_kernels.log_residual``
    term for term."""
    nj, _, f = q.shape
    for k in range(nj):
        top = 0.0
        for t in range(f):
            mw, mx, my, mz = m[k, 0, t], m[k, 1, t], m[k, 2, t], m[k, 3, t]
            if mw * mw + mx * mx + my * my + mz * mz == 0:
                mw, mx, my, mz = 1.0, 0.0, 0.0, 0.0
                m[k, 0, t] = 1.0
            qw, qx, qy, qz = q[k, 0, t], q[k, 1, t], q[k, 2, t], q[k, 3, t]
            w = mw * qw + mx * qx + my * qy + mz * qz
            vx = mw * qx - qw * mx - my * qz + mz * qy
            vy = mw * qy - qw * my - mz * qx + mx * qz
            vz = mw * qz - qw * mz - mx * qy + my * qx
            s2 = vx * vx + vy * vy + vz * vz
            s = math.sqrt(s2)
            aw = abs(w)
            if s < 1e-3 * aw:  # 2 atan2(s, |w|) / s by its series below 2e-3 rad
                x2 = s2 / (aw * aw)
                g = (1.0 - x2 / 3.0 + x2 * x2 / 5.0) / aw
            else:
                g = math.atan2(s, aw) / s
            g = 2.0 * math.copysign(g, w)
            vx *= g
            vy *= g
            vz *= g
            r[k, 0, t] = vx
            r[k, 1, t] = vy
            r[k, 2, t] = vz
            n2 = vx * vx + vy * vy + vz * vz
            if n2 > top:
                top = n2
        big[k] = top


@njit(**_JIT)
def exp_scatter(m, r, out, joints):
    """out[t, joints[k], :] = m exp(r) renormalised, for (j, 4, F) quaternions m and (j, 3, F) rotation
    vectors r; ``out`` (F, J, 4) any strides. ``_kernels.apply_residual`` term for term (the cosine by
    ``cos`` above 1.5 rad per sample rather than per piece)."""
    nj, _, f = r.shape
    for a in range(0, f, _BLOCK):
        b = min(a + _BLOCK, f)
        for k in range(nj):
            j = joints[k]
            for t in range(a, b):
                rx, ry, rz = r[k, 0, t], r[k, 1, t], r[k, 2, t]
                t2 = rx * rx + ry * ry + rz * rz
                half = math.sqrt(t2) * 0.5
                if half < 5e-4:
                    g = 0.5 - t2 / 48.0 + t2 * t2 / 3840.0
                    c = 1.0 - t2 / 8.0 + t2 * t2 / 384.0
                else:
                    sh = math.sin(half)
                    g = sh / (2.0 * half)
                    # the cosine from the sine where that is accurate (to ~1e-14 below 1.5 rad): cheaper
                    c = math.sqrt(max(1.0 - sh * sh, 0.0)) if half <= 1.5 else math.cos(half)
                ex, ey, ez = rx * g, ry * g, rz * g
                mw, mx, my, mz = m[k, 0, t], m[k, 1, t], m[k, 2, t], m[k, 3, t]
                ow = mw * c - mx * ex - my * ey - mz * ez
                ox = mw * ex + mx * c + my * ez - mz * ey
                oy = mw * ey - mx * ez + my * c + mz * ex
                oz = mw * ez + mx * ey - my * ex + mz * c
                _store_unit(out, t, j, ow, ox, oy, oz)


@njit(**_JIT)
def _store_unit(out, t, j, w, x, y, z):
    """out[t, j] = (w, x, y, z) / |(w, x, y, z)|: a quaternion written renormalised."""
    n = math.sqrt(w * w + x * x + y * y + z * z)
    out[t, j, 0] = w / n
    out[t, j, 1] = x / n
    out[t, j, 2] = y / n
    out[t, j, 3] = z / n


@njit(**_JIT)
def _mn(a, b):
    return b if b < a else a  # np.minimum for numbers: either of two equal values is the value


@njit(**_JIT)
def _mx(a, b):
    return b if b > a else a


@njit(**_JIT)
def _sorted5(v0, v1, v2, v3, v4):
    """Knuth's 9-comparator network (``signals._SORT_NETWORK[5]``)."""
    v0, v1 = _mn(v0, v1), _mx(v0, v1)
    v3, v4 = _mn(v3, v4), _mx(v3, v4)
    v2, v4 = _mn(v2, v4), _mx(v2, v4)
    v2, v3 = _mn(v2, v3), _mx(v2, v3)
    v0, v3 = _mn(v0, v3), _mx(v0, v3)
    v0, v2 = _mn(v0, v2), _mx(v0, v2)
    v1, v4 = _mn(v1, v4), _mx(v1, v4)
    v1, v3 = _mn(v1, v3), _mx(v1, v3)
    v1, v2 = _mn(v1, v2), _mx(v1, v2)
    return v0, v1, v2, v3, v4


@njit(**_JIT)
def despike_rows(xp, w, scale, out):
    """out (C, n) = the Hampel filter of the rows of xp (C, n + w - 1) (already extended by w // 2 samples
    of point reflection at each end), windows of w = 3 or 5 frames, ``scale`` = threshold x 1.4826:
    ``signals._despike_sorted`` comparison for comparison."""
    c, n = out.shape
    h = w // 2
    for i in range(c):
        for t in range(n):
            if w == 5:
                s0, s1, s2, s3, s4 = _sorted5(xp[i, t], xp[i, t + 1], xp[i, t + 2], xp[i, t + 3],
                                              xp[i, t + 4])
                med = s2
                a = _mn(_mx(med - s1, s3 - med), _mn(med - s0, s4 - med))
            else:
                s0, s1 = _mn(xp[i, t], xp[i, t + 1]), _mx(xp[i, t], xp[i, t + 1])
                s1, s2 = _mn(s1, xp[i, t + 2]), _mx(s1, xp[i, t + 2])
                s0, s1 = _mn(s0, s1), _mx(s0, s1)
                med = s1
                a = _mn(med - s0, s2 - med)
            a *= scale
            centre = xp[i, t + h]
            d = abs(centre - med)
            out[i, t] = med if (d > a and d > 0) else centre


@njit(**_JIT)
def median_rows(xp, w, out):
    """out (C, n) = the running median of windows of w = 3 or 5 frames of the rows of xp (C, n + w - 1)."""
    c, n = out.shape
    for i in range(c):
        for t in range(n):
            if w == 5:
                out[i, t] = _sorted5(xp[i, t], xp[i, t + 1], xp[i, t + 2], xp[i, t + 3], xp[i, t + 4])[2]
            else:
                a, b, e = xp[i, t], xp[i, t + 1], xp[i, t + 2]
                out[i, t] = _mx(_mn(a, b), _mn(_mx(a, b), e))


@njit(**_JIT)
def _sweep(b, d, e):
    """b (n, c) = A^-1 b for A = L D L^T (``dpttrf``'s d, e), every column at once: LAPACK's ``dptts2``
    operation for operation, the columns (contiguous) in the inner loop so it vectorises."""
    n, c = b.shape
    for t in range(1, n):
        g = e[t - 1]
        for r in range(c):
            b[t, r] = b[t, r] - b[t - 1, r] * g
    dn = d[n - 1]
    for r in range(c):
        b[n - 1, r] = b[n - 1, r] / dn
    for t in range(n - 2, -1, -1):
        g = e[t]
        dt = d[t]
        for r in range(c):
            b[t, r] = b[t, r] / dt - b[t + 1, r] * g


_SOLVE_BLOCK = 8  # columns solved together: one cache line of each frame's coefficients


@njit(**_JIT)
def spline_solve(rows, cols, pad, d, e, coef):
    """coef[:, cols[r]] (n = F + 2 pad values) = the interpolating cubic B-spline coefficients of row r of
    rows (c, F): the row extended by ``pad`` samples of point reflection at both ends, then the LDL^T
    factors (d, e) of ``dpttrf`` applied as LAPACK's ``dptts2`` does. Rows go in groups of 8 through a
    frames-first buffer (n, 8), so the sweeps vectorise across rows and the store into coef (n, C), the
    layout the sparse sampling matrix wants, is one short run per frame: no transposes."""
    c, f = rows.shape
    n = f + 2 * pad
    buf = np.empty((n, _SOLVE_BLOCK))
    for r0 in range(0, c, _SOLVE_BLOCK):
        w = min(_SOLVE_BLOCK, c - r0)
        b = buf[:, :w] if w < _SOLVE_BLOCK else buf
        if rows.strides[1] == rows.itemsize:  # rows contiguous: one row at a time
            for r in range(w):
                for t in range(f):
                    b[pad + t, r] = rows[r0 + r, t]
        else:  # a frames-first array's transpose: one frame at a time
            for t in range(f):
                for r in range(w):
                    b[pad + t, r] = rows[r0 + r, t]
        for r in range(w):
            x0 = rows[r0 + r, 0]
            x1 = rows[r0 + r, f - 1]
            for t in range(pad):
                b[t, r] = 2.0 * x0 - rows[r0 + r, pad - t]
            for t in range(pad + f, n):
                b[t, r] = 2.0 * x1 - rows[r0 + r, 2 * f + pad - 2 - t]
        if w == _SOLVE_BLOCK:
            _sweep(buf, d, e)
        else:
            b = np.ascontiguousarray(b)
            _sweep(b, d, e)
        for t in range(n):
            for r in range(w):
                coef[t, cols[r0 + r]] = b[t, r]


_LANES = 4  # rows of a box pass side by side (_box4 is written out for 4): independent sums hide latency


@njit(**_JIT)
def _box4(src, ext, dst, w):
    """dst (n, 4) = the running means over w samples of the 4 columns of src (n, 4), as
    ``scipy.ndimage.uniform_filter1d(mode="nearest")``: window [i - w // 2, i + w - 1 - w // 2], the sum
    updated incrementally (by a multiplication by 1 / w: ~1e-15 of scipy's)."""
    f = src.shape[0]
    s1 = w // 2
    for t in range(f + w - 1):
        k = min(max(t - s1, 0), f - 1)
        for lane in range(_LANES):
            ext[t, lane] = src[k, lane]
    iw = 1.0 / w
    t0 = t1 = t2 = t3 = 0.0  # the four running sums in registers
    for t in range(w):
        t0 += ext[t, 0]
        t1 += ext[t, 1]
        t2 += ext[t, 2]
        t3 += ext[t, 3]
    t0 *= iw
    t1 *= iw
    t2 *= iw
    t3 *= iw
    dst[0, 0], dst[0, 1], dst[0, 2], dst[0, 3] = t0, t1, t2, t3
    for t in range(1, f):
        t0 += (ext[t + w - 1, 0] - ext[t - 1, 0]) * iw
        t1 += (ext[t + w - 1, 1] - ext[t - 1, 1]) * iw
        t2 += (ext[t + w - 1, 2] - ext[t - 1, 2]) * iw
        t3 += (ext[t + w - 1, 3] - ext[t - 1, 3]) * iw
        dst[t, 0], dst[t, 1], dst[t, 2], dst[t, 3] = t0, t1, t2, t3


@njit(**_JIT)
def box3_rows(x, w, out):
    """out (R, F) = three running means of w samples (``filters._box3``) of the rows of x (R, F), four
    rows at a time through frames-first buffers."""
    r, f = x.shape
    ext = np.empty((f + w - 1, _LANES))
    a = np.empty((f, _LANES))
    b = np.empty((f, _LANES))
    for i0 in range(0, r, _LANES):
        n = min(_LANES, r - i0)
        for t in range(f):
            for lane in range(_LANES):
                a[t, lane] = x[i0 + min(lane, n - 1), t]
        _box4(a, ext, b, w)
        _box4(b, ext, a, w)
        _box4(a, ext, b, w)
        for lane in range(n):
            for t in range(f):
                out[i0 + lane, t] = b[t, lane]


@njit(**_JIT)
def spline_eval(coef, start, wts, out, quat):
    """out[k] = the cubic B-spline at output frame k: sum over i < 4 of wts[k, i] coef[start[k] + i] (the
    rows of ``interpolate.cubic_matrix``, in its order), for out (K, C) and coef (n, C); ``quat``: each
    group of 4 channels (a quaternion) renormalised as it is written. Rows k in [0, K): call on slices
    for threads."""
    k_n, c = out.shape
    for k in range(k_n):
        s = start[k]
        w0, w1, w2, w3 = wts[k, 0], wts[k, 1], wts[k, 2], wts[k, 3]
        for j in range(c):
            out[k, j] = w0 * coef[s, j] + w1 * coef[s + 1, j] + w2 * coef[s + 2, j] + w3 * coef[s + 3, j]
        if quat:
            for j in range(0, c, 4):
                n = math.sqrt(out[k, j] * out[k, j] + out[k, j + 1] * out[k, j + 1]
                              + out[k, j + 2] * out[k, j + 2] + out[k, j + 3] * out[k, j + 3])
                for i in range(4):
                    out[k, j + i] /= n


@njit(**_JIT)
def slerp_eval(q, cell, u, om, inv_sin, out):
    """out[k] (J, 4) = the slerp, renormalised, of hemisphere-aligned unit quaternions q[cell[k]] and
    q[cell[k] + 1] (q (F, J, 4)) at fraction u[k], the arcs ``om`` (F - 1, J) with the inverses of their
    sines ``inv_sin`` (0: below 1e-6 rad, the lerp): ``interpolate._slerp`` term for term."""
    k_n, nj, _ = out.shape
    for k in range(k_n):
        i = cell[k]
        uk = u[k]
        for j in range(nj):
            o = om[i, j]
            s = inv_sin[i, j]
            if s == 0.0:
                a = 1.0 - uk
                b = uk
            else:
                a = math.sin(o * (1.0 - uk)) * s
                b = math.sin(o * uk) * s
            x0 = q[i, j, 0] * a + q[i + 1, j, 0] * b
            x1 = q[i, j, 1] * a + q[i + 1, j, 1] * b
            x2 = q[i, j, 2] * a + q[i + 1, j, 2] * b
            x3 = q[i, j, 3] * a + q[i + 1, j, 3] * b
            _store_unit(out, k, j, x0, x1, x2, x3)


@njit(**_JIT)
def spline_solve_eval(rows, pad, d, e, start, wts, out, cols, quat, b):
    """``spline_solve`` then ``spline_eval`` for the channels ``cols`` of out (K, C) only, without the whole
    take's coefficients: the rows (c, F) are solved in a (n, c) buffer and sampled from it straight into
    their output columns (``quat``: rows in groups of 4, a quaternion's components, renormalised). The
    same arithmetic as the two kernels in turn: the same results bit for bit. ``b``: the (n, c) work space
    (C-contiguous; reused between chunks by the caller, so its pages are faulted in once)."""
    c, f = rows.shape
    n = f + 2 * pad
    for r in range(c):
        x0 = rows[r, 0]
        x1 = rows[r, f - 1]
        for t in range(pad):
            b[t, r] = 2.0 * x0 - rows[r, pad - t]
        for t in range(f):
            b[pad + t, r] = rows[r, t]
        for t in range(pad + f, n):
            b[t, r] = 2.0 * x1 - rows[r, 2 * f + pad - 2 - t]
    _sweep(b, d, e)
    k_n = out.shape[0]
    v = np.empty(c)
    for k in range(k_n):
        s = start[k]
        w0, w1, w2, w3 = wts[k, 0], wts[k, 1], wts[k, 2], wts[k, 3]
        for r in range(c):
            v[r] = w0 * b[s, r] + w1 * b[s + 1, r] + w2 * b[s + 2, r] + w3 * b[s + 3, r]
        if quat:
            for r in range(0, c, 4):
                nn = math.sqrt(v[r] * v[r] + v[r + 1] * v[r + 1] + v[r + 2] * v[r + 2] + v[r + 3] * v[r + 3])
                for i in range(4):
                    v[r + i] /= nn
        for r in range(c):
            out[k, cols[r]] = v[r]


@njit(**_JIT)
def gather_runs(x, s, n, c, reach, rows):
    """rows (R, 3, T) = marker runs of x (F, M, 3) (run r: frames s[r] .. s[r] + n[r] - 1 of marker c[r])
    laid out as ``mocap.edit.markers._filter_rows`` does: from offset 2 reach the run, odd reflection about
    its first / last frame for ``reach`` frames each side, its end values of the reflection beyond."""
    width = rows.shape[2]
    o = 2 * reach
    for r in range(s.size):
        a, m, col = s[r], n[r], c[r]
        for k in range(3):
            x0, x1 = x[a, col, k], x[a + m - 1, col, k]
            for t in range(width):
                v = t - o
                if v < 0:
                    rows[r, k, t] = 2.0 * x0 - x[a + min(-v, reach), col, k]
                elif v < m:
                    rows[r, k, t] = x[a + v, col, k]
                else:
                    rows[r, k, t] = 2.0 * x1 - x[a + m - 1 - min(v - (m - 1), reach), col, k]


@njit(**_JIT)
def scatter_runs(rows, s, n, c, reach, x):
    """x[frames of run r, c[r]] = rows[r, :, 2 reach:2 reach + n[r]] (the inverse of ``gather_runs``)."""
    o = 2 * reach
    for r in range(s.size):
        a, m, col = s[r], n[r], c[r]
        for v in range(m):
            for k in range(3):
                x[a + v, col, k] = rows[r, k, o + v]

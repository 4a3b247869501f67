"""Compiled (numba) kernels of `mocap.reconstruct.triangulation`, the numpy code's arithmetic term for term.

Each kernel works on a range of rows (``lo``, ``hi``) so that threads can share the work (``nogil``), and
within it on blocks small enough for the CPU caches, laid out so that LLVM vectorises the arithmetic
across points (AVX2 / AVX-512: 4-8 points per instruction): the views of a block are gathered once into
(C, B) arrays, and every step is a loop over the block's points, one camera at a time, without branches.
The rare points that drop an outlier view are re-solved one at a time. Measured on the development machine
(Zen 4): the undistortion loop runs 5.8x faster vectorised than point by point; the whole block kernel
1.6x faster than `triangulate_rows` (point by point, only the views seen) at 5 views of 8 cameras.

Camera parameters come as ``par`` (C, 10): fx, skew, cx, fy, cy, k1, k2, p1, p2, k3; ``R`` (C, 3, 3) and
``t`` (C, 3), world to camera. Kernels return 0, or 1 + the first row whose index is out of range.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

# no fastmath: strict IEEE arithmetic, so that a point's result does not depend on whether it fell in a
# vectorised loop body or its scalar remainder (FMA contraction differs): bit-identical whatever the block
# and thread split; and NaN / inf carry meaning here (failed points, views behind a camera)
_JIT = {"cache": True, "nogil": True, "error_model": "numpy"}


_POINT_BLOCK = 256  # points per block: ~100 KB of (C, B) arrays for 8 cameras, in L2
_ROW_BLOCK = 2048  # detections per undistortion block


@njit(**_JIT)
def _newton_step(x, y, xd, yd, k1, k2, p1, p2, k3):
    """One Newton step on the distortion (camera_model.undistort_points): (x, y, step size)."""
    r2 = x * x + y * y
    radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
    drad = k1 + r2 * (2.0 * k2 + 3.0 * k3 * r2)
    fx_ = x * radial + 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x) - xd
    fy_ = y * radial + p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y - yd
    jxx = radial + 2.0 * x * x * drad + 2.0 * p1 * y + 6.0 * p2 * x
    jxy = 2.0 * x * y * drad + 2.0 * p1 * x + 2.0 * p2 * y
    jyy = radial + 2.0 * y * y * drad + 6.0 * p1 * y + 2.0 * p2 * x
    det = jxx * jyy - jxy * jxy
    det = det if abs(det) >= 1e-12 else 1e-12
    idet = 1.0 / det
    dx = (jyy * fx_ - jxy * fy_) * idet
    dy = (jxx * fy_ - jxy * fx_) * idet
    adx, ady = abs(dx), abs(dy)
    return x - dx, y - dy, adx if adx > ady else ady


@njit(**_JIT)
def _newton3(xs, ys, ox, oy, st, a, b, p):
    """Three Newton steps for xs[a:b], ys[a:b] (raw pixels of one camera, parameters p (10,)): ox, oy
    normalised undistorted, st the last step's size. Vectorised."""
    fx, s, cx, fy, cy = p[0], p[1], p[2], p[3], p[4]
    k1, k2, p1, p2, k3 = p[5], p[6], p[7], p[8], p[9]
    ifx = 1.0 / fx
    ify = 1.0 / fy
    for j in range(a, b):
        yd = (ys[j] - cy) * ify
        xd = (xs[j] - cx - s * yd) * ifx
        x, y, _ = _newton_step(xd, yd, xd, yd, k1, k2, p1, p2, k3)
        x, y, _ = _newton_step(x, y, xd, yd, k1, k2, p1, p2, k3)
        x, y, e = _newton_step(x, y, xd, yd, k1, k2, p1, p2, k3)
        ox[j] = x
        oy[j] = y
        st[j] = e


@njit(**_JIT)
def undistort_rows(xy, cam, par, out, tol, max_iter, lo, hi):
    """out[n] (normalised undistorted) of raw pixels xy[n] (camera cam[n]) for lo <= n < hi: three Newton
    steps on the distortion started at the distorted point (vectorised, per camera within blocks of rows),
    then, for the few whose last step was not below ``tol`` (their error is then of the order of its
    square), more steps one at a time until one is, at most ``max_iter`` in all."""
    C = par.shape[0]
    B = _ROW_BLOCK
    perm = np.empty(B, np.int64)
    xs = np.empty(B)
    ys = np.empty(B)
    ox = np.empty(B)
    oy = np.empty(B)
    st = np.empty(B)
    start = np.empty(C + 1, np.int64)
    pos = np.empty(C, np.int64)
    for n in range(lo, hi):
        if cam[n] < 0 or cam[n] >= C:
            return n + 1
    for b0 in range(lo, hi, B):
        nb = min(B, hi - b0)
        start[:] = 0
        for n in range(b0, b0 + nb):  # a counting sort of the block by camera
            start[cam[n] + 1] += 1
        for c in range(C):
            start[c + 1] += start[c]
            pos[c] = start[c]
        for n in range(b0, b0 + nb):
            c = cam[n]
            j = pos[c]
            pos[c] = j + 1
            perm[j] = n
            xs[j] = xy[n, 0]
            ys[j] = xy[n, 1]
        for c in range(C):
            if start[c + 1] > start[c]:
                _newton3(xs, ys, ox, oy, st, start[c], start[c + 1], par[c])
        for j in range(nb):
            n = perm[j]
            x, y = ox[j], oy[j]
            if st[j] >= tol:  # not converged yet (NaN: no use going on)
                c = cam[n]
                fx, s, cx, fy, cy = par[c, 0], par[c, 1], par[c, 2], par[c, 3], par[c, 4]
                yd = (xy[n, 1] - cy) / fy
                xd = (xy[n, 0] - cx - s * yd) / fx
                k1, k2, p1, p2, k3 = par[c, 5], par[c, 6], par[c, 7], par[c, 8], par[c, 9]
                for _ in range(max_iter - 3):
                    x, y, e = _newton_step(x, y, xd, yd, k1, k2, p1, p2, k3)
                    if not e >= tol:
                        break
            out[n, 0] = x
            out[n, 1] = y
    return 0


@njit(**_JIT)
def _max6(a, b, c, d, e, f):
    m = a if a > b else b
    m = m if m > c else c
    m = m if m > d else d
    m = m if m > e else e
    return m if m > f else f


@njit(**_JIT)
def _solve3(a, b, c, d, e, f, r0, r1, r2):
    """The symmetric system [[a b c] [b d e] [c e f]] x = r by cofactors; NaN where (nearly) singular."""
    A = d * f - e * e
    B = c * e - b * f
    C = b * e - c * d
    D = a * f - c * c
    E = b * c - a * e
    F = a * d - b * b
    det = a * A + b * B + c * C
    m = _max6(abs(a), abs(b), abs(c), abs(d), abs(e), abs(f))
    m = m if m > 1e-300 else 1e-300
    inv = 1.0 / det if abs(det) > 1e-12 * (m * m * m) else np.nan
    return ((A * r0 + B * r1 + C * r2) * inv, (B * r0 + D * r1 + E * r2) * inv,
            (C * r0 + E * r1 + F * r2) * inv)


# ---- one point at a time (the outlier re-solves, and sparse views: few of many cameras)

@njit(**_JIT)
def _solve_point(k, cs, xs, ys, w, R, t, par, iterations):
    """Linear least squares then ``iterations`` Gauss-Newton steps for one point from its views j < k with
    w[j] (camera cs[j], normalised coordinates xs[j], ys[j])."""
    a = b = c = d = e = f = r0 = r1 = r2 = 0.0
    for j in range(k):
        if not w[j]:
            continue
        q = cs[j]
        x, y = xs[j], ys[j]
        # x (R2 X + t2) = R0 X + t0 and y (R2 X + t2) = R1 X + t1
        a0 = x * R[q, 2, 0] - R[q, 0, 0]
        a1 = x * R[q, 2, 1] - R[q, 0, 1]
        a2 = x * R[q, 2, 2] - R[q, 0, 2]
        ra = t[q, 0] - x * t[q, 2]
        b0 = y * R[q, 2, 0] - R[q, 1, 0]
        b1 = y * R[q, 2, 1] - R[q, 1, 1]
        b2 = y * R[q, 2, 2] - R[q, 1, 2]
        rb = t[q, 1] - y * t[q, 2]
        a += a0 * a0 + b0 * b0
        b += a0 * a1 + b0 * b1
        c += a0 * a2 + b0 * b2
        d += a1 * a1 + b1 * b1
        e += a1 * a2 + b1 * b2
        f += a2 * a2 + b2 * b2
        r0 += a0 * ra + b0 * rb
        r1 += a1 * ra + b1 * rb
        r2 += a2 * ra + b2 * rb
    X0, X1, X2 = _solve3(a, b, c, d, e, f, r0, r1, r2)
    for _ in range(iterations):
        a = b = c = d = e = f = r0 = r1 = r2 = 0.0
        for j in range(k):
            if not w[j]:
                continue
            q = cs[j]
            xc = R[q, 0, 0] * X0 + R[q, 0, 1] * X1 + R[q, 0, 2] * X2 + t[q, 0]
            yc = R[q, 1, 0] * X0 + R[q, 1, 1] * X1 + R[q, 1, 2] * X2 + t[q, 1]
            zc = R[q, 2, 0] * X0 + R[q, 2, 1] * X1 + R[q, 2, 2] * X2 + t[q, 2]
            zs = zc if abs(zc) > 1e-9 else 1e-9
            iz = 1.0 / zs
            u = xc * iz
            v = yc * iz
            fx, fy = par[q, 0], par[q, 3]
            s0 = fx * iz
            s1 = fy * iz
            a0 = (R[q, 0, 0] - u * R[q, 2, 0]) * s0
            a1 = (R[q, 0, 1] - u * R[q, 2, 1]) * s0
            a2 = (R[q, 0, 2] - u * R[q, 2, 2]) * s0
            b0 = (R[q, 1, 0] - v * R[q, 2, 0]) * s1
            b1 = (R[q, 1, 1] - v * R[q, 2, 1]) * s1
            b2 = (R[q, 1, 2] - v * R[q, 2, 2]) * s1
            ea = (u - xs[j]) * fx
            eb = (v - ys[j]) * fy
            a += a0 * a0 + b0 * b0
            b += a0 * a1 + b0 * b1
            c += a0 * a2 + b0 * b2
            d += a1 * a1 + b1 * b1
            e += a1 * a2 + b1 * b2
            f += a2 * a2 + b2 * b2
            r0 += a0 * ea + b0 * eb
            r1 += a1 * ea + b1 * eb
            r2 += a2 * ea + b2 * eb
        s0_, s1_, s2_ = _solve3(a, b, c, d, e, f, r0, r1, r2)
        X0 = X0 - s0_ if abs(s0_) < np.inf else X0
        X1 = X1 - s1_ if abs(s1_) < np.inf else X1
        X2 = X2 - s2_ if abs(s2_) < np.inf else X2
    return X0, X1, X2


@njit(**_JIT)
def _pixel_error(q, X0, X1, X2, u_obs, v_obs, R, t, par):
    """Raw-pixel distance between an observation in camera q and the projection of X through the full
    distortion model; inf behind the camera."""
    xc = R[q, 0, 0] * X0 + R[q, 0, 1] * X1 + R[q, 0, 2] * X2 + t[q, 0]
    yc = R[q, 1, 0] * X0 + R[q, 1, 1] * X1 + R[q, 1, 2] * X2 + t[q, 1]
    zc = R[q, 2, 0] * X0 + R[q, 2, 1] * X1 + R[q, 2, 2] * X2 + t[q, 2]
    zs = zc if zc > 1e-9 else 1e-9
    iz = 1.0 / zs
    x = xc * iz
    y = yc * iz
    k1, k2, p1, p2, k3 = par[q, 5], par[q, 6], par[q, 7], par[q, 8], par[q, 9]
    r2 = x * x + y * y
    radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
    xy2 = 2.0 * x * y
    xd = x * radial + p1 * xy2 + p2 * (r2 + 2.0 * x * x)
    yd = y * radial + p1 * (r2 + 2.0 * y * y) + p2 * xy2
    du = par[q, 0] * xd + par[q, 1] * yd + par[q, 2] - u_obs
    dv = par[q, 3] * yd + par[q, 4] - v_obs
    return math.sqrt(du * du + dv * dv) if zc > 1e-9 else np.inf


@njit(**_JIT)
def _worst(k, w, err):
    """The first view j < k with w[j] of largest error (numpy's argmax: a NaN wins), -1 if a NaN or none."""
    worst = -1
    ew = -1.0
    for j in range(k):
        if w[j]:
            ej = err[j]
            if ej != ej:
                return -1
            if ej > ew:
                ew = ej
                worst = j
    return worst


@njit(**_JIT)
def _drop_outliers(k, cs, xs, ys, us, vs, w, err, n, X0, X1, X2, R, t, par, iterations, outlier_px,
                   min_cameras, rounds):
    """Up to ``rounds`` times: the worst used view dropped (w[j] = False) where it is off by more than
    ``outlier_px`` and more than ``min_cameras`` views are used, and the point re-solved; err updated.
    Returns (n used, X)."""
    for _ in range(rounds):
        j = _worst(k, w, err)
        if j < 0 or not (err[j] > outlier_px and n > min_cameras):
            break
        w[j] = False
        n -= 1
        X0, X1, X2 = _solve_point(k, cs, xs, ys, w, R, t, par, iterations)
        for i in range(k):
            err[i] = _pixel_error(cs[i], X0, X1, X2, us[i], vs[i], R, t, par)
    return n, X0, X1, X2


@njit(**_JIT)
def _write_point(p, k, cs, w, err, n, X0, X1, X2, V, X, residual, ncam, used, error, views):
    """The outputs of point p from its k views (cs, w, err), n used."""
    C = V.shape[1]
    for q in range(C):
        used[p, q] = False
        error[p, q] = np.nan
        views[p, q] = -1
    ss = 0.0
    for j in range(k):
        error[p, cs[j]] = err[j]
        if w[j]:
            ss += err[j] * err[j]
    res = math.sqrt(ss / n) if n > 0 else np.nan
    if n < 2 or not (abs(X0) < np.inf and abs(X1) < np.inf and abs(X2) < np.inf and res < np.inf):
        X[p, 0] = X[p, 1] = X[p, 2] = np.nan
        residual[p] = np.nan
        ncam[p] = 0
    else:
        X[p, 0], X[p, 1], X[p, 2] = X0, X1, X2
        residual[p] = res
        ncam[p] = n
        for j in range(k):
            if w[j]:
                used[p, cs[j]] = True
                views[p, cs[j]] = V[p, cs[j]]


@njit(**_JIT)
def triangulate_rows(xn, xy, V, R, t, par, iterations, outlier_px, min_cameras, max_drops,
                     X, residual, ncam, used, error, views, lo, hi):
    """Points lo <= p < hi of views V (P, C) (rows of the flat xn (N, 2) normalised and xy (N, 2) raw pixel
    arrays; -1: not seen), one point at a time: linear least squares, Gauss-Newton, then up to
    ``max_drops`` times the worst view dropped where it is off by more than ``outlier_px`` and more than
    ``min_cameras`` cameras are used. Writes X (P, 3), residual (P,), ncam (P,), used (P, C), error (P, C)
    (NaN where not seen) and views (P, C) (V where used, else -1)."""
    C = V.shape[1]
    N = min(xn.shape[0], xy.shape[0])
    cs = np.empty(C, np.int64)
    xs = np.empty(C)
    ys = np.empty(C)
    us = np.empty(C)
    vs = np.empty(C)
    w = np.empty(C, np.bool_)
    err = np.empty(C)
    for p in range(lo, hi):
        k = 0
        for q in range(C):
            i = V[p, q]
            if i >= N:
                return p + 1
            if i >= 0:
                cs[k] = q
                xs[k] = xn[i, 0]
                ys[k] = xn[i, 1]
                us[k] = xy[i, 0]
                vs[k] = xy[i, 1]
                w[k] = True
                k += 1
        X0, X1, X2 = _solve_point(k, cs, xs, ys, w, R, t, par, iterations)
        for j in range(k):
            err[j] = _pixel_error(cs[j], X0, X1, X2, us[j], vs[j], R, t, par)
        n, X0, X1, X2 = _drop_outliers(k, cs, xs, ys, us, vs, w, err, k, X0, X1, X2, R, t, par, iterations,
                                       outlier_px, min_cameras, max_drops)
        _write_point(p, k, cs, w, err, n, X0, X1, X2, V, X, residual, ncam, used, error, views)
    return 0


# ---- blocks of points, vectorised across them (every camera of every point: best where most are seen)

@njit(**_JIT)
def _linear_block(nb, gx, gy, gw, R, t, acc):
    """acc (9, B): the normal equations (6 entries of M, then r) of the linear system of each point."""
    for i in range(9):
        a = acc[i]
        for p in range(nb):
            a[p] = 0.0
    m00, m01, m02, m11, m12, m22, r0, r1, r2 = (acc[0], acc[1], acc[2], acc[3], acc[4], acc[5], acc[6],
                                                acc[7], acc[8])
    for c in range(gx.shape[0]):
        x, y, w = gx[c], gy[c], gw[c]
        R00, R01, R02 = R[c, 0, 0], R[c, 0, 1], R[c, 0, 2]
        R10, R11, R12 = R[c, 1, 0], R[c, 1, 1], R[c, 1, 2]
        R20, R21, R22 = R[c, 2, 0], R[c, 2, 1], R[c, 2, 2]
        t0, t1, t2 = t[c, 0], t[c, 1], t[c, 2]
        for p in range(nb):
            xp, yp, wp = x[p], y[p], w[p]
            a0 = (xp * R20 - R00) * wp
            a1 = (xp * R21 - R01) * wp
            a2 = (xp * R22 - R02) * wp
            ra = (t0 - xp * t2) * wp
            b0 = (yp * R20 - R10) * wp
            b1 = (yp * R21 - R11) * wp
            b2 = (yp * R22 - R12) * wp
            rb = (t1 - yp * t2) * wp
            m00[p] += a0 * a0 + b0 * b0
            m01[p] += a0 * a1 + b0 * b1
            m02[p] += a0 * a2 + b0 * b2
            m11[p] += a1 * a1 + b1 * b1
            m12[p] += a1 * a2 + b1 * b2
            m22[p] += a2 * a2 + b2 * b2
            r0[p] += a0 * ra + b0 * rb
            r1[p] += a1 * ra + b1 * rb
            r2[p] += a2 * ra + b2 * rb


@njit(**_JIT)
def _gn_block(nb, gx, gy, gw, R, t, par, X0, X1, X2, acc):
    """acc (9, B): the Gauss-Newton normal equations at X of each point (f-scaled normalised errors)."""
    for i in range(9):
        a = acc[i]
        for p in range(nb):
            a[p] = 0.0
    m00, m01, m02, m11, m12, m22, r0, r1, r2 = (acc[0], acc[1], acc[2], acc[3], acc[4], acc[5], acc[6],
                                                acc[7], acc[8])
    for c in range(gx.shape[0]):
        x, y, w = gx[c], gy[c], gw[c]
        R00, R01, R02 = R[c, 0, 0], R[c, 0, 1], R[c, 0, 2]
        R10, R11, R12 = R[c, 1, 0], R[c, 1, 1], R[c, 1, 2]
        R20, R21, R22 = R[c, 2, 0], R[c, 2, 1], R[c, 2, 2]
        t0, t1, t2 = t[c, 0], t[c, 1], t[c, 2]
        fx, fy = par[c, 0], par[c, 3]
        for p in range(nb):
            P0, P1, P2 = X0[p], X1[p], X2[p]
            xc = R00 * P0 + R01 * P1 + R02 * P2 + t0
            yc = R10 * P0 + R11 * P1 + R12 * P2 + t1
            zc = R20 * P0 + R21 * P1 + R22 * P2 + t2
            zs = zc if abs(zc) > 1e-9 else 1e-9
            iz = 1.0 / zs
            u = xc * iz
            v = yc * iz
            wp = w[p]
            s0 = fx * iz * wp
            s1 = fy * iz * wp
            a0 = (R00 - u * R20) * s0
            a1 = (R01 - u * R21) * s0
            a2 = (R02 - u * R22) * s0
            b0 = (R10 - v * R20) * s1
            b1 = (R11 - v * R21) * s1
            b2 = (R12 - v * R22) * s1
            ea = (u - x[p]) * (fx * wp)
            eb = (v - y[p]) * (fy * wp)
            m00[p] += a0 * a0 + b0 * b0
            m01[p] += a0 * a1 + b0 * b1
            m02[p] += a0 * a2 + b0 * b2
            m11[p] += a1 * a1 + b1 * b1
            m12[p] += a1 * a2 + b1 * b2
            m22[p] += a2 * a2 + b2 * b2
            r0[p] += a0 * ea + b0 * eb
            r1[p] += a1 * ea + b1 * eb
            r2[p] += a2 * ea + b2 * eb


@njit(**_JIT)
def _solve_block(nb, acc, X0, X1, X2, step):
    """X = the solutions of the systems acc (9, B), or with ``step`` X -= them (where finite)."""
    m00, m01, m02, m11, m12, m22, r0, r1, r2 = (acc[0], acc[1], acc[2], acc[3], acc[4], acc[5], acc[6],
                                                acc[7], acc[8])
    for p in range(nb):
        s0, s1, s2 = _solve3(m00[p], m01[p], m02[p], m11[p], m12[p], m22[p], r0[p], r1[p], r2[p])
        if step:
            X0[p] = X0[p] - s0 if abs(s0) < np.inf else X0[p]
            X1[p] = X1[p] - s1 if abs(s1) < np.inf else X1[p]
            X2[p] = X2[p] - s2 if abs(s2) < np.inf else X2[p]
        else:
            X0[p], X1[p], X2[p] = s0, s1, s2


@njit(**_JIT)
def _errors_block(nb, gu, gv, R, t, par, X0, X1, X2, ge):
    """ge (C, B): raw-pixel reprojection error of every camera's view of every point (inf behind it)."""
    for c in range(gu.shape[0]):
        u_obs, v_obs, e = gu[c], gv[c], ge[c]
        R00, R01, R02 = R[c, 0, 0], R[c, 0, 1], R[c, 0, 2]
        R10, R11, R12 = R[c, 1, 0], R[c, 1, 1], R[c, 1, 2]
        R20, R21, R22 = R[c, 2, 0], R[c, 2, 1], R[c, 2, 2]
        t0, t1, t2 = t[c, 0], t[c, 1], t[c, 2]
        fx, s, cx, fy, cy = par[c, 0], par[c, 1], par[c, 2], par[c, 3], par[c, 4]
        k1, k2, p1, p2, k3 = par[c, 5], par[c, 6], par[c, 7], par[c, 8], par[c, 9]
        for p in range(nb):
            P0, P1, P2 = X0[p], X1[p], X2[p]
            xc = R00 * P0 + R01 * P1 + R02 * P2 + t0
            yc = R10 * P0 + R11 * P1 + R12 * P2 + t1
            zc = R20 * P0 + R21 * P1 + R22 * P2 + t2
            zs = zc if zc > 1e-9 else 1e-9
            iz = 1.0 / zs
            x = xc * iz
            y = yc * iz
            r2 = x * x + y * y
            radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
            xy2 = 2.0 * x * y
            xd = x * radial + p1 * xy2 + p2 * (r2 + 2.0 * x * x)
            yd = y * radial + p1 * (r2 + 2.0 * y * y) + p2 * xy2
            du = fx * xd + s * yd + cx - u_obs[p]
            dv = fy * yd + cy - v_obs[p]
            d = math.sqrt(du * du + dv * dv)
            e[p] = d if zc > 1e-9 else np.inf


@njit(**_JIT)
def _undistort_block(nb, gu, gv, gw, par, gx, gy, st, tol, max_iter):
    """gx, gy (C, B): the undistorted normalised coordinates of the raw pixels gu, gv (C, B) (three Newton
    steps, vectorised per camera, then more for the few views not converged; 0 where gw is 0)."""
    for c in range(gu.shape[0]):
        x_c, y_c, w_c, st_c = gx[c], gy[c], gw[c], st[c]
        _newton3(gu[c], gv[c], x_c, y_c, st_c, 0, nb, par[c])
        slow = 0
        for p in range(nb):  # vectorised
            seen = w_c[p] != 0.0
            x_c[p] = x_c[p] if seen else 0.0
            y_c[p] = y_c[p] if seen else 0.0
            slow += seen & (st_c[p] >= tol)
        if slow == 0:
            continue
        fx, s, cx, fy, cy = par[c, 0], par[c, 1], par[c, 2], par[c, 3], par[c, 4]
        k1, k2, p1, p2, k3 = par[c, 5], par[c, 6], par[c, 7], par[c, 8], par[c, 9]
        for p in range(nb):
            if w_c[p] != 0.0 and st_c[p] >= tol:  # not converged yet (NaN: no use going on)
                yd = (gv[c, p] - cy) / fy
                xd = (gu[c, p] - cx - s * yd) / fx
                x, y = x_c[p], y_c[p]
                for _ in range(max_iter - 3):
                    x, y, e = _newton_step(x, y, xd, yd, k1, k2, p1, p2, k3)
                    if not e >= tol:
                        break
                x_c[p], y_c[p] = x, y


@njit(**_JIT)
def triangulate_block_rows(xn, xy, V, R, t, par, iterations, outlier_px, min_cameras, max_drops,
                           X, residual, ncam, used, error, views, lo, hi):
    """`triangulate_rows`, the same arithmetic and results, vectorised across blocks of points. With an
    empty ``xn`` (0, 2) the views are undistorted here (as `undistort_rows` does, from ``xy``)."""
    C = V.shape[1]
    fused = xn.shape[0] == 0
    N = xy.shape[0] if fused else min(xn.shape[0], xy.shape[0])
    B = _POINT_BLOCK
    gx = np.empty((C, B))
    gy = np.empty((C, B))
    gu = np.empty((C, B))
    gv = np.empty((C, B))
    gw = np.empty((C, B))
    ge = np.empty((C, B))
    acc = np.empty((9, B))
    X0 = np.empty(B)
    X1 = np.empty(B)
    X2 = np.empty(B)
    nv = np.empty(B)
    ss = np.empty(B)
    emax = np.empty(B)
    anynan = np.empty(B, np.bool_)
    cs = np.empty(C, np.int64)
    xs = np.empty(C)
    ys = np.empty(C)
    us = np.empty(C)
    vs = np.empty(C)
    w = np.empty(C, np.bool_)
    err = np.empty(C)
    for b0 in range(lo, hi, B):
        nb = min(B, hi - b0)
        for p in range(nb):
            for c in range(C):
                if V[b0 + p, c] >= N:
                    return b0 + p + 1
        for c in range(C):  # gather, without branches (an unseen view reads row 0, and gets zeros)
            u_c, v_c, w_c, x_c, y_c = gu[c], gv[c], gw[c], gx[c], gy[c]
            for p in range(nb):
                i = V[b0 + p, c]
                seen = i >= 0
                r = i if seen else 0
                u_c[p] = xy[r, 0] if seen else 0.0
                v_c[p] = xy[r, 1] if seen else 0.0
                w_c[p] = 1.0 if seen else 0.0
            if not fused:
                for p in range(nb):
                    i = V[b0 + p, c]
                    seen = i >= 0
                    r = i if seen else 0
                    x_c[p] = xn[r, 0] if seen else 0.0
                    y_c[p] = xn[r, 1] if seen else 0.0
        if fused:
            _undistort_block(nb, gu, gv, gw, par, gx, gy, ge, 1e-8, 20)
        _linear_block(nb, gx, gy, gw, R, t, acc)
        _solve_block(nb, acc, X0, X1, X2, False)
        for _ in range(iterations):
            _gn_block(nb, gx, gy, gw, R, t, par, X0, X1, X2, acc)
            _solve_block(nb, acc, X0, X1, X2, True)
        _errors_block(nb, gu, gv, R, t, par, X0, X1, X2, ge)
        # per point over its views: count, sum of squares, the first worst one, NaN (vectorised)
        for p in range(nb):
            nv[p] = 0.0
            ss[p] = 0.0
            emax[p] = -1.0
            anynan[p] = False
        for c in range(C):
            e_c, w_c = ge[c], gw[c]
            for p in range(nb):
                seen = w_c[p] != 0.0
                e = e_c[p]
                nv[p] += w_c[p]
                ss[p] += e * e if seen else 0.0
                anynan[p] |= seen & (e != e)
                emax[p] = e if seen & (e > emax[p]) else emax[p]
        for p in range(nb):
            n = nv[p]
            r = math.sqrt(ss[p] / n) if n > 0.0 else np.nan
            P0, P1, P2 = X0[p], X1[p], X2[p]
            good = (n >= 2.0) & (abs(P0) < np.inf) & (abs(P1) < np.inf) & (abs(P2) < np.inf) & (r < np.inf)
            ss[p] = r if good else np.nan
            X0[p] = P0 if good else np.nan
            X1[p] = P1 if good else np.nan
            X2[p] = P2 if good else np.nan
            nv[p] = n if good else 0.0
            # a point with an outlier view (rare) is re-solved one at a time; it is flagged by emax = inf
            drop = (max_drops > 0) & ~anynan[p] & (emax[p] > outlier_px) & (n > min_cameras)
            emax[p] = np.inf if drop else 0.0
        for p in range(nb):
            q = b0 + p
            if emax[p] != 0.0:
                k = 0
                for c in range(C):
                    if gw[c, p] != 0.0:
                        cs[k] = c
                        xs[k] = gx[c, p]
                        ys[k] = gy[c, p]
                        us[k] = gu[c, p]
                        vs[k] = gv[c, p]
                        w[k] = True
                        err[k] = ge[c, p]
                        k += 1
                # (its first round drops a view, so the point is re-solved: X0[p] is not needed)
                n, P0, P1, P2 = _drop_outliers(k, cs, xs, ys, us, vs, w, err, k, X0[p], X1[p], X2[p], R, t,
                                               par, iterations, outlier_px, min_cameras, max_drops)
                _write_point(q, k, cs, w, err, n, P0, P1, P2, V, X, residual, ncam, used, error, views)
                continue
            X[q, 0], X[q, 1], X[q, 2] = X0[p], X1[p], X2[p]
            residual[q] = ss[p]
            n = int(nv[p])
            ncam[q] = n
            good = n > 0
            for c in range(C):
                seen = gw[c, p] != 0.0
                used[q, c] = seen & good
                error[q, c] = ge[c, p] if seen else np.nan
                views[q, c] = V[q, c] if seen & good else -1
    return 0


@njit(**_JIT)
def label_table(frame, camera, label, n_frames, n_labels, n_cameras, min_cameras, table):
    """Views of every (frame, label) seen by at least ``min_cameras`` cameras: ``table`` (n_frames *
    n_labels * n_cameras,) int64 scratch. Returns (keys (P,) frame * n_labels + label, V (P, C) detection
    rows, -1 where none; the first row of a (frame, label, camera) wins; label -1 skipped), the number of
    views in V, and the first bad row + 1 (0 if none: frame, label or camera out of range)."""
    C = n_cameras
    table[:] = -1
    for n in range(frame.shape[0]):
        lab = label[n]
        if lab < 0:
            continue
        f, c = frame[n], camera[n]
        if f < 0 or f >= n_frames or lab >= n_labels or c < 0 or c >= C:
            return np.empty(0, np.int64), np.empty((0, C), np.int64), 0, n + 1
        s = (f * n_labels + lab) * C + c
        if table[s] < 0:
            table[s] = n
    K = n_frames * n_labels
    P = 0
    for key in range(K):
        cnt = 0
        for c in range(C):
            cnt += table[key * C + c] >= 0
        if cnt >= min_cameras:
            P += 1
    keys = np.empty(P, np.int64)
    V = np.empty((P, C), np.int64)
    P = 0
    views = 0
    for key in range(K):
        cnt = 0
        for c in range(C):
            cnt += table[key * C + c] >= 0
        if cnt >= min_cameras:
            keys[P] = key
            for c in range(C):
                V[P, c] = table[key * C + c]
            P += 1
            views += cnt
    return keys, V, views, 0

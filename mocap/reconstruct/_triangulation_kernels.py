"""Compiled (numba) kernels of `mocap.reconstruct.triangulation`: one pass per detection (undistortion) and
one per point (linear solve, Gauss-Newton, residuals, outlier dropping), each over a range of rows so that
threads can share the work (``nogil``). Imported lazily by `triangulation`, which falls back to its numpy
code where numba is missing. The arithmetic is the numpy code's, term for term.

Camera parameters come as ``par`` (C, 10): fx, skew, cx, fy, cy, k1, k2, p1, p2, k3; ``R`` (C, 3, 3) and
``t`` (C, 3) world to camera.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

_JIT = {"cache": True, "nogil": True, "error_model": "numpy"}


@njit(**_JIT)
def undistort_rows(xy, cam, par, out, tol, max_iter, lo, hi):
    """out[n] (normalised undistorted) of raw pixels xy[n] (camera cam[n]) for lo <= n < hi: Newton's method
    on the distortion, started at the distorted point, until a step is below ``tol`` (the next error is
    then of the order of its square) or after ``max_iter`` steps."""
    for n in range(lo, hi):
        c = cam[n]
        fx, s, cx, fy, cy = par[c, 0], par[c, 1], par[c, 2], par[c, 3], par[c, 4]
        k1, k2, p1, p2, k3 = par[c, 5], par[c, 6], par[c, 7], par[c, 8], par[c, 9]
        yd = (xy[n, 1] - cy) / fy
        xd = (xy[n, 0] - cx - s * yd) / fx
        x, y = xd, yd
        for _ in range(max_iter):
            r2 = x * x + y * y
            radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
            drad = k1 + r2 * (2.0 * k2 + 3.0 * k3 * r2)
            fx_ = x * radial + 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x) - xd
            fy_ = y * radial + p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y - yd
            jxx = radial + 2.0 * x * x * drad + 2.0 * p1 * y + 6.0 * p2 * x
            jxy = 2.0 * x * y * drad + 2.0 * p1 * x + 2.0 * p2 * y
            jyy = radial + 2.0 * y * y * drad + 6.0 * p1 * y + 2.0 * p2 * x
            det = jxx * jyy - jxy * jxy
            if abs(det) < 1e-12:
                det = 1e-12
            dx = (jyy * fx_ - jxy * fy_) / det
            dy = (jxx * fy_ - jxy * fx_) / det
            x -= dx
            y -= dy
            if not (abs(dx) >= tol or abs(dy) >= tol):  # converged (or NaN: no use going on)
                break
        out[n, 0] = x
        out[n, 1] = y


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
    m = max(abs(a), abs(b), abs(c), abs(d), abs(e), abs(f), 1e-300)
    if not abs(det) > 1e-12 * (m * m * m):
        return np.nan, np.nan, np.nan
    inv = 1.0 / det
    return ((A * r0 + B * r1 + C * r2) * inv, (B * r0 + D * r1 + E * r2) * inv,
            (C * r0 + E * r1 + F * r2) * inv)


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
        if math.isfinite(s0_):
            X0 -= s0_
        if math.isfinite(s1_):
            X1 -= s1_
        if math.isfinite(s2_):
            X2 -= s2_
    return X0, X1, X2


@njit(**_JIT)
def _errors(k, cs, us, vs, X0, X1, X2, R, t, par, err):
    """err[j] (j < k): raw-pixel distance between view j's observation (us[j], vs[j]) and the projection
    of X through the full distortion model; inf behind the camera."""
    for j in range(k):
        q = cs[j]
        xc = R[q, 0, 0] * X0 + R[q, 0, 1] * X1 + R[q, 0, 2] * X2 + t[q, 0]
        yc = R[q, 1, 0] * X0 + R[q, 1, 1] * X1 + R[q, 1, 2] * X2 + t[q, 1]
        zc = R[q, 2, 0] * X0 + R[q, 2, 1] * X1 + R[q, 2, 2] * X2 + t[q, 2]
        if not zc > 1e-9:
            err[j] = np.inf
            continue
        iz = 1.0 / zc
        x = xc * iz
        y = yc * iz
        k1, k2, p1, p2, k3 = par[q, 5], par[q, 6], par[q, 7], par[q, 8], par[q, 9]
        r2 = x * x + y * y
        radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
        xy2 = 2.0 * x * y
        xd = x * radial + p1 * xy2 + p2 * (r2 + 2.0 * x * x)
        yd = y * radial + p1 * (r2 + 2.0 * y * y) + p2 * xy2
        du = par[q, 0] * xd + par[q, 1] * yd + par[q, 2] - us[j]
        dv = par[q, 3] * yd + par[q, 4] - vs[j]
        err[j] = math.hypot(du, dv)


@njit(**_JIT)
def triangulate_rows(xn, xy, V, R, t, par, iterations, outlier_px, min_cameras, max_drops,
                     X, residual, ncam, used, error, lo, hi):
    """Points lo <= p < hi of views V (P, C) (rows of the flat xn (N, 2) normalised and xy (N, 2) raw pixel
    arrays; -1: not seen): linear least squares, Gauss-Newton, then up to ``max_drops`` times the worst view
    dropped where it is off by more than ``outlier_px`` and at least ``min_cameras`` cameras remain.
    Writes X (P, 3), residual (P,), ncam (P,), used (P, C), error (P, C) (NaN where not seen)."""
    C = V.shape[1]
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
            used[p, q] = False
            error[p, q] = np.nan
            if i >= 0:
                cs[k] = q
                xs[k] = xn[i, 0]
                ys[k] = xn[i, 1]
                us[k] = xy[i, 0]
                vs[k] = xy[i, 1]
                w[k] = True
                k += 1
        X0, X1, X2 = _solve_point(k, cs, xs, ys, w, R, t, par, iterations)
        _errors(k, cs, us, vs, X0, X1, X2, R, t, par, err)
        n = k
        for _ in range(max_drops):
            # the first worst view (numpy's argmax: a NaN error wins, and then nothing is dropped)
            worst = -1
            ew = -1.0
            for j in range(k):
                if w[j]:
                    ej = err[j]
                    if ej != ej:
                        worst = -1
                        break
                    if ej > ew:
                        ew = ej
                        worst = j
            if worst < 0 or not (ew > outlier_px and n > min_cameras):
                break
            w[worst] = False
            n -= 1
            X0, X1, X2 = _solve_point(k, cs, xs, ys, w, R, t, par, iterations)
            _errors(k, cs, us, vs, X0, X1, X2, R, t, par, err)
        ss = 0.0
        for j in range(k):
            error[p, cs[j]] = err[j]
            if w[j]:
                ss += err[j] * err[j]
        res = math.sqrt(ss / n) if n > 0 else np.nan
        if n < 2 or not (math.isfinite(X0) and math.isfinite(X1) and math.isfinite(X2)
                         and math.isfinite(res)):
            X[p, 0] = X[p, 1] = X[p, 2] = np.nan
            residual[p] = np.nan
            ncam[p] = 0
        else:
            X[p, 0], X[p, 1], X[p, 2] = X0, X1, X2
            residual[p] = res
            ncam[p] = n
            for j in range(k):
                used[p, cs[j]] = w[j]

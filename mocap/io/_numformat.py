"""Vectorised fixed-point formatting of float arrays (the MOTION block of a BVH file).

``'%.6f' % x`` per number, ``np.savetxt`` and ``' '.join(map(...))`` take about a second for the 3.6 million
numbers of a 10,000-frame, 360-channel take; this formatter does the same work with numpy, a chunk of rows
at a time (so temporaries stay in cache and are reused), and gives byte-identical output.

Rounding. Python rounds the *exact* binary value half-to-even, so ``np.rint(x * 10**d)`` is not enough: the
product is itself rounded and can land on the wrong side of a half. Instead ``|x|`` is split into its
integer part ``i`` and fraction ``f = |x| - i`` (both exact), and ``p = fl(f * 10**d)`` (below 10**12) is
rounded with ``np.rint``. That is already the correctly rounded result unless ``p`` is exactly a
half-integer: every other half-integer is a float64 lying farther from ``p`` than the product's rounding
error. For those rare ties the rounding error ``e`` of the product is computed exactly with Dekker's
error-free two-product and decides the direction; ``e == 0`` is a true tie, which ``np.rint`` already
resolves to even (``i * 10**d`` is even, so the parity of the fraction digits is that of the whole).
``decimals == 0`` rounds ``|x|`` directly, which ``np.rint`` does exactly.

Digits. Integer and fraction parts are written arithmetically (groups of up to 9 digits in uint32, where
numpy's division by a constant is fast) into a fixed-width ``uint8`` field per number: sign, integer
digits, ``.``, fraction digits, separator or newline. The unused leading positions (the sign of
non-negative numbers, leading zeros) are compacted away with a boolean mask, ``buf[mask]``. A result that
would read as negative zero is written without the minus sign.
"""

from __future__ import annotations

import math

import numpy as np

__all__ = ["format_fixed", "format_fixed_rows"]

_MAX_ABS = 1e15
_MAX_DECIMALS = 12
_CHUNK_NUMBERS = 1 << 15  # per chunk: big enough for numpy's per-call overhead, small enough for the cache
_GROUP = 9  # digits per uint32 group
_DEKKER_SPLIT = 134217729.0  # 2**27 + 1


def format_fixed(x: float, decimals: int = 6) -> str:
    """``'%.{decimals}f' % x``, except that a result that would read as negative zero loses its sign."""
    _check_decimals(decimals)
    x = float(x)
    if not math.isfinite(x):
        raise ValueError(f"cannot format non-finite value {x!r}")
    s = f"{x:.{decimals}f}"  # the same conversion as '%.{decimals}f' % x
    if s[0] == "-" and not s.strip("-0."):
        s = s[1:]
    return s


def format_fixed_rows(
    values: np.ndarray, decimals: int = 6, sep: bytes = b" ", newline: bytes = b"\n"
) -> bytes:
    """Format a 2-D float array as text: numbers of a row joined by ``sep``, each row followed by ``newline``.

    Every number reads exactly as ``format_fixed(x, decimals)``, i.e. Python's ``'%.{decimals}f' % x`` without
    negative zeros. Raises ValueError naming the (row, col) of the first non-finite value or value with
    ``|x| >= 1e15``.
    """
    _check_decimals(decimals)
    decimals = int(decimals)
    sep, newline = bytes(sep), bytes(newline)
    values = np.asarray(values, dtype=np.float64)
    if values.ndim != 2:
        raise ValueError(f"values must be 2-D (rows, cols), got shape {values.shape}")
    rows, cols = values.shape
    if rows == 0:
        return b""
    if cols == 0:
        return newline * rows
    hi, lo = float(values.max()), float(values.min())
    if not (hi < _MAX_ABS and -lo < _MAX_ABS):  # also catches nan, which max/min propagate
        _raise_first_bad(values)
    # Largest possible integer part after rounding (rounding carries at most one).
    nint = len(str(int(max(hi, -lo)) + 1))
    chunk_rows = max(1, _CHUNK_NUMBERS // cols)
    lay = _Layout(min(chunk_rows, rows), cols, nint, decimals, sep, newline)
    parts = []
    for r0 in range(0, rows, chunk_rows):
        parts.append(_format_chunk(values[r0 : r0 + chunk_rows], lay, decimals))
    return b"".join(parts)


def _check_decimals(decimals: int) -> None:
    if isinstance(decimals, bool) or not isinstance(decimals, int | np.integer):
        raise TypeError(f"decimals must be an int, got {type(decimals).__name__}")
    if not 0 <= decimals <= _MAX_DECIMALS:
        raise ValueError(f"decimals must be between 0 and {_MAX_DECIMALS}, got {decimals}")


def _raise_first_bad(values: np.ndarray) -> None:
    """Raise ValueError naming the first (row, col) holding a non-finite value or one with |x| >= 1e15."""
    for r in range(values.shape[0]):
        bad = ~(np.abs(values[r]) < _MAX_ABS)
        if bad.any():
            c = int(np.argmax(bad))
            raise ValueError(
                f"cannot format value {float(values[r, c])!r} at (row {r}, col {c}): "
                f"only finite values with |x| < {_MAX_ABS:g} are supported"
            )
    raise AssertionError("no bad value found")  # pragma: no cover


def _two_product_error(a: np.ndarray, b: float) -> np.ndarray:
    """Exact rounding error of ``a * b`` (Dekker): ``a * b == fl(a * b) + err`` exactly, barring underflow."""
    p = a * b
    t = a * _DEKKER_SPLIT
    ah = t - (t - a)
    al = a - ah
    t = b * _DEKKER_SPLIT
    bh = t - (t - b)
    bl = b - bh
    return ((ah * bh - p) + ah * bl + al * bh) + al * bl


def _groups(ndigits: int, start: int) -> list[tuple[int, int]]:
    """Split ``ndigits`` digits at field offset ``start`` into (offset, count) groups of <= 9, least
    significant group first."""
    out = []
    end = start + ndigits
    while end > start:
        n = min(_GROUP, end - start)
        out.append((end - n, n))
        end -= n
    return out


class _Layout:
    """Reusable buffers for one chunk shape; the constant bytes and mask positions are preset."""

    def __init__(self, rows: int, cols: int, nint: int, decimals: int, sep: bytes, newline: bytes):
        self.nint = nint
        frac_start = 1 + nint + (1 if decimals else 0)
        tail = frac_start + decimals
        width = tail + max(len(sep), len(newline))
        shape = (rows, cols)
        self.buf = buf = np.zeros((*shape, width), dtype=np.uint8)
        self.mask = mask = np.zeros((*shape, width), dtype=bool)
        buf[:, :, 0] = ord("-")
        mask[:, :, nint:tail] = True  # units digit, '.', fraction digits
        if decimals:
            buf[:, :, 1 + nint] = ord(".")
        buf[:, :-1, tail : tail + len(sep)] = np.frombuffer(sep, dtype=np.uint8)
        mask[:, :-1, tail : tail + len(sep)] = True
        buf[:, -1, tail : tail + len(newline)] = np.frombuffer(newline, dtype=np.uint8)
        mask[:, -1, tail : tail + len(newline)] = True
        self.int_groups = _groups(nint, 1)
        self.frac_groups = _groups(decimals, frac_start)
        self.f = [np.empty(shape) for _ in range(4)]
        self.u = [np.empty(shape, dtype=np.uint32) for _ in range(3)]
        self.i64 = np.empty(shape, dtype=np.int64)
        self.b = np.empty(shape, dtype=bool)


def _write_digits(value: np.ndarray, groups: list[tuple[int, int]], lay: _Layout, buf: np.ndarray) -> None:
    """Write the decimal digits of the integer-valued float array ``value`` into the field ``groups``."""
    r = value.shape[0]
    q, qn, d = (u[:r] for u in lay.u)
    if len(groups) == 1:
        np.copyto(q, value, casting="unsafe")
        _write_group(q, qn, d, groups[0], buf)
        return
    big = lay.i64[:r]
    np.copyto(big, value, casting="unsafe")
    for k, group in enumerate(groups):
        if k < len(groups) - 1:
            np.remainder(big, 10**_GROUP, out=q, casting="unsafe")  # < 10**9 fits uint32
            np.floor_divide(big, 10**_GROUP, out=big)
        else:
            np.copyto(q, big, casting="unsafe")
        _write_group(q, qn, d, group, buf)


def _write_group(
    q: np.ndarray, qn: np.ndarray, d: np.ndarray, group: tuple[int, int], buf: np.ndarray
) -> None:
    """Write the ``count`` low decimal digits of uint32 ``q`` (destroyed) at field offset ``start``."""
    start, count = group
    for pos in range(start + count - 1, start, -1):
        np.floor_divide(q, 10, out=qn)
        np.multiply(qn, 10, out=d)
        np.subtract(q, d, out=d)
        np.add(d, 48, out=buf[:, :, pos], casting="unsafe")
        q, qn = qn, q
    np.add(q, 48, out=buf[:, :, start], casting="unsafe")


def _format_chunk(x: np.ndarray, lay: _Layout, decimals: int) -> np.ndarray:
    r = x.shape[0]
    buf, mask = lay.buf[:r], lay.mask[:r]
    a, ip, fr, n = (f[:r] for f in lay.f)
    b = lay.b[:r]
    np.abs(x, out=a)
    if decimals == 0:
        np.rint(a, out=ip)
        np.greater(ip, 0, out=b)
    else:
        scale = 10.0**decimals
        np.floor(a, out=ip)
        np.subtract(a, ip, out=fr)
        np.multiply(fr, scale, out=a)  # a := p = fl(frac * 10**d)
        np.rint(a, out=n)
        np.subtract(a, n, out=a)  # p - n, exact: +-0.5 exactly at ties
        np.abs(a, out=a)
        np.equal(a, 0.5, out=b)
        if b.any():
            _fix_ties(np.nonzero(b), fr, n, scale)
        if n.max() >= scale:  # rounded up to the next integer
            np.greater_equal(n, scale, out=b)
            ip[b] += 1.0
            n[b] = 0.0
        _write_digits(n, lay.frac_groups, lay, buf)
        np.add(ip, n, out=a)
        np.greater(a, 0, out=b)
    sign = mask[:, :, 0]
    np.less(x, 0, out=sign)
    np.logical_and(sign, b, out=sign)  # no "-0.000"
    nint = lay.nint
    for j in range(nint - 1):  # keep a leading position only if the integer part reaches it
        np.greater_equal(ip, 10.0 ** (nint - 1 - j), out=mask[:, :, 1 + j])
    _write_digits(ip, lay.int_groups, lay, buf)
    return buf[mask]


def _fix_ties(idx: tuple[np.ndarray, ...], frac: np.ndarray, n: np.ndarray, scale: float) -> None:
    """At ``idx`` ``p = fl(frac * scale)`` is exactly a half-integer: round by the sign of the product's exact
    rounding error (a true tie, error 0, keeps ``np.rint``'s round-half-even)."""
    f = frac[idx]
    err = _two_product_error(f, scale)
    below = np.floor(f * scale)
    n[idx] = np.where(err > 0, below + 1.0, np.where(err < 0, below, n[idx]))

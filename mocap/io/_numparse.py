"""Vectorised parsing of whitespace-separated decimal numbers (the MOTION block of a BVH file).

``np.fromstring``, ``float()`` over ``split()`` and ``np.loadtxt`` all run at about 50 MB/s here; this parser
works on the bytes with numpy, chunk by chunk (so temporaries stay in cache and are reused), on two threads
(numpy releases the GIL inside its loops). Results are correctly rounded, i.e. bit-identical to ``float()``:
the mantissa is accumulated exactly as an int64 and scaled by one exact power of ten; the rare tokens where
that is not exact (more than 15 significant digits, exponents beyond 10^22) go through ``float()``.

Accepted grammar per token: ``[+-]? digits* (. digits*)? ([eE] [+-]? digits+)?`` with at least one mantissa
digit. Anything else (``nan``, ``inf``, ``1,5``, ``--1``, control characters) raises
:class:`NumberSyntaxError`
with the byte offset of the offending token.
"""

from __future__ import annotations

import re
from concurrent.futures import ThreadPoolExecutor

import numpy as np

__all__ = ["NumberSyntaxError", "parse_floats", "quote_found"]

_POW10_TABLE = np.concatenate(([0], 10 ** np.arange(19, dtype=np.int64)))  # index = rank + 1
_POW10_F = 10.0 ** np.arange(23)
_CHUNK = 1 << 20  # bytes per chunk: big enough for numpy's per-call overhead, small enough for the cache
_THREADS = 2
_EXACT_MANTISSA = 2**53


_SURROGATE_ESC = re.compile(r"\\udc([89a-f][0-9a-f])")


def quote_found(text: str | bytes | bytearray | memoryview, limit: int = 40) -> str:
    """``text`` quoted for an error message: Python's repr escapes (control characters, quotes), bytes
    that are not UTF-8 as ``\\xNN``, the replacement character escaped, at most ``limit`` characters
    then ``...``. Valid non-ASCII text (``'Hüfte'``) is shown as it is."""
    if isinstance(text, (bytes, bytearray, memoryview)):
        text = bytes(text[: 4 * limit + 4]).decode("utf-8", "surrogateescape")
    cut = len(text) > limit
    shown = repr(text[:limit]).replace("\ufffd", "\\ufffd")
    shown = _SURROGATE_ESC.sub(lambda m: "\\x" + m.group(1), shown)
    return shown + ("..." if cut else "")


class NumberSyntaxError(ValueError):
    """A token that is not a decimal number; ``offset`` is its byte offset in the parsed buffer."""

    def __init__(self, offset: int, token: bytes, reason: str):
        self.offset = offset
        self.token = token
        self.reason = reason
        super().__init__(f"{reason}: {quote_found(token)}")


def parse_floats(data: bytes | bytearray | memoryview) -> np.ndarray:
    """All numbers in ``data`` (ASCII, separated by any whitespace) as a float64 array of shape (N,)."""
    u = np.frombuffer(data, np.uint8)
    bounds = _chunk_bounds(u)
    if len(bounds) <= 2:
        parts = [_parse_chunk(u, a, b) for a, b in bounds]
    else:
        with ThreadPoolExecutor(_THREADS) as pool:
            parts = list(pool.map(lambda ab: _parse_chunk(u, *ab), bounds))
    if not parts:
        return np.zeros(0)
    return np.concatenate(parts)


def _chunk_bounds(u: np.ndarray) -> list[tuple[int, int]]:
    """Split [0, n) into pieces of about _CHUNK bytes that end on whitespace."""
    n = u.size
    bounds = []
    a = 0
    while a < n:
        b = min(a + _CHUNK, n)
        if b < n:
            # Move the cut to the next whitespace byte (numbers are short, so this scans a few bytes).
            ws = np.flatnonzero(u[b : b + 4096] <= 32)
            b = b + int(ws[0]) if ws.size else n
        bounds.append((a, b))
        a = b
    return bounds


def _fail(u: np.ndarray, start: int, end: int, reason: str):
    raise NumberSyntaxError(start, bytes(u[start:end]), reason)


def _tokens(u_all: np.ndarray, base: int, stop: int):
    """(bytes, non-space mask, token starts, token ends) of u_all[base:stop], or None without tokens;
    control bytes other than \\t \\n \\v \\f \\r are an error."""
    u = u_all[base:stop]
    n = u.size
    if n == 0:
        return None
    nonsep = u > 32
    # Two byte compares instead of a table look-up.
    if (u < 9).any() or ((u - np.uint8(14)) < 18).any():
        bad = np.flatnonzero((u < 9) | ((u - np.uint8(14)) < 18))
        p = int(bad[0])
        _fail(u_all, base + p, base + p + 1, "control character")
    edges = np.flatnonzero(nonsep[1:] != nonsep[:-1]) + 1
    if nonsep[0]:
        edges = np.concatenate(([0], edges))
    if nonsep[-1]:
        edges = np.concatenate((edges, [n]))
    if edges.size == 0:
        return None
    return u, nonsep, edges[0::2], edges[1::2]


def _parse_chunk_general(u_all: np.ndarray, base: int, stop: int) -> np.ndarray:
    """Digit-by-digit path: any token length (used where the word path does not apply)."""
    tok = _tokens(u_all, base, stop)
    if tok is None:
        return np.zeros(0)
    u, nonsep, starts, ends = tok
    n = u.size

    d = u - np.uint8(48)
    isdig = d < 10
    other = np.flatnonzero(nonsep & ~isdig)  # signs, dots, exponent markers (a few per token)
    oc = u[other]
    # One cumulative sum counts both token starts (high 32 bits) and digits (low 32 bits) up to each byte.
    code = isdig.astype(np.int64)
    code[starts] += 1 << 32
    cc = np.cumsum(code)
    tok_of_other = (cc[other] >> 32) - 1
    is_dot, is_e = oc == 46, (oc | 0x20) == 101
    is_sign = (oc == 45) | (oc == 43)
    bad = ~(is_dot | is_e | is_sign)
    if bad.any():
        t = tok_of_other[np.argmax(bad)]
        _fail(u_all, base + starts[t], base + ends[t], "not a number")

    ntok = starts.size
    e_tok = tok_of_other[is_e]
    e_pos = other[is_e]
    dot_tok = tok_of_other[is_dot]
    dot_pos = other[is_dot]
    sign_pos = other[is_sign]
    sign_tok = tok_of_other[is_sign]
    # Structure: at most one dot and one exponent per token, dot before exponent, sign only first or after e.
    bad_tok = np.zeros(ntok, bool)
    bad_tok[e_tok[np.bincount(e_tok, minlength=ntok)[e_tok] > 1]] = True
    bad_tok[dot_tok[np.bincount(dot_tok, minlength=ntok)[dot_tok] > 1]] = True
    e_at = np.full(ntok, -1, np.int64)
    e_at[e_tok] = e_pos
    bad_tok[dot_tok[(e_at[dot_tok] >= 0) & (e_at[dot_tok] < dot_pos)]] = True
    sign_ok = (sign_pos == starts[sign_tok]) | (e_at[sign_tok] == sign_pos - 1)
    bad_tok[sign_tok[~sign_ok]] = True
    # The exponent needs at least one digit after its optional sign, and nothing but digits after that.
    mant_end = np.where(e_at >= 0, e_at, ends)
    exp_first = e_pos + 1
    has_sign = (exp_first < ends[e_tok]) & np.isin(u[np.minimum(exp_first, n - 1)], (43, 45))
    exp_first = exp_first + has_sign
    exp_len = ends[e_tok] - exp_first
    bad_tok[e_tok[exp_len < 1]] = True
    if bad_tok.any():
        t = int(np.argmax(bad_tok))
        _fail(u_all, base + starts[t], base + ends[t], "not a number")

    low32 = np.int64(0xFFFFFFFF)
    before = (cc[starts] & low32) - isdig[starts]
    ndig_all = (cc[ends - 1] & low32) - before
    ndig = np.where(mant_end > starts, (cc[mant_end - 1] & low32) - before, 0)
    if (ndig < 1).any():
        t = int(np.argmax(ndig < 1))
        _fail(u_all, base + starts[t], base + ends[t], "not a number")

    dig_pos = np.flatnonzero(isdig)
    # Rank of each digit from the right of its token's mantissa gives its power of ten; exponent digits
    # get negative ranks, which index the leading zero of the table.
    rank = np.repeat((before + ndig).astype(np.int32), ndig_all)
    rank -= np.arange(dig_pos.size, dtype=np.int32)
    np.clip(rank, 0, 19, out=rank)  # tokens with more than 18 digits are redone exactly below
    contrib = d[dig_pos].astype(np.int64)
    contrib *= _POW10_TABLE[rank]
    mant = np.add.reduceat(contrib, before)

    frac = np.zeros(ntok, np.int64)
    frac[dot_tok] = (cc[mant_end[dot_tok] - 1] & low32) - (cc[dot_pos] & low32)
    expo = np.zeros(ntok, np.int64)
    if e_pos.size:
        ev = np.zeros(e_pos.size, np.int64)
        for k in range(min(int(exp_len.max()), 6)):
            take = k < exp_len
            ev = np.where(take, ev * 10 + d[np.minimum(exp_first + k, n - 1)], ev)
        ev = np.where(exp_len > 6, 10**6, ev)  # absurd exponents: exact path decides (inf or 0)
        ev = np.where(u[e_pos + 1] == 45, -ev, ev)
        expo[e_tok] = ev
    k10 = expo - frac
    exact = (ndig <= 15) & (np.abs(k10) <= 22)
    if exact.all():
        val = mant.astype(np.float64)
    else:
        val = np.where(exact, mant, 0).astype(np.float64)
    kk = np.clip(k10, -22, 22)
    val = np.where(kk >= 0, val * _POW10_F[np.maximum(kk, 0)], val / _POW10_F[np.maximum(-kk, 0)])
    neg = u[starts] == 45
    np.negative(val, out=val, where=neg)
    if not exact.all():
        for t in np.flatnonzero(~exact):
            val[t] = float(bytes(u[starts[t] : ends[t]]))
    return val


# ---------------------------------------------------------------------------------------------- word path
# Tokens of up to 16 bytes (nearly every number a BVH writer emits) are read as two little-endian 64-bit
# words. The positions of '.', 'e'/'E' come from a SIMD-within-a-register byte search and the digits from
# the eight-digits-at-once conversion used by fast_float, so the work is per token, not per byte.
_U = np.uint64
_ONES = _U(0x0101010101010101)
_HIGHS = _U(0x8080808080808080)
_ZEROS = _U(0x3030303030303030)
_KEEP_LOW = np.array([(1 << (8 * k)) - 1 for k in range(9)], dtype=np.uint64)  # keep the k low bytes
_KEEP_HIGH = np.array([~((1 << (8 * (8 - k))) - 1) & (2**64 - 1) for k in range(9)], dtype=np.uint64)
_POW10_U = 10 ** np.arange(9, dtype=np.uint64)
_SLOW_TOKEN = re.compile(rb"[+-]?(?:[0-9]+\.?[0-9]*|\.[0-9]+)(?:[eE][+-]?[0-9]+)?")


def _first_byte(w: np.ndarray, byte: int) -> np.ndarray:
    """Index (0..7) of the first byte equal to ``byte`` in each little-endian word; 8 where none."""
    z = w ^ _U(byte * 0x0101010101010101)
    m = (z - _ONES) & ~z & _HIGHS  # lowest set bit marks the first zero byte exactly
    low = (m & (~m + _U(1))) >> _U(7)  # 256**k for the first match at byte k
    idx = (low * _U(0x0001020304050607)) >> _U(56)  # the top byte of the product is k
    return np.where(m == 0, 8, idx.astype(np.int64))


def _eight_digits(w: np.ndarray) -> np.ndarray:
    """Value of eight ASCII digits per word, the first byte most significant (fast_float's method)."""
    w = w - _ZEROS
    w = w * _U(10) + (w >> _U(8))
    mask = _U(0x000000FF000000FF)
    return ((w & mask) * _U(0x000F424000000064) + ((w >> _U(16)) & mask) * _U(0x0000271000000001)) >> _U(32)


def _parse_chunk(u_all: np.ndarray, base: int, stop: int) -> np.ndarray:
    tok = _tokens(u_all, base, stop)
    if tok is None:
        return np.zeros(0)
    u, nonsep, starts, ends = tok
    n = u.size
    length = ends - starts
    if length.max() > 16:
        return _parse_chunk_general(u_all, base, stop)
    # Non-digit bytes per token, from one cumulative count.
    nd = nonsep & ((u - np.uint8(48)) >= 10)
    cnd = np.cumsum(nd, dtype=np.int32)
    n_nondigit = cnd[ends - 1] - cnd[starts] + nd[starts]

    buf = np.zeros(n + 48, np.uint8)
    buf[16:16 + n] = u
    words = np.ndarray((n + 41,), dtype="<u8", buffer=buf, strides=(1,))  # words[i]: bytes i..i+7 of buf
    s16 = starts + 16
    w0, w1 = words[s16], words[s16 + 8]
    lower0, lower1 = w0 | _U(0x2020202020202020), w1 | _U(0x2020202020202020)
    dot = _first_byte(w0, 0x2E)
    dot = np.where(dot == 8, 8 + _first_byte(w1, 0x2E), dot)
    epos = _first_byte(lower0, 0x65)
    epos = np.where(epos == 8, 8 + _first_byte(lower1, 0x65), epos)
    has_e = epos < length
    mant_end = np.where(has_e, epos, length)
    has_dot = dot < mant_end
    dot = np.where(has_dot, dot, mant_end)
    first = buf[s16]
    sgn = ((first == 45) | (first == 43)).astype(np.int64)
    esign_byte = buf[s16 + np.minimum(epos + 1, 16)]
    esgn = (has_e & ((esign_byte == 45) | (esign_byte == 43))).astype(np.int64)
    n_int = dot - sgn
    n_frac = np.where(has_dot, mant_end - dot - 1, 0)
    exp_start = epos + 1 + esgn
    n_exp = np.where(has_e, length - exp_start, 0)
    valid = ((n_nondigit == sgn + has_dot + has_e + esgn) & (n_int >= 0) & (n_int + n_frac >= 1)
             & (~has_e | (n_exp >= 1)))
    if not valid.all():
        t = int(np.argmax(~valid))
        _fail(u_all, base + starts[t], base + ends[t], "not a number")
    fast = (n_int <= 8) & (n_frac <= 8) & (n_exp <= 8)
    ni, nf, ne = np.minimum(n_int, 8), np.minimum(n_frac, 8), np.minimum(n_exp, 8)
    wi = words[s16 + dot - 8]
    wi = (wi & _KEEP_HIGH[ni]) | (_ZEROS & ~_KEEP_HIGH[ni])
    wf = words[s16 + dot + 1]
    wf = (wf & _KEEP_LOW[nf]) | (_ZEROS & ~_KEEP_LOW[nf])
    mant = _eight_digits(wi) * _U(10**8) + _eight_digits(wf)  # the mantissa digits times 10^(8 - n_frac)
    expo = np.zeros(starts.size, np.int64)
    if has_e.any():
        we = words[s16 + np.minimum(exp_start, 15)]
        we = (we & _KEEP_LOW[ne]) | (_ZEROS & ~_KEEP_LOW[ne])
        ev = (_eight_digits(we) // _POW10_U[8 - ne]).astype(np.int64)
        expo = np.where(has_e, np.where(esign_byte == 45, -ev, ev), 0)
    k10 = expo - 8
    fast &= (mant < _U(_EXACT_MANTISSA)) & (np.abs(k10) <= 22)
    kk = np.clip(k10, -22, 22)
    val = mant.astype(np.float64)
    val = np.where(kk >= 0, val * _POW10_F[np.maximum(kk, 0)], val / _POW10_F[np.maximum(-kk, 0)])
    val = np.where(first == 45, -val, val)
    if not fast.all():
        for t in np.flatnonzero(~fast):
            tok = bytes(u[starts[t]:ends[t]])
            if _SLOW_TOKEN.fullmatch(tok) is None:
                _fail(u_all, base + starts[t], base + ends[t], "not a number")
            val[t] = float(tok)
    return val

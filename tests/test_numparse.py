"""The vectorised number parser: bit-identical to float(), strict grammar, byte offsets of errors."""

from __future__ import annotations

import re

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import mocap.io._numparse as numparse
from mocap.io._numparse import NumberSyntaxError, parse_floats

GRAMMAR = re.compile(rb"[+-]?(?:[0-9]+\.?[0-9]*|\.[0-9]+)(?:[eE][+-]?[0-9]+)?")
WS = st.sampled_from([b" ", b"\t", b"\n", b"\r\n", b"  ", b" \t\r\n"])


def _formats(x: float) -> list[bytes]:
    return [f"{x:.6f}".encode(), f"{x:g}".encode(), repr(x).encode(), f"{x:.3e}".encode(),
            f"{x:+.4E}".encode(), f"{x:.12f}".encode()]


@settings(max_examples=200, deadline=None)
@given(st.lists(st.tuples(st.floats(-1e9, 1e9, allow_nan=False), st.integers(0, 5), WS), min_size=1,
                max_size=60))
def test_matches_float_bit_for_bit(items):
    toks = [_formats(x)[k] for x, k, _ in items]
    data = b"".join(t + ws for t, (_, _, ws) in zip(toks, items, strict=True))
    got = parse_floats(data)
    want = np.array([float(t) for t in toks])
    assert got.tobytes() == want.tobytes()


@settings(max_examples=300, deadline=None)
@given(st.lists(st.binary(min_size=1, max_size=20).filter(lambda b: not any(c <= 32 for c in b)),
                min_size=1, max_size=8))
def test_junk_is_rejected_or_parsed_exactly(toks):
    data = b" ".join(toks)
    valid = all(GRAMMAR.fullmatch(t) for t in toks)
    if valid:
        assert parse_floats(data).tolist() == [float(t) for t in toks]
    else:
        with pytest.raises(NumberSyntaxError) as info:
            parse_floats(data)
        first_bad = next(i for i, t in enumerate(toks) if not GRAMMAR.fullmatch(t))
        assert info.value.offset == sum(len(t) + 1 for t in toks[:first_bad])


@pytest.mark.parametrize("text,values", [
    (b"+1.5 -0 .5 5. 1E3 -2.5E-3 1e+05 0007", [1.5, -0.0, 0.5, 5.0, 1000.0, -0.0025, 1e5, 7.0]),
    (b"12345678901234567890 0.1234567890123456789 1e-400 123456789.123456789",
     [12345678901234567890.0, 0.1234567890123456789, 0.0, 123456789.123456789]),
    (b"  \r\n\t", []),
    (b"", []),
    (b"1.87007e-05\t-5.51765e-07 \r\n89.4164", [1.87007e-05, -5.51765e-07, 89.4164]),
])
def test_examples(text, values):
    got = parse_floats(text)
    assert got.tolist() == values
    assert np.signbit(got).tolist() == [np.signbit(v) for v in values]


@pytest.mark.parametrize("text,offset", [
    (b"1 2 nan", 4), (b"1 inf", 2), (b"1 -+2", 2), (b"1.2.3", 0), (b"1e", 0), (b"1e+", 0), (b"-", 0),
    (b".", 0), (b"1e5.2", 0), (b"2-3", 0), (b"e5", 0), (b"1 e5", 2), (b"1,5", 0), (b"1_000", 0),
    (b"1 2\x01 3", 3), (b"0x10", 0), (b"\xff", 0),
])
def test_errors_name_the_offset(text, offset):
    with pytest.raises(NumberSyntaxError) as info:
        parse_floats(text)
    assert info.value.offset == offset


def test_many_chunks_and_threads(monkeypatch):
    monkeypatch.setattr(numparse, "_CHUNK", 1000)
    rng = np.random.default_rng(1)
    x = rng.normal(size=20000) * 10.0 ** rng.integers(-8, 8, size=20000)
    data = "\n".join(f"{v:.9g}" for v in x).encode()
    assert parse_floats(data).tobytes() == np.array([float(t) for t in data.split()]).tobytes()
    bad = data[:30000] + b" x " + data[30000:]
    with pytest.raises(NumberSyntaxError) as info:
        parse_floats(bad)
    assert info.value.offset == 30001


def test_long_tokens_take_the_general_path():
    toks = [b"0.12345678901234567", b"-123456789012.5", b"1" * 30, b"5e-0000000001"]
    assert parse_floats(b" ".join(toks)).tolist() == [float(t) for t in toks]

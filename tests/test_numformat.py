"""Tests for mocap.io._numformat: byte-exact agreement with Python's '%.Nf' (without negative zeros)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from mocap.io import _numformat
from mocap.io._numformat import format_fixed, format_fixed_rows


def ref_number(x: float, decimals: int) -> str:
    """Python's formatting, with the sign dropped where the printed value is zero."""
    s = "%.*f" % (decimals, x)  # noqa: UP031 - the reference is exactly printf-style formatting
    if float(s) == 0.0:
        s = s.lstrip("-")
    return s


def ref_rows(values, decimals: int, sep: bytes = b" ", newline: bytes = b"\n") -> bytes:
    return b"".join(
        sep.join(ref_number(float(x), decimals).encode() for x in row) + newline for row in np.asarray(values)
    )


def near_ties(decimals: int, ks: np.ndarray) -> np.ndarray:
    """Decimal midpoints (k + 0.5) / 10**decimals as the nearest floats, and their float neighbours."""
    mid = (ks.astype(np.float64) + 0.5) / 10.0**decimals
    return np.concatenate([mid, np.nextafter(mid, np.inf), np.nextafter(mid, -np.inf)])


# ---------------------------------------------------------------------------------------------- properties

finite = st.floats(
    min_value=-1e12, max_value=1e12, allow_nan=False, allow_infinity=False, allow_subnormal=True
)


@settings(max_examples=300, deadline=None)
@given(
    values=hnp.arrays(
        np.float64, hnp.array_shapes(min_dims=2, max_dims=2, min_side=1, max_side=6), elements=finite
    ),
    decimals=st.integers(0, 12),
)
def test_matches_python_formatting(values, decimals):
    assert format_fixed_rows(values, decimals) == ref_rows(values, decimals)


@settings(max_examples=200, deadline=None)
@given(
    k=st.integers(0, 10**14),
    decimals=st.integers(0, 12),
    negative=st.booleans(),
)
def test_decimal_midpoints_match_python(k, decimals, negative):
    mid = (k + 0.5) / 10.0**decimals
    xs = [mid, math.nextafter(mid, math.inf), math.nextafter(mid, -math.inf)]
    arr = np.array([xs]) * (-1.0 if negative else 1.0)
    assert format_fixed_rows(arr, decimals) == ref_rows(arr, decimals)


@settings(max_examples=100, deadline=None)
@given(x=finite, decimals=st.integers(0, 12))
def test_format_fixed_scalar(x, decimals):
    assert format_fixed(x, decimals) == ref_number(x, decimals)


# ----------------------------------------------------------------------------------------- specific values


@pytest.mark.parametrize("decimals", range(13))
def test_random_magnitudes(decimals):
    rng = np.random.default_rng(decimals)
    values = rng.normal(size=(60, 9)) * 10.0 ** rng.integers(-14, 13, size=(60, 9))
    assert format_fixed_rows(values, decimals) == ref_rows(values, decimals)


@pytest.mark.parametrize("decimals", range(13))
@pytest.mark.parametrize("magnitude", [1.0, 1e3, 1e6, 1e9, 1e12])
def test_rounding_boundaries(decimals, magnitude):
    rng = np.random.default_rng(int(decimals * 100 + math.log10(magnitude)))
    ks = np.floor(rng.random(300) * magnitude * 10.0**decimals)
    values = near_ties(decimals, ks)
    values = values[values < 1e15]
    values = np.concatenate([values, -values])
    values = values[: values.size // 6 * 6].reshape(-1, 6)
    assert format_fixed_rows(values, decimals) == ref_rows(values, decimals)


@pytest.mark.parametrize(
    ("x", "decimals", "expected"),
    [
        (0.125, 2, "0.12"),  # exact tie: half to even
        (0.375, 2, "0.38"),
        (-0.125, 2, "-0.12"),
        (0.5, 0, "0"),
        (1.5, 0, "2"),
        (2.5, 0, "2"),
        (-3.5, 0, "-4"),
        (1.0000005, 6, "%.6f" % 1.0000005),  # noqa: UP031 - not representable; rounds the binary value
        (2.675, 2, "2.67"),  # 2.67499999...
        (1.005, 2, "1.00"),
        (0.1, 12, "0.100000000000"),
        (-0.0, 6, "0.000000"),
        (-1e-9, 6, "0.000000"),
        (-4e-7, 6, "0.000000"),
        (-6e-7, 6, "-0.000001"),
        (-0.4, 0, "0"),
        (-0.5, 0, "0"),
        (-0.6, 0, "-1"),
        (5e-324, 12, "0.000000000000"),
        (1e-300, 3, "0.000"),
        (9.9999995, 6, "%.6f" % 9.9999995),  # noqa: UP031
        (9.99999999, 6, "10.000000"),  # carry into the integer part
        (-99.9999999, 6, "-100.000000"),
        (1e12, 12, "1000000000000.000000000000"),
        (-123456789012.5, 0, "-123456789012"),
        (999999999999999.9, 0, "1000000000000000"),
        (999999999999999.9, 3, "999999999999999.875"),
        (4294967295.5, 0, "4294967296"),
        (4294967296.25, 1, "4294967296.2"),
    ],
)
def test_known_values(x, decimals, expected):
    assert ref_number(x, decimals) == expected
    assert format_fixed(x, decimals) == expected
    assert format_fixed_rows(np.array([[x]]), decimals) == expected.encode() + b"\n"
    assert format_fixed_rows(np.array([[x, 1.0, x]]), decimals) == ref_rows([[x, 1.0, x]], decimals)


def test_default_decimals_is_six():
    assert format_fixed_rows(np.array([[1.0, -2.5]])) == b"1.000000 -2.500000\n"
    assert format_fixed(1.0) == "1.000000"


# ---------------------------------------------------------------------------------- shapes and separators


def test_shapes():
    assert format_fixed_rows(np.zeros((0, 5))) == b""
    assert format_fixed_rows(np.zeros((0, 0))) == b""
    assert format_fixed_rows(np.zeros((3, 0))) == b"\n\n\n"
    assert format_fixed_rows(np.array([[1.25]]), 2) == b"1.25\n"
    assert format_fixed_rows(np.array([[1.0, 2.0, 3.0]]), 1) == b"1.0 2.0 3.0\n"
    assert format_fixed_rows(np.array([[1.0], [2.0], [-3.0]]), 0) == b"1\n2\n-3\n"


@pytest.mark.parametrize(
    ("sep", "newline"),
    [
        (b" ", b"\n"),
        (b",", b"\n"),
        (b"\t", b"\r\n"),
        (b", ", b"\n"),
        (b"   ", b"\r\n"),
        (b"", b""),
        (b" ", b""),
    ],
)
def test_separators(sep, newline):
    values = np.array([[1.5, -2.25, 0.0], [-0.0, 10.0, -1e-9]])
    assert format_fixed_rows(values, 3, sep=sep, newline=newline) == ref_rows(values, 3, sep, newline)
    one_col = values[:, :1]
    assert format_fixed_rows(one_col, 3, sep=sep, newline=newline) == ref_rows(one_col, 3, sep, newline)


def test_many_chunks_and_layouts(monkeypatch):
    monkeypatch.setattr(_numformat, "_CHUNK_NUMBERS", 7)  # chunks of 2 rows, last chunk partial
    rng = np.random.default_rng(7)
    values = rng.normal(size=(21, 3)) * 1000
    assert format_fixed_rows(values, 4) == ref_rows(values, 4)
    wide = rng.normal(size=(3, 11))  # more columns than a chunk holds: one row per chunk
    assert format_fixed_rows(wide, 4) == ref_rows(wide, 4)


def test_input_conversion():
    rng = np.random.default_rng(3)
    values = rng.normal(size=(5, 4)) * 100
    expected = ref_rows(values, 5)
    assert format_fixed_rows(np.asfortranarray(values), 5) == expected
    assert format_fixed_rows(values.T.copy().T, 5) == expected
    assert format_fixed_rows(values[:, ::2], 5) == ref_rows(values[:, ::2], 5)
    assert format_fixed_rows(values.astype(np.float32), 5) == ref_rows(values.astype(np.float32), 5)
    assert format_fixed_rows([[1, 2], [3, 4]], 1) == b"1.0 2.0\n3.0 4.0\n"


def test_large_block_matches_python():
    rng = np.random.default_rng(11)
    values = rng.normal(size=(300, 40)) * 50
    assert format_fixed_rows(values, 6) == ref_rows(values, 6)


# ------------------------------------------------------------------------------------------------- errors


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf, 1e15, -1e15, 1e300])
def test_rejects_bad_values_with_position(bad):
    values = np.ones((4, 5))
    values[2, 3] = bad
    values[3, 0] = bad  # a later one is not the one reported
    with pytest.raises(ValueError, match=r"row 2, col 3"):
        format_fixed_rows(values)


def test_accepts_values_just_below_limit():
    x = math.nextafter(1e15, 0.0)
    assert format_fixed_rows(np.array([[x, -x]]), 2) == ref_rows([[x, -x]], 2)


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
def test_format_fixed_rejects_non_finite(bad):
    with pytest.raises(ValueError):
        format_fixed(bad, 3)


def test_rejects_bad_arguments():
    with pytest.raises(ValueError):
        format_fixed_rows(np.ones((2, 2)), -1)
    with pytest.raises(ValueError):
        format_fixed_rows(np.ones((2, 2)), 13)
    with pytest.raises(TypeError):
        format_fixed_rows(np.ones((2, 2)), 2.0)
    with pytest.raises(ValueError):
        format_fixed_rows(np.ones(3))
    with pytest.raises(ValueError):
        format_fixed(1.0, 13)

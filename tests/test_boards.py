"""Board spec strings: parsing, canonical round trip, errors, object points against OpenCV."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from mocap.calibrate.boards import BoardSpec, aruco_dictionary_names, parse_board


@pytest.mark.parametrize(("text", "kind", "cols", "rows", "square", "marker", "dictionary", "legacy"), [
    ("checkerboard:9x6:0.025", "checkerboard", 9, 6, 0.025, None, None, False),
    ("Checkerboard: 7X5 : 0.03 ", "checkerboard", 7, 5, 0.03, None, None, False),
    ("charuco:5x7:0.04:0.03:DICT_4X4_50", "charuco", 5, 7, 0.04, 0.03, "DICT_4X4_50", False),
    ("charuco:10x7:0.06:0.045:4x4_100", "charuco", 10, 7, 0.06, 0.045, "DICT_4X4_100", False),
    ("charuco:5x7:0.04:0.03:dict_5x5_250:legacy", "charuco", 5, 7, 0.04, 0.03, "DICT_5X5_250", True),
    ("charuco:5x7:0.04:0.03:APRILTAG_36h11:LEGACY", "charuco", 5, 7, 0.04, 0.03, "DICT_APRILTAG_36H11", True),
])
def test_parse_good(text, kind, cols, rows, square, marker, dictionary, legacy):
    b = parse_board(text)
    assert (b.kind, b.cols, b.rows, b.square, b.marker, b.dictionary, b.legacy) == (
        kind, cols, rows, square, marker, dictionary, legacy)
    assert parse_board(b.spec) == b  # canonical string round trip
    assert BoardSpec.parse(b.spec).spec == b.spec == str(b)
    assert hash(b) == hash(parse_board(b.spec))


def test_canonical_spelling():
    assert parse_board("charuco:5x7:0.04:0.03:4x4_50").spec == "charuco:5x7:0.04:0.03:DICT_4X4_50"
    assert (parse_board("charuco:5x7:.04:3e-2:4x4_50:legacy").spec
            == "charuco:5x7:0.04:0.03:DICT_4X4_50:legacy")
    assert parse_board("checkerboard:9x6:0.0254").spec == "checkerboard:9x6:0.0254"


@pytest.mark.parametrize(("text", "needle"), [
    ("", "unknown board kind"),
    ("chess:9x6:0.02", "allowed: checkerboard:COLSxROWS:SQUARE"),
    ("checkerboard:9x6", "expected checkerboard:COLSxROWS:SQUARE"),
    ("checkerboard:9x6:0.02:0.01", "expected checkerboard:COLSxROWS:SQUARE"),
    ("checkerboard:9by6:0.02", "inner corners '9by6' must be COLSxROWS"),
    ("checkerboard:1x6:0.02", "at least 2"),
    ("checkerboard:9x6:-0.02", "square size must be a positive length"),
    ("checkerboard:9x6:inf", "square size must be a positive length"),
    ("checkerboard:9x6:abc", "square size 'abc' is not a number"),
    ("charuco:5x7:0.04:0.03", "expected charuco:COLSxROWS:SQUARE:MARKER:DICT[:legacy]"),
    ("charuco:5x7:0.04:0.04:DICT_4X4_50", "must be smaller than the square"),
    ("charuco:5x7:0.04:x:DICT_4X4_50", "marker size 'x' is not a number"),
    ("charuco:5x7:0.04:0.03:DICT_9X9_50", "DICT_4X4_50"),  # lists the allowed names
    ("charuco:5x7:0.04:0.03:DICT_4X4_50:old", "unknown option 'old'; allowed: legacy"),
    ("charuco:20x20:0.04:0.03:DICT_4X4_50", "needs 200 markers but DICT_4X4_50 has only 50"),
    ("charuco:1x7:0.04:0.03:DICT_4X4_50", "squares '1x7': each must be at least 2"),
])
def test_parse_bad(text, needle):
    with pytest.raises(ValueError) as e:
        parse_board(text)
    assert needle in str(e.value)


def test_unknown_dictionary_lists_allowed():
    with pytest.raises(ValueError) as e:
        parse_board("charuco:5x7:0.04:0.03:foo")
    names = aruco_dictionary_names()
    assert "DICT_6X6_250" in names and "DICT_ARUCO_ORIGINAL" in names
    assert all(n in str(e.value) for n in names)


@pytest.mark.parametrize("text", [
    "charuco:5x7:0.04:0.03:DICT_4X4_50", "charuco:10x7:0.06:0.045:4x4_50:legacy",
    "charuco:6x6:0.03:0.02:DICT_5X5_100", "charuco:2x2:0.1:0.07:4X4_50",
])
def test_object_points_match_opencv(text):
    b = parse_board(text)
    board = b.cv_board()
    assert isinstance(board, cv2.aruco.CharucoBoard)
    assert board.getLegacyPattern() == b.legacy
    assert tuple(board.getChessboardSize()) == (b.cols, b.rows)
    obj = b.object_points()
    assert obj.shape == (b.n_corners, 3) and obj.dtype == np.float64
    np.testing.assert_allclose(obj, board.getChessboardCorners(), atol=1e-7)  # OpenCV's are float32


def test_checkerboard_points():
    b = parse_board("checkerboard:4x3:0.05")
    assert b.cv_board() is None
    assert b.squares == (5, 4) and b.corner_grid == (4, 3) and b.n_corners == 12
    obj = b.object_points()
    np.testing.assert_allclose(obj[:5], [[0.05, 0.05, 0], [0.10, 0.05, 0], [0.15, 0.05, 0], [0.20, 0.05, 0],
                                         [0.05, 0.10, 0]])
    assert b.size == pytest.approx((0.25, 0.2))

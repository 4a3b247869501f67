"""Calibration board specifications: parse ``checkerboard:...`` / ``charuco:...`` strings into `BoardSpec`.

Spec strings (lengths in metres):

- ``checkerboard:COLSxROWS:SQUARE``: a chessboard with COLS x ROWS *inner* corners (OpenCV's ``patternSize``
  for ``findChessboardCorners``), squares of side SQUARE; it has (COLS + 1) x (ROWS + 1) squares.
- ``charuco:COLSxROWS:SQUARE:MARKER:DICT[:legacy]``: a ChArUco board of COLS x ROWS *squares* (OpenCV's
  ``CharucoBoard((COLS, ROWS), ...)``), square side SQUARE, ArUco marker side MARKER < SQUARE, from the
  predefined dictionary DICT (``DICT_4X4_50`` or ``4X4_50``, any case); ``:legacy`` for boards printed with
  OpenCV's pre-4.6 pattern (``setLegacyPattern(True)``).

Board frame (both kinds, OpenCV's ChArUco frame): origin at the outer top-left corner of the square grid
as printed, x to the right along a row of squares, y down the printed page, z = x cross y into the board
(the printed face looks along -z). Inner corner (i, j) (column i, row j, from 0) is at
((i + 1) * SQUARE, (j + 1) * SQUARE, 0) and has id ``j * n_cols + i`` with n_cols inner corners per row:
for ChArUco these are the ids ``CharucoDetector`` reports; for checkerboards it is the row-major order of
``findChessboardCorners`` when it starts at the top-left corner.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass

import numpy as np

__all__ = ["BoardSpec", "parse_board", "aruco_dictionary_names"]

KINDS = ("checkerboard", "charuco")
_SIZE_RE = re.compile(r"^\s*(\d+)\s*[xX]\s*(\d+)\s*$")


def aruco_dictionary_names() -> tuple[str, ...]:
    """The predefined OpenCV ArUco dictionary names (``DICT_4X4_50``, ...), canonical spelling, sorted."""
    import cv2

    names = {n.upper() for n in dir(cv2.aruco) if n.startswith("DICT_")}
    return tuple(sorted(n for n in names if hasattr(cv2.aruco, n)))


def _dictionary_name(text: str) -> str:
    key = text.strip().upper()
    if not key.startswith("DICT_"):
        key = "DICT_" + key
    names = aruco_dictionary_names()
    if key not in names:
        raise ValueError(f"board spec: unknown ArUco dictionary {text!r}; allowed: {', '.join(names)} "
                         "(the DICT_ prefix is optional)")
    return key


def _dictionary_size(name: str) -> int:
    import cv2

    return int(cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, name)).bytesList.shape[0])


def _length(text: str, what: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise ValueError(f"board spec: {what} {text!r} is not a number (a length in metres, e.g. 0.04)"
                         ) from None
    if not (math.isfinite(v) and v > 0):
        raise ValueError(f"board spec: {what} must be a positive length in metres, not {text!r}")
    return v


def _grid(text: str, what: str, minimum: int) -> tuple[int, int]:
    m = _SIZE_RE.match(text)
    if not m:
        raise ValueError(f"board spec: {what} {text!r} must be COLSxROWS, two whole numbers such as 9x6")
    cols, rows = int(m.group(1)), int(m.group(2))
    if cols < minimum or rows < minimum:
        raise ValueError(f"board spec: {what} {text!r}: each must be at least {minimum}")
    return cols, rows


@dataclass(frozen=True)
class BoardSpec:
    """A calibration board. kind: 'checkerboard' | 'charuco'; cols x rows: inner corners (checkerboard) or
    squares (charuco); square, marker: side lengths in metres (marker None for checkerboards); dictionary:
    canonical OpenCV name (None for checkerboards); legacy: OpenCV's pre-4.6 ChArUco pattern."""

    kind: str
    cols: int
    rows: int
    square: float
    marker: float | None = None
    dictionary: str | None = None
    legacy: bool = False

    @classmethod
    def parse(cls, text: str) -> BoardSpec:
        return parse_board(text)

    @property
    def spec(self) -> str:
        """The canonical spec string; ``parse_board(b.spec) == b``."""
        head = f"{self.kind}:{self.cols}x{self.rows}:{self.square!r}"
        if self.kind == "checkerboard":
            return head
        return head + f":{self.marker!r}:{self.dictionary}" + (":legacy" if self.legacy else "")

    def __str__(self) -> str:
        return self.spec

    @property
    def squares(self) -> tuple[int, int]:
        """(squares along x, squares along y) of the printed pattern."""
        if self.kind == "checkerboard":
            return self.cols + 1, self.rows + 1
        return self.cols, self.rows

    @property
    def corner_grid(self) -> tuple[int, int]:
        """(inner corners per row, rows of inner corners)."""
        sx, sy = self.squares
        return sx - 1, sy - 1

    @property
    def n_corners(self) -> int:
        nx, ny = self.corner_grid
        return nx * ny

    @property
    def size(self) -> tuple[float, float]:
        """(width, height) of the square grid in metres (without any printed margin)."""
        sx, sy = self.squares
        return sx * self.square, sy * self.square

    def object_points(self) -> np.ndarray:
        """(N, 3) float64 inner-corner coordinates in the board frame (metres, z = 0), in id order."""
        nx, ny = self.corner_grid
        j, i = np.divmod(np.arange(nx * ny), nx)
        return np.stack([(i + 1) * self.square, (j + 1) * self.square, np.zeros(nx * ny)], axis=1)

    def cv_board(self):
        """A new ``cv2.aruco.CharucoBoard`` for ChArUco specs (legacy pattern set as specified); None for
        checkerboards."""
        if self.kind != "charuco":
            return None
        import cv2

        d = cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, self.dictionary))
        board = cv2.aruco.CharucoBoard((self.cols, self.rows), self.square, self.marker, d)
        board.setLegacyPattern(self.legacy)
        return board


def parse_board(text: str) -> BoardSpec:
    """Parse a board spec string (module docstring); ValueError naming the bad part and what is allowed."""
    if not isinstance(text, str):
        raise ValueError(f"board spec must be a string, not {type(text).__name__}")
    parts = [p.strip() for p in text.strip().split(":")]
    kind = parts[0].lower()
    if kind not in KINDS:
        raise ValueError(f"board spec {text!r}: unknown board kind {parts[0]!r}; allowed: "
                         "checkerboard:COLSxROWS:SQUARE, charuco:COLSxROWS:SQUARE:MARKER:DICT[:legacy]")
    if kind == "checkerboard":
        if len(parts) != 3:
            raise ValueError(f"board spec {text!r}: expected checkerboard:COLSxROWS:SQUARE "
                             f"(inner corners, metres), got {len(parts)} parts")
        cols, rows = _grid(parts[1], "inner corners", 2)
        return BoardSpec("checkerboard", cols, rows, _length(parts[2], "square size"))
    if len(parts) not in (5, 6):
        raise ValueError(f"board spec {text!r}: expected charuco:COLSxROWS:SQUARE:MARKER:DICT[:legacy] "
                         f"(squares, metres, OpenCV dictionary), got {len(parts)} parts")
    legacy = False
    if len(parts) == 6:
        if parts[5].lower() != "legacy":
            raise ValueError(f"board spec {text!r}: unknown option {parts[5]!r}; allowed: legacy")
        legacy = True
    cols, rows = _grid(parts[1], "squares", 2)
    square = _length(parts[2], "square size")
    marker = _length(parts[3], "marker size")
    if marker >= square:
        raise ValueError(f"board spec {text!r}: marker size {marker!r} must be smaller than the square "
                         f"size {square!r}")
    name = _dictionary_name(parts[4])
    need, have = (cols * rows) // 2, _dictionary_size(name)
    if need > have:
        bigger = "DICT_4X4_1000" if need > 250 else "DICT_4X4_250"
        raise ValueError(f"board spec {text!r}: a {cols}x{rows} board needs {need} markers but {name} has "
                         f"only {have}; use a larger dictionary (e.g. {bigger})")
    return BoardSpec("charuco", cols, rows, square, marker, name, legacy)

"""Calibration boards: chessboards and ChArUco boards, described on the command line and detected
in images with OpenCV.

A board is written ``chessboard:COLSxROWS:SQUARE`` (COLS x ROWS *inner* corners, as OpenCV's
``findChessboardCorners`` counts them) or ``charuco:COLSxROWS:SQUARE:MARKER:DICT`` (COLS x ROWS
*squares*, marker side, an ArUco dictionary such as ``DICT_4X4_50``); lengths in the
calibration's unit. Chessboard corners are refined to subpixel accuracy with ``cornerSubPix``
(an 11 x 11 window, as OpenCV's calibration sample); ChArUco corners come from
``cv2.aruco.CharucoDetector``, which interpolates them from the markers it finds (a board seen in
part still gives its visible corners).
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
from numpy.typing import NDArray

#: subpixel refinement of chessboard corners (OpenCV's calibration sample's settings)
SUBPIX_WINDOW = 11
SUBPIX_CRITERIA = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_COUNT, 30, 1e-4)
#: a ChArUco view needs at least this many corners
MIN_CHARUCO_CORNERS = 6


class BoardError(ValueError):
    """A board description that cannot be parsed."""


@dataclass(frozen=True)
class Board:
    """A calibration board.

    Attributes:
        kind: ``chessboard`` or ``charuco``.
        cols, rows: inner corners (chessboard) or squares (ChArUco).
        square: side of a square [calibration unit].
        marker: side of an ArUco marker (ChArUco) [calibration unit].
        dictionary: ArUco dictionary name (ChArUco).
    """

    kind: str
    cols: int
    rows: int
    square: float
    marker: float = 0.0
    dictionary: str = ""

    @classmethod
    def parse(cls, text: str) -> Board:
        """Parse ``chessboard:9x6:0.025`` or ``charuco:5x7:0.04:0.03:DICT_4X4_50``."""
        parts = text.strip().split(":")
        kind = parts[0].lower()
        try:
            cols_s, rows_s = parts[1].lower().split("x")
            cols, rows, square = int(cols_s), int(rows_s), float(parts[2])
            if kind == "chessboard" and len(parts) == 3:
                board = cls("chessboard", cols, rows, square)
            elif kind == "charuco" and len(parts) == 5:
                board = cls("charuco", cols, rows, square, float(parts[3]), parts[4].upper())
            else:
                raise ValueError("wrong number of fields")
        except (IndexError, ValueError) as exc:
            raise BoardError(f"board '{text}': expected chessboard:COLSxROWS:SQUARE or "
                             f"charuco:COLSxROWS:SQUARE:MARKER:DICT ({exc})") from exc
        if min(board.cols, board.rows) < 2 or not board.square > 0:
            raise BoardError(f"board '{text}': at least 2 x 2 and a square side > 0")
        if board.kind == "charuco":
            if not 0 < board.marker < board.square:
                raise BoardError(f"board '{text}': the marker side must be > 0 and smaller than the square")
            if not hasattr(cv2.aruco, board.dictionary):
                raise BoardError(f"board '{text}': unknown ArUco dictionary '{board.dictionary}' "
                                 "(e.g. DICT_4X4_50, DICT_5X5_100, DICT_6X6_250)")
        return board

    def spec(self) -> str:
        if self.kind == "chessboard":
            return f"chessboard:{self.cols}x{self.rows}:{self.square:g}"
        return f"charuco:{self.cols}x{self.rows}:{self.square:g}:{self.marker:g}:{self.dictionary}"

    def charuco(self) -> cv2.aruco.CharucoBoard:
        dictionary = cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, self.dictionary))
        return cv2.aruco.CharucoBoard((self.cols, self.rows), self.square, self.marker, dictionary)

    def object_points(self) -> NDArray[np.float64]:
        """(n_corners, 3) the corners on the board's plane (z = 0) [calibration unit]."""
        if self.kind == "charuco":
            return np.asarray(self.charuco().getChessboardCorners(), dtype=float).reshape(-1, 3)
        grid = np.mgrid[0: self.cols, 0: self.rows].T.reshape(-1, 2) * self.square
        return np.hstack([grid, np.zeros((len(grid), 1))])


@dataclass(frozen=True)
class Detection:
    """Board corners found in one image.

    Attributes:
        ids: (k,) indices of the corners found into :meth:`Board.object_points`.
        pixels: (k, 2) their positions [px].
        size: (width, height) of the image.
    """

    ids: NDArray[np.int_]
    pixels: NDArray[np.float64]
    size: tuple[int, int]


def detect(image: NDArray, board: Board) -> Detection | None:
    """The board's corners in a (grey or colour) image, or None when it is not found."""
    grey = image if image.ndim == 2 else cv2.cvtColor(image, cv2.COLOR_BGR2GRAY)
    size = (int(grey.shape[1]), int(grey.shape[0]))
    if board.kind == "chessboard":
        flags = cv2.CALIB_CB_ADAPTIVE_THRESH | cv2.CALIB_CB_NORMALIZE_IMAGE
        found, corners = cv2.findChessboardCorners(grey, (board.cols, board.rows), flags=flags)
        if not found:
            return None
        corners = cv2.cornerSubPix(grey, corners, (SUBPIX_WINDOW, SUBPIX_WINDOW), (-1, -1), SUBPIX_CRITERIA)
        return Detection(np.arange(board.cols * board.rows), np.asarray(corners, dtype=float).reshape(-1, 2), size)
    detector = cv2.aruco.CharucoDetector(board.charuco())
    corners, ids, _, _ = detector.detectBoard(grey)
    if ids is None or len(ids) < MIN_CHARUCO_CORNERS:
        return None
    return Detection(np.asarray(ids, dtype=int).reshape(-1), np.asarray(corners, dtype=float).reshape(-1, 2), size)

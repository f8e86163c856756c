"""Calibration boards: the ``--board`` spec, the board's corner geometry, and corner detection in images.

Two kinds of planar board are supported, both described by their *squares* (not inner corners):

``charuco:COLSxROWS:SQUARE_M:MARKER_M[:DICT]``
    An OpenCV ChArUco board (``cv2.aruco.CharucoBoard``, OpenCV ≥ 4.6 pattern) of COLS × ROWS squares of
    side SQUARE_M metres with ArUco markers of side MARKER_M in the white squares, from dictionary DICT
    (``DICT_4X4_50`` by default; ``5X5_100``, ``DICT_APRILTAG_36h11`` … also accepted). Partial views work:
    every detected corner carries its id.
``chessboard:COLSxROWS:SQUARE_M``
    A plain chessboard of COLS × ROWS squares, detected only when wholly visible. COLS + ROWS must be odd
    (e.g. 9x6): a board with an even sum looks the same turned by 180°, so its corners could be numbered
    from either end in different cameras.

Board frame (metres): origin at the outer top-left corner of the printed pattern, x along the COLS
direction, y along the ROWS direction (down the printed image), z = x × y into the board (away from
whoever looks at the printed face). Square (i, j) is black when i + j is even (OpenCV's convention). Inner
corner ``id = (j − 1)·(COLS − 1) + (i − 1)`` sits at ``(i·SQUARE_M, j·SQUARE_M, 0)`` for i = 1 … COLS − 1,
j = 1 … ROWS − 1 — the same numbering as ``CharucoBoard.getChessboardCorners``.

Detection (:class:`CornerDetector`): ``cv2.aruco.CharucoDetector`` (markers refined to sub-pixel, corners
interpolated by local homographies and refined), then each corner refined again by ``cornerSubPix`` with the
largest window that stays clear of the markers (:func:`refine_charuco`); or ``cv2.findChessboardCorners`` +
``cornerSubPix`` with a window of a third of the corner spacing (:func:`refine_corners`).
"""

from __future__ import annotations

import re
from dataclasses import dataclass

import cv2
import numpy as np

from stereo.errors import InputError

DEFAULT_DICTIONARY = "DICT_4X4_50"
_SUBPIX_CRITERIA = (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, 60, 1e-4)


@dataclass(frozen=True)
class BoardSpec:
    """A calibration board (module docstring). Lengths in metres; ``dictionary`` only for ChArUco."""

    kind: str  # "charuco" or "chessboard"
    cols: int
    rows: int
    square_m: float
    marker_m: float | None = None
    dictionary: str | None = None

    @property
    def n_corners(self) -> int:
        """Number of inner corners, (COLS − 1)·(ROWS − 1)."""
        return (self.cols - 1) * (self.rows - 1)

    @property
    def size_m(self) -> tuple[float, float]:
        """(width, height) of the printed pattern in metres."""
        return self.cols * self.square_m, self.rows * self.square_m

    def corner_points(self) -> np.ndarray:
        """(N, 3) board-frame positions (m) of the inner corners, indexed by corner id."""
        i, j = np.meshgrid(np.arange(1, self.cols), np.arange(1, self.rows))
        return np.stack([i.ravel() * self.square_m, j.ravel() * self.square_m, np.zeros(i.size)], axis=1)

    def text(self) -> str:
        """The spec in ``--board`` syntax."""
        if self.kind == "chessboard":
            return f"chessboard:{self.cols}x{self.rows}:{self.square_m:g}"
        return f"charuco:{self.cols}x{self.rows}:{self.square_m:g}:{self.marker_m:g}:{self.dictionary}"


def _dictionary_id(name: str) -> int:
    key = name.upper()
    key = key if key.startswith("DICT_") else f"DICT_{key}"
    value = getattr(cv2.aruco, key, None)
    if not isinstance(value, int):
        known = sorted(n[5:] for n in dir(cv2.aruco) if n.startswith("DICT_") and n.upper() == n)
        raise InputError(f"--board: unknown ArUco dictionary '{name}' (expected one of {', '.join(known)})")
    return value


def parse_board(text: str) -> BoardSpec:
    """Parse ``--board`` (module docstring); InputError naming ``--board`` and what is wrong."""
    usage = "expected charuco:COLSxROWS:SQUARE_M:MARKER_M[:DICT] or chessboard:COLSxROWS:SQUARE_M"
    parts = str(text).strip().split(":")
    kind = parts[0].lower()
    if kind not in ("charuco", "chessboard") or len(parts) < 3:
        raise InputError(f"--board: {usage}, found '{text}'")
    expected_parts = (4, 5) if kind == "charuco" else (3,)
    if len(parts) not in expected_parts:
        raise InputError(f"--board: {usage}, found '{text}'")
    size = re.fullmatch(r"\s*(\d+)\s*[xX×]\s*(\d+)\s*", parts[1])
    if size is None:
        raise InputError(f"--board: the size must be COLSxROWS squares such as 7x5, found '{parts[1]}'")
    cols, rows = int(size.group(1)), int(size.group(2))
    if cols < 3 or rows < 3:
        raise InputError(f"--board: a board needs at least 3x3 squares, found {cols}x{rows}")
    lengths = []
    for name, value in zip(("SQUARE_M", "MARKER_M"), parts[2:4], strict=False):
        try:
            length = float(value)
        except ValueError as e:
            raise InputError(f"--board: {name} must be a length in metres, found '{value}'") from e
        if not (np.isfinite(length) and 0 < length < 10):
            raise InputError(f"--board: {name} must be a length in metres in (0, 10), found '{value}'")
        lengths.append(length)
    if kind == "chessboard":
        if (cols + rows) % 2 == 0:
            raise InputError(f"--board: a {cols}x{rows} chessboard looks the same turned by 180°; use one with an "
                             "odd and an even number of squares (e.g. 9x6)")
        return BoardSpec("chessboard", cols, rows, lengths[0])
    square_m, marker_m = lengths
    if marker_m >= square_m:
        raise InputError(f"--board: MARKER_M ({marker_m:g}) must be smaller than SQUARE_M ({square_m:g})")
    name = parts[4] if len(parts) == 5 else DEFAULT_DICTIONARY
    dict_id = _dictionary_id(name)
    dictionary = cv2.aruco.getPredefinedDictionary(dict_id)
    needed = cols * rows // 2
    if dictionary.bytesList.shape[0] < needed:
        raise InputError(f"--board: a {cols}x{rows} ChArUco board needs {needed} markers but {name} has only "
                         f"{dictionary.bytesList.shape[0]}")
    canonical = next(n for n in dir(cv2.aruco) if n.startswith("DICT_") and getattr(cv2.aruco, n) == dict_id)
    return BoardSpec("charuco", cols, rows, square_m, marker_m, canonical)


def charuco_board(spec: BoardSpec) -> cv2.aruco.CharucoBoard:
    """The OpenCV ChArUco board of a ``charuco`` spec."""
    dictionary = cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, spec.dictionary))
    return cv2.aruco.CharucoBoard((spec.cols, spec.rows), spec.square_m, spec.marker_m, dictionary)


def board_image(spec: BoardSpec, px_per_square: int) -> np.ndarray:
    """The printed pattern (rows·p, cols·p) uint8, p = ``px_per_square``; pixel (r, c) covers board
    x ∈ [c, c + 1)·s/p, y ∈ [r, r + 1)·s/p (s the square side)."""
    shape = (spec.rows * px_per_square, spec.cols * px_per_square)
    if spec.kind == "charuco":
        return charuco_board(spec).generateImage(shape[::-1], marginSize=0, borderBits=1)
    j, i = np.indices(shape) // px_per_square
    return np.where((i + j) % 2 == 0, 0, 255).astype(np.uint8)


@dataclass(frozen=True)
class Detection:
    """Board corners found in one image: ``ids`` (M,) int corner ids, ``pixels`` (M, 2) float64 (x right,
    y down, pixel centres at integers); ``markers`` the ArUco markers found (ChArUco; −1 for chessboards)."""

    ids: np.ndarray
    pixels: np.ndarray
    markers: int = -1

    @property
    def count(self) -> int:
        return int(self.ids.size)


def empty_detection(markers: int = -1) -> Detection:
    return Detection(np.zeros(0, dtype=np.int64), np.zeros((0, 2)), markers)


class CornerDetector:
    """Finds the corners of one board in images; build once per board, call :meth:`detect` per image."""

    def __init__(self, spec: BoardSpec) -> None:
        self.spec = spec
        if spec.kind == "charuco":
            params = cv2.aruco.DetectorParameters()
            params.cornerRefinementMethod = cv2.aruco.CORNER_REFINE_SUBPIX
            charuco = cv2.aruco.CharucoParameters()
            charuco.tryRefineMarkers = True
            self._charuco = cv2.aruco.CharucoDetector(charuco_board(spec), charuco, params)

    def detect(self, image: np.ndarray) -> Detection:
        """Corners in ``image`` ((H, W) or (H, W, 3) uint8 BGR), refined to sub-pixel; empty if none."""
        gray = image if image.ndim == 2 else cv2.cvtColor(image, cv2.COLOR_BGR2GRAY)
        if self.spec.kind == "charuco":
            corners, ids, markers, _ = self._charuco.detectBoard(gray)
            n_markers = 0 if markers is None else len(markers)
            if ids is None or len(ids) < 4:
                return empty_detection(n_markers)
            ids = ids.ravel().astype(np.int64)
            pixels = corners.reshape(-1, 2).astype(np.float64)
            return Detection(ids, refine_charuco(gray, pixels, ids, self.spec), n_markers)
        found = self._chessboard(gray)
        if found.count == 0:
            return found
        return Detection(found.ids, refine_corners(gray, found.pixels), found.markers)

    def _chessboard(self, gray: np.ndarray) -> Detection:
        size = (self.spec.cols - 1, self.spec.rows - 1)
        flags = cv2.CALIB_CB_ADAPTIVE_THRESH | cv2.CALIB_CB_NORMALIZE_IMAGE
        ok, corners = cv2.findChessboardCorners(gray, size, flags=flags)
        if not ok:
            return empty_detection()
        pixels = corners.reshape(-1, 2).astype(np.float64)
        if _first_square_is_white(gray, pixels, size[0]):
            pixels = pixels[::-1].copy()  # numbered from the other end: turn by 180°
        return Detection(np.arange(len(pixels), dtype=np.int64), pixels)


def _first_square_is_white(gray: np.ndarray, pixels: np.ndarray, per_row: int) -> bool:
    """Whether square (1, 1) — between corners 0, 1, per_row, per_row + 1 — is brighter than square (2, 1)."""
    def mean_inside(quad: np.ndarray) -> float:
        centre = quad.mean(axis=0)
        shrunk = (centre + 0.5 * (quad - centre)).astype(np.int32)
        mask = np.zeros(gray.shape, np.uint8)
        cv2.fillConvexPoly(mask, shrunk, 1)
        return float(gray[mask > 0].mean()) if mask.any() else 0.0
    first = pixels[[0, 1, per_row + 1, per_row]]
    second = pixels[[1, 2, per_row + 2, per_row + 1]]
    return mean_inside(first) > mean_inside(second)


def refine_corners(gray: np.ndarray, pixels: np.ndarray) -> np.ndarray:
    """Saddle-point refinement (``cv2.cornerSubPix``) of (M, 2) corner pixels with a window of a third of
    the distance to the nearest other corner (3 to 11 px half-width). Returns (M, 2) float64."""
    if len(pixels) < 2:
        return pixels
    d = np.linalg.norm(pixels[:, None, :] - pixels[None, :, :], axis=2)
    np.fill_diagonal(d, np.inf)
    spacing = float(np.median(d.min(axis=1)))
    half = int(np.clip(spacing / 3, 3, 11))
    pts = pixels.astype(np.float32).reshape(-1, 1, 2).copy()
    cv2.cornerSubPix(gray, pts, (half, half), (-1, -1), _SUBPIX_CRITERIA)
    return pts.reshape(-1, 2).astype(np.float64)


def refine_charuco(gray: np.ndarray, pixels: np.ndarray, ids: np.ndarray, spec: BoardSpec,
                   max_move_px: float = 0.5) -> np.ndarray:
    """Saddle-point refinement of ChArUco corners (M, 2) with ids (M,), each with the largest window that
    stays clear of the markers: the white gap (SQUARE_M − MARKER_M)/2 around a corner, mapped into the image
    by the board→image homography of the detected corners (2 to 11 px half-width). A corner that would move
    by more than ``max_move_px`` (a window that caught a marker's edge) keeps OpenCV's position."""
    if len(pixels) < 4:
        return pixels
    board_xy = spec.corner_points()[ids, :2]
    H, _ = cv2.findHomography(board_xy, pixels)
    if H is None:
        return pixels
    gap = (spec.square_m - spec.marker_m) / 2
    around = board_xy[:, None, :] + gap * np.array([[1.0, 0.0], [-1.0, 0.0], [0.0, 1.0], [0.0, -1.0]])
    clear = cv2.perspectiveTransform(around.reshape(-1, 1, 2), H).reshape(-1, 4, 2)
    half = np.clip(np.floor(np.linalg.norm(clear - pixels[:, None], axis=2).min(axis=1)), 2, 11).astype(int)
    refined = pixels.copy()
    for h in np.unique(half):
        sel = half == h
        pts = pixels[sel].astype(np.float32).reshape(-1, 1, 2).copy()
        cv2.cornerSubPix(gray, pts, (int(h), int(h)), (-1, -1), _SUBPIX_CRITERIA)
        refined[sel] = pts.reshape(-1, 2)
    moved = np.linalg.norm(refined - pixels, axis=1) > max_move_px
    refined[moved] = pixels[moved]
    return refined

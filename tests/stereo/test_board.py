"""stereo.board: the --board spec, the corner geometry, and corner detection on exactly warped board images."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from stereo.board import CornerDetector, board_image, charuco_board, parse_board
from stereo.errors import InputError


def test_parse_charuco_defaults_and_canonical_dictionary():
    spec = parse_board("charuco:7x5:0.04:0.03")
    assert (spec.kind, spec.cols, spec.rows, spec.square_m, spec.marker_m) == ("charuco", 7, 5, 0.04, 0.03)
    assert spec.dictionary == "DICT_4X4_50"
    assert parse_board("ChArUco:7X5:0.04:0.03:5x5_100").dictionary == "DICT_5X5_100"
    assert parse_board("charuco:7x5:0.04:0.03:DICT_APRILTAG_36h11").dictionary.upper() == "DICT_APRILTAG_36H11"
    assert spec.n_corners == 24 and spec.size_m == pytest.approx((0.28, 0.20))
    assert parse_board(spec.text()) == spec


def test_parse_chessboard():
    spec = parse_board("chessboard:9x6:0.025")
    assert (spec.kind, spec.cols, spec.rows, spec.square_m, spec.marker_m) == ("chessboard", 9, 6, 0.025, None)
    assert parse_board(spec.text()) == spec


@pytest.mark.parametrize(("text", "message"), [
    ("charuco", "expected charuco:"),
    ("grid:7x5:0.04", "expected charuco:"),
    ("charuco:7x5:0.04", "expected charuco:"),
    ("chessboard:9x6:0.025:0.01", "expected charuco:"),
    ("charuco:7by5:0.04:0.03", "COLSxROWS"),
    ("charuco:2x5:0.04:0.03", "at least 3x3"),
    ("charuco:7x5:four:0.03", "SQUARE_M must be a length"),
    ("charuco:7x5:0.04:-1", "MARKER_M must be a length"),
    ("charuco:7x5:0.04:0.05", "must be smaller than SQUARE_M"),
    ("charuco:7x5:0.04:0.03:DICT_9X9_1", "unknown ArUco dictionary"),
    ("charuco:15x15:0.04:0.03:4X4_50", "needs 112 markers"),
    ("chessboard:8x6:0.025", "looks the same turned by 180°"),
])
def test_parse_errors_name_the_option(text, message):
    with pytest.raises(InputError, match="--board") as info:
        parse_board(text)
    assert message in str(info.value)


def test_corner_points_match_opencv_charuco_numbering():
    spec = parse_board("charuco:7x5:0.04:0.03")
    np.testing.assert_allclose(spec.corner_points(), charuco_board(spec).getChessboardCorners(), atol=1e-7)


def _warp(spec, H_board_to_image: np.ndarray, size=(640, 480), px_per_square=100, factor=4):
    """The board image seen through a homography (board metres → pixels) on a grey background, rendered at
    ``factor``× the resolution and area-averaged down (anti-aliased), mildly blurred."""
    pattern = board_image(spec, px_per_square)
    pad = px_per_square // 2
    paper = cv2.copyMakeBorder(pattern, pad, pad, pad, pad, cv2.BORDER_CONSTANT, value=255)
    s = spec.square_m / px_per_square  # metres per texel; texel centre (c, r) ↔ board ((c + .5)·s − margin, …)
    texel_to_board = np.array([[s, 0, 0.5 * s - pad * s], [0, s, 0.5 * s - pad * s], [0, 0, 1]])
    fine = np.array([[factor, 0, (factor - 1) / 2], [0, factor, (factor - 1) / 2], [0, 0, 1]])
    big = cv2.warpPerspective(paper, fine @ H_board_to_image @ texel_to_board, (size[0] * factor, size[1] * factor),
                              flags=cv2.INTER_LINEAR, borderValue=110)
    image = cv2.resize(big, size, interpolation=cv2.INTER_AREA)
    return cv2.GaussianBlur(image, (0, 0), 0.6)


def _homography(angle_deg: float, tilt: float, shift=(120.0, 90.0), scale=1400.0) -> np.ndarray:
    a = np.radians(angle_deg)
    R = np.array([[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1]])
    return np.array([[scale, 0, shift[0]], [0, scale, shift[1]], [tilt, 0.0, 1.0]]) @ R


@pytest.mark.parametrize("angle", [0.0, 12.0, 180.0])
def test_charuco_corners_found_to_a_tenth_of_a_pixel(angle):
    spec = parse_board("charuco:7x5:0.04:0.03")
    H = _homography(angle, 0.3, shift=(520.0, 400.0) if angle == 180.0 else (120.0, 90.0))
    det = CornerDetector(spec).detect(_warp(spec, H))
    assert det.count >= 20 and det.markers >= 15
    truth = cv2.perspectiveTransform(spec.corner_points()[det.ids, None, :2], H).reshape(-1, 2)
    assert np.max(np.linalg.norm(det.pixels - truth, axis=1)) < 0.1


@pytest.mark.parametrize("angle", [5.0, 185.0])
def test_chessboard_numbering_survives_a_half_turn(angle):
    spec = parse_board("chessboard:8x5:0.04")
    H = _homography(angle, 0.2, shift=(500.0, 380.0) if angle > 90 else (150.0, 110.0), scale=1200.0)
    det = CornerDetector(spec).detect(_warp(spec, H))
    assert det.count == spec.n_corners
    truth = cv2.perspectiveTransform(spec.corner_points()[det.ids, None, :2], H).reshape(-1, 2)
    assert np.max(np.linalg.norm(det.pixels - truth, axis=1)) < 0.1


def test_no_board_gives_an_empty_detection():
    blank = np.full((480, 640), 128, np.uint8)
    for text in ("charuco:7x5:0.04:0.03", "chessboard:8x5:0.04"):
        det = CornerDetector(parse_board(text)).detect(blank)
        assert det.count == 0 and det.pixels.shape == (0, 2)


def test_wrong_dictionary_finds_no_markers():
    spec = parse_board("charuco:7x5:0.04:0.03")
    image = _warp(spec, _homography(0.0, 0.2))
    det = CornerDetector(parse_board("charuco:7x5:0.04:0.03:DICT_6X6_250")).detect(image)
    assert det.count == 0 and det.markers == 0

"""A pair's calibration error read off the floor of the empty scene: its disparity offset.

A small error in the rotation of a partner camera about the axis across its baseline (a yaw of camera 1 for the
horizontal pair, a pitch of camera 2 for the vertical one) shifts every rectified disparity by about
f·tan(error): 1 px for 0.1° at f = 554 px. At 16 px of disparity that is 6 % of the range, 20 cm at 3.5 m, and
the two pairs then disagree beyond the fusion's tolerance (:mod:`stereo.triangulate`), so most points are
dropped or biased: on the robustness benchmark's reference walk, camera 1 turned by 0.1° in ``rig.yaml``
tracked at 120.9 mm (12.8 mm as calibrated), 0.3° at 905 mm.

The floor z = 0 (the rig's contract) shows the offset. For each rectified-left pixel of a pair whose ray meets
the floor inside the pair's search, the floor's disparity f·B/Z is known from the rig; the disparity measured
on the background images differs from it by the pair's offset plus noise. The floor's pixels make a sharp
peak in the histogram of (measured − expected) — the walls and everything else differ from the floor's
disparity by a spread of amounts — measured as a constant, and fitted with one and, apart from it, a floor
slightly off z = 0 (:class:`FloorOffset`); the stereo stage takes an offset out only where both say so
(:mod:`stereo.pipeline`). Each pair is measured on its own, so a wrong camera 1 does not move the vertical
pair.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from stereo.disparity import SGBMParams, compute_disparity
from stereo.rectify import RectifiedPair, rectify_images

MAX_OFFSET_PX = 5.0  # offsets searched: ±0.5° of rotation error at f = 554 px
PEAK_HALF_WIDTH_PX = 0.3  # the floor's pixels around the histogram's mode
MIN_FLOOR_PIXELS = 2000  # fewer floor pixels in the peak: no estimate (floor unseen or untextured)
BIN_PX = 0.05


@dataclass(frozen=True)
class FloorOffset:
    """What the floor of the empty scene says of a pair (pixels of disparity, measured − true; metres).

    ``constant``: the median of (measured − expected) over the floor's peak, the offset if nothing else is
    wrong. A rotation error shifts the floor's disparities by about one amount; a floor that is not quite at
    z = 0 by an amount proportional to the disparity d (a floor at z = h_f seen from a camera h above z = 0:
    d·h_f/h). ``fitted``, ``floor_z``: the offset a and the floor's height h_f of a + b·d fitted to the peak,
    which tells the two apart where the floor spans a range of depths (the peak taken again about the fit,
    three times). On the robustness walk's rig with its world 3 cm higher, constant −0.38 px, fitted −0.06 px,
    floor_z −0.024 m; with camera 1 turned 0.1°, constant 0.98 px (f·tan 0.1° = 0.97), fitted 1.04. Over a
    narrow range of the floor's depths (a long lens) the fit is the less certain: on calibrated rigs, fitted
    up to 0.24 px where constant stays within 0.06. ``pixels``: the floor pixels in the peak."""

    constant: float
    fitted: float
    floor_z: float
    pixels: int


def floor_disparities(pair: RectifiedPair, params: SGBMParams) -> np.ndarray:
    """(H, W) float32 the disparity f·B/Z of the floor z = 0 at each rectified-left pixel of ``pair``, NaN where
    the pixel's ray does not meet the floor in front of the camera within the pair's search."""
    w, h = pair.size
    k = pair.K_rect
    u, v = np.meshgrid(np.arange(w, dtype=np.float64), np.arange(h, dtype=np.float64))
    rays = np.stack([(u - k[0, 2]) / k[0, 0], (v - k[1, 2]) / k[1, 1], np.ones_like(u)], axis=-1)  # Z = 1
    world = rays @ pair.rect_R  # rectified-left frame → world directions (rect_Rᵀ · ray), (H, W, 3)
    centre = -pair.rect_R.T @ pair.rect_t
    with np.errstate(divide="ignore", invalid="ignore"):
        depth = -centre[2] / world[..., 2]  # Z along the rectified axis where the ray meets z = 0
        disparity = pair.focal_px * pair.baseline_m / depth
    inside = (depth > 0) & (disparity >= params.min_disparity) & (disparity < params.max_disparity)
    return np.where(inside, disparity, np.nan).astype(np.float32)


def floor_disparity_offset(pair: RectifiedPair, params: SGBMParams, matcher: cv2.StereoSGBM,
                           left_grey: np.ndarray, right_grey: np.ndarray) -> FloorOffset | None:
    """The pair's disparity offset on the floor of the empty scene (:class:`FloorOffset`), None where fewer
    than :data:`MIN_FLOOR_PIXELS` floor pixels are in the peak. left_grey, right_grey: the background images of
    the pair's cameras (H, W) uint8."""
    expected = floor_disparities(pair, params)
    if np.count_nonzero(np.isfinite(expected)) < MIN_FLOOR_PIXELS:
        return None
    left, right = rectify_images(pair, left_grey, right_grey)
    measured = compute_disparity(matcher, params, left, right)
    seen = np.isfinite(measured) & np.isfinite(expected)
    diff = (measured - expected)[seen].astype(np.float64)
    e = expected[seen].astype(np.float64)
    near = np.abs(diff) <= MAX_OFFSET_PX
    if np.count_nonzero(near) < MIN_FLOOR_PIXELS:
        return None
    counts, edges = np.histogram(diff[near], bins=int(round(2 * MAX_OFFSET_PX / BIN_PX)),
                                 range=(-MAX_OFFSET_PX, MAX_OFFSET_PX))
    mode = 0.5 * (edges[np.argmax(counts)] + edges[np.argmax(counts) + 1])
    peak = np.abs(diff - mode) <= PEAK_HALF_WIDTH_PX
    if np.count_nonzero(peak) < MIN_FLOOR_PIXELS:
        return None
    constant, pixels = float(np.median(diff[peak])), int(np.count_nonzero(peak))
    coef = np.array([constant, 0.0])
    for _ in range(3):  # a + b·d over the peak, the peak taken again about the fit
        design = np.stack([np.ones(np.count_nonzero(peak)), e[peak]], axis=1)
        coef = np.linalg.lstsq(design, diff[peak], rcond=None)[0]
        peak = np.abs(diff - (coef[0] + coef[1] * e)) <= PEAK_HALF_WIDTH_PX
        if np.count_nonzero(peak) < MIN_FLOOR_PIXELS:
            return FloorOffset(constant, constant, 0.0, pixels)
    height = float(coef[1]) * float((-pair.rect_R.T @ pair.rect_t)[2])  # the error d·h_f/h: h_f = b·h
    return FloorOffset(constant, float(coef[0]), height, pixels)

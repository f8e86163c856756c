"""A pair's calibration error read off the floor of the empty scene: its constant disparity offset.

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
disparity by a spread of amounts — whose centre (the median within :data:`PEAK_HALF_WIDTH_PX` of the mode) is
the offset. Each pair is measured on its own, so a wrong camera 1 does not move the vertical pair.
"""

from __future__ import annotations

import cv2
import numpy as np

from stereo.disparity import SGBMParams, compute_disparity
from stereo.rectify import RectifiedPair, rectify_images

MAX_OFFSET_PX = 5.0  # offsets searched: ±0.5° of rotation error at f = 554 px
PEAK_HALF_WIDTH_PX = 0.3  # the floor's pixels around the histogram's mode
MIN_FLOOR_PIXELS = 2000  # fewer floor pixels in the peak: no estimate (floor unseen or untextured)
BIN_PX = 0.05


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
                           left_grey: np.ndarray, right_grey: np.ndarray) -> tuple[float | None, int]:
    """The pair's disparity offset (pixels, measured − true) on the floor of the empty scene, and the floor
    pixels it rests on; None where fewer than :data:`MIN_FLOOR_PIXELS` are in the peak. left_grey, right_grey:
    the background images of the pair's cameras (H, W) uint8."""
    expected = floor_disparities(pair, params)
    if np.count_nonzero(np.isfinite(expected)) < MIN_FLOOR_PIXELS:
        return None, 0
    left, right = rectify_images(pair, left_grey, right_grey)
    measured = compute_disparity(matcher, params, left, right)
    diff = (measured - expected)[np.isfinite(measured) & np.isfinite(expected)]
    diff = diff[np.abs(diff) <= MAX_OFFSET_PX]
    if len(diff) < MIN_FLOOR_PIXELS:
        return None, len(diff)
    counts, edges = np.histogram(diff, bins=int(round(2 * MAX_OFFSET_PX / BIN_PX)), range=(-MAX_OFFSET_PX,
                                                                                          MAX_OFFSET_PX))
    mode = 0.5 * (edges[np.argmax(counts)] + edges[np.argmax(counts) + 1])
    peak = diff[np.abs(diff - mode) <= PEAK_HALF_WIDTH_PX]
    if len(peak) < MIN_FLOOR_PIXELS:
        return None, len(peak)
    return float(np.median(peak)), len(peak)

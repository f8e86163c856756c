"""Dense disparity with OpenCV's semi-global block matching (Hirschmüller 2008) on a rectified pair.

Conventions: the left image is the reference; a pixel at column u matches the right image at ``u − d`` with
``d = f·B/Z`` pixels (see :mod:`stereo.rectify`). Disparities are subpixel: SGBM's 1/16-pixel parabolic
fit, then a gradient-based refinement free of that fit's pixel-locking bias (:func:`refine_disparity`). Invalid
pixels — failed uniqueness, left–right check (``disp12MaxDiff``), speckles, the unmatched left border —
are NaN.

Defaults suit 640×480 images of people 2–6 m away: the disparity search covers exactly the depth range
``[min_depth_m, max_depth_m]`` (so SGBM spends no time on impossible depths), a 5-pixel block, P1/P2 from
the OpenCV sample's rule (8·n·b², 32·n·b² for n = 1 grey channel), uniqueness 10 %, speckle windows of
100 px with 2 px range, and mode SGBM_3WAY (fast, multi-threaded).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

MODES = {"sgbm": cv2.STEREO_SGBM_MODE_SGBM, "sgbm_3way": cv2.STEREO_SGBM_MODE_SGBM_3WAY,
         "hh": cv2.STEREO_SGBM_MODE_HH, "hh4": cv2.STEREO_SGBM_MODE_HH4}


@dataclass(frozen=True)
class SGBMParams:
    """StereoSGBM settings (pixels unless stated). ``min_disparity + num_disparities`` bounds the search."""

    min_disparity: int
    num_disparities: int
    block_size: int = 5
    p1: int = 8 * 5 * 5
    p2: int = 32 * 5 * 5
    disp12_max_diff: int = 1
    pre_filter_cap: int = 31
    uniqueness_ratio: int = 10
    speckle_window_size: int = 100
    speckle_range: int = 2
    mode: str = "sgbm_3way"
    refine_window: int = 7

    @property
    def max_disparity(self) -> int:
        return self.min_disparity + self.num_disparities


def sgbm_params_for(focal_px: float, baseline_m: float, *, min_depth_m: float = 1.5, max_depth_m: float = 8.0,
                    block_size: int = 5, uniqueness_ratio: int = 10, speckle_window_size: int = 100,
                    speckle_range: int = 2, disp12_max_diff: int = 1, mode: str = "sgbm_3way",
                    refine_window: int = 7) -> SGBMParams:
    """SGBM settings whose disparity range covers depths ``[min_depth_m, max_depth_m]`` for this pair.

    ``d = f·B/Z``: ``min_disparity = ⌊f·B/max_depth⌋ − 1`` and ``num_disparities`` the smallest multiple of
    16 reaching ``⌈f·B/min_depth⌉ + 1``. With f = 500 px and B = 0.1 m, 1.5–8 m gives 5 + 32 disparities.
    """
    if not 0 < min_depth_m < max_depth_m:
        raise ValueError(f"need 0 < min_depth_m < max_depth_m, got {min_depth_m}, {max_depth_m}")
    if mode not in MODES:
        raise ValueError(f"mode must be one of {sorted(MODES)}, got {mode!r}")
    if block_size % 2 == 0 or block_size < 1:
        raise ValueError(f"block_size must be odd and positive, got {block_size}")
    fb = focal_px * baseline_m
    d_min = max(0, math.floor(fb / max_depth_m) - 1)
    d_max = math.ceil(fb / min_depth_m) + 1
    num = max(16, 16 * math.ceil((d_max - d_min) / 16))
    return SGBMParams(min_disparity=d_min, num_disparities=num, block_size=block_size, p1=8 * block_size ** 2,
                      p2=32 * block_size ** 2, disp12_max_diff=disp12_max_diff, uniqueness_ratio=uniqueness_ratio,
                      speckle_window_size=speckle_window_size, speckle_range=speckle_range, mode=mode,
                      refine_window=refine_window)


def make_matcher(params: SGBMParams) -> cv2.StereoSGBM:
    """A ``cv2.StereoSGBM`` configured with ``params`` (one per pair; they are not shared across threads)."""
    return cv2.StereoSGBM_create(
        minDisparity=params.min_disparity, numDisparities=params.num_disparities, blockSize=params.block_size,
        P1=params.p1, P2=params.p2, disp12MaxDiff=params.disp12_max_diff, preFilterCap=params.pre_filter_cap,
        uniquenessRatio=params.uniqueness_ratio, speckleWindowSize=params.speckle_window_size,
        speckleRange=params.speckle_range, mode=MODES[params.mode])


def match_window(params: SGBMParams, roi: tuple[int, int, int, int] | None,
                 size: tuple[int, int]) -> tuple[int, int, int, int]:
    """The part ``(x0, y0, x1, y1)`` of both rectified images SGBM reads to match ``roi`` of the left image.

    It extends the ROI leftwards by the disparity search range (the right image's candidates) and by two
    block sizes all round (the matching windows and SGBM's path costs). size: (width, height) of the grid.
    """
    w, h = size
    x0, y0, x1, y1 = roi if roi is not None else (0, 0, w, h)
    pad = 2 * params.block_size
    return (max(0, x0 - params.max_disparity - pad), max(0, y0 - pad), min(w, x1 + pad), min(h, y1 + pad))


def compute_disparity(matcher: cv2.StereoSGBM, params: SGBMParams, left: np.ndarray, right: np.ndarray,
                      roi: tuple[int, int, int, int] | None = None) -> np.ndarray:
    """Disparity of the left image, (H, W) float32 pixels, NaN where invalid (SGBM, then
    :func:`refine_disparity` unless ``params.refine_window`` is 0).

    left, right: rectified (H, W) uint8 grey images (only their :func:`match_window` is read, so a caller
    may fill just that part). roi: ``(x0, y0, x1, y1)`` of the left image to match (half-open); outside it
    the result is NaN.
    """
    h, w = left.shape[:2]
    out = np.full((h, w), np.nan, dtype=np.float32)
    if roi is None:
        roi = (0, 0, w, h)
    x0, y0, x1, y1 = (int(v) for v in roi)
    if x1 <= x0 or y1 <= y0:
        return out
    cx0, cy0, cx1, cy1 = match_window(params, roi, (w, h))
    crop_l = np.ascontiguousarray(left[cy0:cy1, cx0:cx1])
    crop_r = np.ascontiguousarray(right[cy0:cy1, cx0:cx1])
    raw = matcher.compute(crop_l, crop_r)
    disp = raw.astype(np.float32) * (1.0 / cv2.StereoMatcher_DISP_SCALE)
    disp[raw < params.min_disparity * cv2.StereoMatcher_DISP_SCALE] = np.nan
    # the first max_disparity columns of the crop cannot be matched (their window leaves the right image)
    disp[:, : params.max_disparity] = np.nan
    if params.refine_window > 0:
        disp = refine_disparity(crop_l, crop_r, disp, window=params.refine_window)
    oy0, ox0 = y0 - cy0, x0 - cx0
    out[y0:y1, x0:x1] = disp[oy0: oy0 + (y1 - y0), ox0: ox0 + (x1 - x0)]
    return out


def disparity_sigma(disparity: np.ndarray, *, window: int = 5, floor_px: float = 0.25) -> np.ndarray:
    """Per-pixel disparity uncertainty (H, W) float32 pixels: √(floor² + local variance over a window).

    The local variance of the valid disparities in a ``window``×``window`` box measures how noisy (or how
    steep) the surface is there; ``floor_px`` is the matching noise of an ideal textured surface. NaN where
    the disparity is NaN. This is the confidence used by the trinocular fusion (:mod:`stereo.triangulate`).
    """
    valid = np.isfinite(disparity)
    d = np.where(valid, disparity, 0.0).astype(np.float32)
    n = cv2.boxFilter(valid.astype(np.float32), -1, (window, window), normalize=False)
    s1 = cv2.boxFilter(d, -1, (window, window), normalize=False)
    s2 = cv2.boxFilter(d * d, -1, (window, window), normalize=False)
    n_safe = np.maximum(n, 1.0)
    var = np.maximum(s2 / n_safe - (s1 / n_safe) ** 2, 0.0)
    sigma = np.sqrt(floor_px ** 2 + var).astype(np.float32)
    sigma[~valid] = np.nan
    return sigma


# five-point central derivative (f(x−2) − 8f(x−1) + 8f(x+1) − f(x+2))/12: exact to 4th order
_DERIVATIVE_5 = np.array([[1.0, -8.0, 0.0, 8.0, -1.0]], dtype=np.float32) / 12.0
# refine_disparity's start: neighbours farther than this from a pixel's window mean are across a depth edge
EDGE_PX = 0.5


def refine_disparity(left: np.ndarray, right: np.ndarray, disparity: np.ndarray, *, window: int = 7,
                     iterations: int = 2, max_step_px: float = 1.0) -> np.ndarray:
    """Gradient-based subpixel refinement of a disparity map, removing SGBM's "pixel-locking" bias.

    SGBM's parabola fit on its matching cost pulls disparities towards integers (errors up to ±0.3 px, i.e.
    several centimetres at 3 m with a 10 cm baseline). Here the disparity is a smooth field, started at the
    mean of SGBM's valid disparities over each pixel's ``window``×``window`` box (over the neighbours within
    :data:`EDGE_PX` of a first mean, so not across a depth edge: from the plain mean 88 % of a rendered box's
    points lay within 3 cm of its faces, 92 % so, 93 % from each pixel's own value), and refined by Gauss–Newton
    steps of a 1-D Lucas–Kanade fit: each pixel's right-image sample ``R(u − d, v)`` is linearised in d and,
    over its window, the correction δ and an intensity offset b minimise ``Σ (L − R(u − d) + G·δ − b)²``
    with ``G = ∂R/∂x`` (the offset absorbs exposure differences between cameras). The warp is bicubic and
    the derivative a five-point stencil: with bilinear warps and 3-point derivatives the correction itself
    is biased by a few hundredths of a pixel.

    The warp is the smooth field, not each pixel's own SGBM value (as until session 12, over 9-pixel windows,
    one step): warped by their own pixel-locked values, the window's pixels are linearised about points up
    to ±0.5 px apart, and the fit kept part of their bias. On a person 6 m away (disparity 9 px) the cloud's
    mean range error then wandered by ±2–4 cm from frame to frame as the person's disparity crossed whole
    pixels (RMS over the frames 16 mm; 43 mm without any refinement); now 10 mm, and the oblique skin and the
    feet are measured 3–9 mm less far behind the skin. The price is noise: SGBM's own values are smoother
    than a 7-pixel fit where the texture is weak, so the sample walk's points lie 14 mm from the skin
    (median) against 11.5 before; the tracks, which average thousands of points a frame, gain
    (``benchmarks/README.md``, Tracking, session 12). Steps larger than ``max_step_px`` and ill-conditioned
    windows leave the pixel invalid (NaN).

    left, right: (H, W) uint8 rectified grey images; disparity: (H, W) float32 pixels, NaN invalid.
    Returns the refined (H, W) float32 disparity.
    """
    valid = np.isfinite(disparity)
    if not valid.any():
        return disparity
    L = left.astype(np.float32)
    Rimg = right.astype(np.float32)
    grad = cv2.filter2D(Rimg, cv2.CV_32F, _DERIVATIVE_5)
    h, w = disparity.shape
    xs = np.arange(w, dtype=np.float32)[None, :]
    ys = np.broadcast_to(np.arange(h, dtype=np.float32)[:, None], (h, w))
    wts = valid.astype(np.float32)
    box = (window, window)
    n = cv2.boxFilter(wts, -1, box, normalize=False)
    # the start: each pixel's window mean of SGBM's valid disparities, taken again over the neighbours within
    # EDGE_PX of that mean (not across a depth edge); a pixel itself that far from it keeps its own value
    sgbm = np.where(valid, disparity, 0.0).astype(np.float32)
    mean = cv2.boxFilter(sgbm, -1, box, normalize=False) / np.maximum(n, 1.0)
    near = valid & (np.abs(sgbm - mean) < EDGE_PX)
    w_near = near.astype(np.float32)
    n_near = cv2.boxFilter(w_near, -1, box, normalize=False)
    mean = cv2.boxFilter(sgbm * w_near, -1, box, normalize=False) / np.maximum(n_near, 1.0)
    d = np.where(near, mean, sgbm).astype(np.float32)
    for _ in range(iterations):
        map_x = xs - d
        Rw = cv2.remap(Rimg, map_x, ys, cv2.INTER_CUBIC, borderMode=cv2.BORDER_REPLICATE)
        G = cv2.remap(grad, map_x, ys, cv2.INTER_CUBIC, borderMode=cv2.BORDER_REPLICATE) * wts
        e = (L - Rw) * wts
        sgg = cv2.boxFilter(G * G, -1, box, normalize=False)
        sg = cv2.boxFilter(G, -1, box, normalize=False)
        sge = cv2.boxFilter(G * e, -1, box, normalize=False)
        se = cv2.boxFilter(e, -1, box, normalize=False)
        det = sgg * n - sg * sg
        with np.errstate(divide="ignore", invalid="ignore"):
            step = -(n * sge - sg * se) / det
        good = valid & (det > 1e-3 * np.maximum(n, 1.0) ** 2) & (np.abs(step) <= max_step_px)
        d = np.where(good, d + step, d)
        valid = good
        wts = valid.astype(np.float32)
        n = cv2.boxFilter(wts, -1, box, normalize=False)
    out = np.where(valid, d, np.nan).astype(np.float32)
    return out

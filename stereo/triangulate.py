"""Disparity → range and 3-D points, and the trinocular fusion of the two pairs.

Both pairs share the reference camera 0, so every pixel of a rectified-left grid is a ray from camera 0's
optical centre, and the *range* along it (distance from the centre, metres) is the same whichever pair
measured it. For a pixel (u, v) of a pair with shared intrinsics ``K_rect`` (focal f, principal point c),
baseline B and disparity d::

    Z = f·B/d,   ray = ((u − cx)/f, (v − cy)/f, 1),   r = Z·|ray|,   σ_r = r·σ_d/d        (1)

(σ_r from first-order propagation of the disparity uncertainty σ_d, :func:`stereo.disparity.disparity_sigma`).

Fusion rule (:func:`fuse_ranges`), on one grid after the other pair's range map has been resampled onto it
(:func:`stereo.rectify.grid_transfer_maps`), pixel by pixel:

* both pairs measured it and agree, ``|r_a − r_b| ≤ max(tol_m, k·√(σ_a² + σ_b²))`` → the inverse-variance
  weighted mean ``(r_a/σ_a² + r_b/σ_b²)/(1/σ_a² + 1/σ_b²)``;
* both measured it and disagree → dropped (one of them matched an occluded or repeated pattern, and we
  cannot tell which);
* only one pair measured it (the other's epipolar direction ran along an edge, or it was occluded there) →
  kept when that measurement is confident, ``σ_d ≤ single_max_sigma_px``; else dropped.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from stereo.rectify import RectifiedPair


@dataclass(frozen=True)
class FusionParams:
    """Thresholds of the fusion rule (module docstring): metres, a multiple of σ, and pixels."""

    tol_m: float = 0.05
    tol_sigmas: float = 2.5
    single_max_sigma_px: float = 0.5


def ray_norms(K: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    """|((u − cx)/f, (v − cy)/f, 1)| for every pixel of a (width, height) grid: (H, W) float32."""
    w, h = size
    x = (np.arange(w, dtype=np.float32) - K[0, 2]) / K[0, 0]
    y = (np.arange(h, dtype=np.float32) - K[1, 2]) / K[1, 1]
    return np.sqrt(1.0 + x[None, :] ** 2 + y[:, None] ** 2).astype(np.float32)


# the noise of the refined disparities of a person's points (pixels, σ): the spread of the fused clouds of the
# rendered sample sequences about the true skin, IQR/1.35 along the rays, at 2.8–7 m with f·B = 55 px·m
# (14–90 mm there, i.e. 0.1 px; :func:`person_range_noise`)
DISPARITY_NOISE_PX = 0.1


def person_range_noise(distance_m: float, focal_baseline_px_m: float,
                       disparity_noise_px: float = DISPARITY_NOISE_PX) -> float:
    """The typical range noise σ_r (metres) of points ``distance_m`` from the reference camera, from Eq. 1:
    σ_r = r·σ_d/d with d = f·B/r, i.e. σ_d·r²/(f·B) (``focal_baseline_px_m`` = f·B of the widest pair)."""
    if not (distance_m > 0 and focal_baseline_px_m > 0):
        raise ValueError(f"need a positive distance and f·B, got {distance_m!r}, {focal_baseline_px_m!r}")
    return float(disparity_noise_px * distance_m * distance_m / focal_baseline_px_m)


def range_from_disparity(pair: RectifiedPair, disparity_px: np.ndarray, sigma_px: np.ndarray,
                         norms: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Range (H, W) float32 metres from camera ``pair.left`` and its σ (Eq. 1); NaN where d is NaN or ≤ 0."""
    d = np.where(disparity_px > 0, disparity_px, np.nan).astype(np.float32)
    r = (pair.focal_px * pair.baseline_m) * norms / d
    return r.astype(np.float32), (r * sigma_px / d).astype(np.float32)


def fuse_ranges(r_a: np.ndarray, s_a: np.ndarray, d_sigma_a: np.ndarray, r_b: np.ndarray, s_b: np.ndarray,
                d_sigma_b: np.ndarray, params: FusionParams = FusionParams()) -> tuple[np.ndarray, np.ndarray]:
    """Fuse two range maps on one grid (rule in the module docstring).

    r_*, s_*: (H, W) ranges and their σ, metres (NaN = no measurement); d_sigma_*: (H, W) disparity σ,
    pixels. Returns the fused range (H, W) float32 (NaN where dropped) and the source code (H, W) uint8:
    0 none, 1 only a, 2 only b, 3 both agreeing, 4 both disagreeing (dropped).
    """
    va, vb = np.isfinite(r_a), np.isfinite(r_b)
    both = va & vb
    with np.errstate(invalid="ignore"):
        tol = np.maximum(params.tol_m, params.tol_sigmas * np.sqrt(s_a * s_a + s_b * s_b))
        agree = both & (np.abs(r_a - r_b) <= tol)
        wa, wb = 1.0 / (s_a * s_a), 1.0 / (s_b * s_b)
        mean = (wa * r_a + wb * r_b) / (wa + wb)
        only_a = va & ~vb & (d_sigma_a <= params.single_max_sigma_px)
        only_b = vb & ~va & (d_sigma_b <= params.single_max_sigma_px)
    fused = np.full(r_a.shape, np.nan, dtype=np.float32)
    fused[agree] = mean[agree]
    fused[only_a] = r_a[only_a]
    fused[only_b] = r_b[only_b]
    source = np.zeros(r_a.shape, dtype=np.uint8)
    source[va & ~vb] = 1
    source[vb & ~va] = 2
    source[both] = 4
    source[agree] = 3
    return fused, source


def points_at(pair: RectifiedPair, range_m: np.ndarray, rows: np.ndarray, cols: np.ndarray) -> np.ndarray:
    """World points (N, 3) float32 metres of rectified-left pixels (rows, cols) (N,) at ranges (N,) metres.

    ``Z = r/|ray|``, then X = (u − cx)·Z/f, Y = (v − cy)·Z/f in the rectified-left frame of ``pair``,
    mapped to the world with ``pair.rect_to_world``.
    """
    K = pair.K_rect.astype(np.float32)
    x = (cols.astype(np.float32) - K[0, 2]) / K[0, 0]
    y = (rows.astype(np.float32) - K[1, 2]) / K[1, 1]
    z = np.asarray(range_m, dtype=np.float32) / np.sqrt(1.0 + x * x + y * y)
    pts = np.empty((len(z), 3), dtype=np.float32)
    pts[:, 0], pts[:, 1], pts[:, 2] = x * z, y * z, z
    return pair.rect_to_world(pts)


def points_from_range(pair: RectifiedPair, range_m: np.ndarray, mask: np.ndarray,
                      origin: tuple[int, int] = (0, 0)) -> np.ndarray:
    """World points (N, 3) float32 of the pixels where ``mask`` (H, W) bool holds and ``range_m`` is finite.

    range_m, mask: (H, W) windows of the rectified-left grid whose top-left pixel is ``origin`` = (x0, y0).
    Points are ordered by pixel (row-major).
    """
    rows, cols = np.nonzero(mask & np.isfinite(range_m))
    return points_at(pair, range_m[rows, cols], rows + origin[1], cols + origin[0])

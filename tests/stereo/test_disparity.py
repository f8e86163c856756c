"""SGBM settings, subpixel accuracy against an exactly shifted texture, the ROI restriction, disparity σ."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from stereo.disparity import (
    compute_disparity,
    disparity_sigma,
    make_matcher,
    refine_disparity,
    sgbm_params_for,
)


def smooth_texture(h: int, w: int, seed: int = 0) -> np.ndarray:
    """(h, w) float64 random texture, smooth at the 2–4 px scale, grey levels around 128."""
    rng = np.random.default_rng(seed)
    noise = rng.normal(size=(h, w)).astype(np.float32)
    tex = cv2.GaussianBlur(noise, (0, 0), 1.2) + 0.5 * cv2.GaussianBlur(noise, (0, 0), 3.0)
    return 128 + 60 * tex / tex.std()


def shifted_pair(d: float, h: int = 240, w: int = 320, noise: float = 1.0, seed: int = 0):
    """left(u, v) = T(u, v), right(u, v) = T(u + d, v): a fronto-parallel plane at disparity d exactly."""
    tex = smooth_texture(h, w + 64, seed).astype(np.float32)
    xs, ys = np.meshgrid(np.arange(w, dtype=np.float32) + 32, np.arange(h, dtype=np.float32))
    left = cv2.remap(tex, xs, ys, cv2.INTER_CUBIC)
    right = cv2.remap(tex, xs + np.float32(d), ys, cv2.INTER_CUBIC)
    rng = np.random.default_rng(seed + 1)
    to8 = lambda a: np.clip(a + rng.normal(scale=noise, size=a.shape), 0, 255).round().astype(np.uint8)  # noqa: E731
    return to8(left), to8(right)


def test_params_cover_the_depth_range() -> None:
    p = sgbm_params_for(500.0, 0.1, min_depth_m=1.5, max_depth_m=8.0)
    assert p.num_disparities % 16 == 0
    assert p.min_disparity <= 500 * 0.1 / 8.0 and p.max_disparity >= 500 * 0.1 / 1.5
    assert p.p2 > p.p1 > 0
    assert sgbm_params_for(554.0, 0.1, min_depth_m=2.0, max_depth_m=6.0).num_disparities == 32
    with pytest.raises(ValueError):
        sgbm_params_for(500.0, 0.1, min_depth_m=3.0, max_depth_m=2.0)
    with pytest.raises(ValueError):
        sgbm_params_for(500.0, 0.1, block_size=4)
    with pytest.raises(ValueError):
        sgbm_params_for(500.0, 0.1, mode="fast")


@pytest.mark.parametrize("d_true", [12.3, 17.55, 20.8])
def test_subpixel_accuracy_and_pixel_locking_removed(d_true: float) -> None:
    left, right = shifted_pair(d_true)
    raw_params = sgbm_params_for(500.0, 0.1, refine_window=0)
    params = sgbm_params_for(500.0, 0.1)
    raw = compute_disparity(make_matcher(raw_params), raw_params, left, right)
    ref = compute_disparity(make_matcher(params), params, left, right)
    core = (slice(20, -20), slice(raw_params.max_disparity + 20, -20))
    err_raw = np.nanmedian(np.abs(raw[core] - d_true))
    err_ref = np.nanmedian(np.abs(ref[core] - d_true))
    assert np.isfinite(ref[core]).mean() > 0.95
    assert err_ref < 0.1 and err_ref < err_raw / 1.5
    assert abs(np.nanmean(raw[core] - d_true)) > 0.1  # SGBM alone is biased towards integers …
    assert abs(np.nanmean(ref[core] - d_true)) < 0.025  # … the refinement removes it


def test_no_pixel_locking_left_at_any_fraction() -> None:
    # a plane's mean disparity at eighths of a pixel: warped by each pixel's own pixel-locked SGBM value (before
    # session 12) the refinement kept up to 0.024 px of the bias (1.5 cm at 6 m, disparity 9 px), swinging with
    # the fraction; warped by the window's mean, 0.003 at most
    raw_params = sgbm_params_for(500.0, 0.1, refine_window=0)
    matcher = make_matcher(raw_params)
    core = (slice(20, -20), slice(raw_params.max_disparity + 20, -20))
    bias = []
    for d_true in 12.0 + np.arange(1, 8) / 8:
        left, right = shifted_pair(d_true)
        raw = compute_disparity(matcher, raw_params, left, right)
        bias.append(np.nanmean(refine_disparity(left, right, raw)[core]) - d_true)
    assert np.max(np.abs(bias)) < 0.006


def test_refine_keeps_invalid_pixels_invalid() -> None:
    left, right = shifted_pair(15.25)
    d = np.full(left.shape, 15.0, np.float32)
    d[:, :40] = np.nan
    out = refine_disparity(left, right, d)
    assert np.isnan(out[:, :40]).all()
    assert np.nanmedian(np.abs(out[:, 60:-20] - 15.25)) < 0.05


def test_roi_restricts_matching() -> None:
    left, right = shifted_pair(14.4)
    params = sgbm_params_for(500.0, 0.1)
    m = make_matcher(params)
    full = compute_disparity(m, params, left, right)
    roi = (150, 60, 260, 180)
    part = compute_disparity(m, params, left, right, roi)
    inside = part[60:180, 150:260]
    assert np.isnan(part[:60]).all() and np.isnan(part[:, :150]).all() and np.isnan(part[:, 260:]).all()
    assert np.isfinite(inside).mean() > 0.95
    assert np.nanmedian(np.abs(inside - full[60:180, 150:260])) < 0.02
    assert np.isnan(compute_disparity(m, params, left, right, (0, 0, 0, 0))).all()


def test_disparity_sigma() -> None:
    d = np.full((20, 20), 10.0, np.float32)
    d[5, 5] = np.nan
    s = disparity_sigma(d, floor_px=0.25)
    assert np.isnan(s[5, 5])
    np.testing.assert_allclose(s[np.isfinite(s)], 0.25, atol=1e-4)
    d2 = d.copy()
    d2[:, 10:] = 20.0  # a step: large σ along it, floor far from it
    s2 = disparity_sigma(d2)
    assert s2[10, 10] > 3 and s2[10, 2] == pytest.approx(0.25, abs=1e-4)

"""Disparity → range → world points (Eq. 1 of stereo.triangulate) and the fusion rule, case by case."""

from __future__ import annotations

import numpy as np
import pytest
from stereo_scenes import trinocular_rig

from stereo.rectify import rectify_pair
from stereo.triangulate import FusionParams, fuse_ranges, points_from_range, range_from_disparity, ray_norms


@pytest.fixture(scope="module")
def pair():
    rig = trinocular_rig(dist=(-0.05, 0.01, 0.0, 0.0, 0.0), jitter=0.01, seed=1)
    return rig, rectify_pair(rig.cameras[0], rig.cameras[1])


def test_ray_norms() -> None:
    K = np.array([[100.0, 0, 10], [0, 100.0, 5], [0, 0, 1]])
    n = ray_norms(K, (21, 11))
    assert n.shape == (11, 21) and n[5, 10] == pytest.approx(1.0)
    assert n[5, 20] == pytest.approx(np.hypot(1, 0.1), rel=1e-6)


def test_points_from_disparity_are_on_the_rays_at_fb_over_d(pair) -> None:
    rig, p = pair
    h, w = p.size[1], p.size[0]
    d = np.full((h, w), np.nan, np.float32)
    d[100, 200], d[300, 500] = 20.0, 12.5
    sigma = np.full_like(d, 0.25)
    norms = ray_norms(p.K_rect, p.size)
    r, sr = range_from_disparity(p, d, sigma, norms)
    assert np.isnan(r[0, 0]) and np.isnan(sr[0, 0])
    pts = points_from_range(p, r, np.ones((h, w), bool))
    assert pts.shape == (2, 3) and pts.dtype == np.float32
    cam0 = rig.cameras[0]
    for (v, u), pt, dd in zip([(100, 200), (300, 500)], pts, [20.0, 12.5], strict=True):
        z = p.focal_px * p.baseline_m / dd
        x_rect = (pt.astype(float) @ p.rect_R.T) + p.rect_t
        assert x_rect[2] == pytest.approx(z, rel=1e-5)
        q = p.K_rect @ x_rect
        assert q[:2] / q[2] == pytest.approx([u, v], abs=1e-3)
        assert np.linalg.norm(pt - cam0.center_world) == pytest.approx(r[v, u], rel=1e-5)
    # σ_r = r·σ_d/d
    assert sr[100, 200] == pytest.approx(r[100, 200] * 0.25 / 20.0, rel=1e-6)


def test_mask_selects_points(pair) -> None:
    _, p = pair
    h, w = p.size[1], p.size[0]
    r = np.full((h, w), 3.0, np.float32)
    mask = np.zeros((h, w), bool)
    mask[10:20, 30:35] = True
    assert len(points_from_range(p, r, mask)) == 50
    sub = points_from_range(p, r[10:20, 30:35], mask[10:20, 30:35], origin=(30, 10))
    np.testing.assert_allclose(sub, points_from_range(p, r, mask), atol=1e-6)


def _maps(*values):
    return [np.array([v], dtype=np.float32) for v in values]


def test_fusion_rule_cases() -> None:
    params = FusionParams(tol_m=0.05, tol_sigmas=2.5, single_max_sigma_px=0.5)
    nan = np.nan
    #            agree   disagree  only a ok  only a bad  only b ok  none
    r_a = np.array([3.00, 3.00, 3.00, 3.00, nan, nan], np.float32)
    s_a = np.array([0.02, 0.01, 0.02, 0.02, nan, nan], np.float32)
    ds_a = np.array([0.3, 0.3, 0.3, 0.9, nan, nan], np.float32)
    r_b = np.array([3.04, 3.60, nan, nan, 4.0, nan], np.float32)
    s_b = np.array([0.04, 0.01, nan, nan, 0.05, nan], np.float32)
    ds_b = np.array([0.3, 0.3, nan, nan, 0.2, nan], np.float32)
    fused, source = fuse_ranges(r_a, s_a, ds_a, r_b, s_b, ds_b, params)
    w_a, w_b = 1 / 0.02 ** 2, 1 / 0.04 ** 2
    assert fused[0] == pytest.approx((w_a * 3.0 + w_b * 3.04) / (w_a + w_b), rel=1e-6)  # inverse-variance mean
    assert np.isnan(fused[1])  # disagreement: dropped
    assert fused[2] == pytest.approx(3.0)  # confident single measurement kept
    assert np.isnan(fused[3])  # unconfident single measurement dropped
    assert fused[4] == pytest.approx(4.0)
    assert np.isnan(fused[5])
    assert source.tolist() == [3, 4, 1, 1, 2, 0]


def test_fusion_tolerance_grows_with_sigma() -> None:
    params = FusionParams(tol_m=0.05, tol_sigmas=2.5)
    r_a, r_b = np.array([5.0], np.float32), np.array([5.2], np.float32)
    ds = np.array([0.3], np.float32)
    tight, _ = fuse_ranges(r_a, np.array([0.02], np.float32), ds, r_b, np.array([0.02], np.float32), ds, params)
    loose, _ = fuse_ranges(r_a, np.array([0.08], np.float32), ds, r_b, np.array([0.08], np.float32), ds, params)
    assert np.isnan(tight[0]) and loose[0] == pytest.approx(5.1, abs=1e-5)


def test_person_range_noise_grows_with_the_square_of_the_distance() -> None:
    from stereo.triangulate import DISPARITY_NOISE_PX, person_range_noise

    # f·B = 55.4 px·m (554 px, 10 cm): 0.1 px at 3 m is 16 mm, at 6 m four times that
    assert person_range_noise(3.0, 55.4) == pytest.approx(DISPARITY_NOISE_PX * 9.0 / 55.4)
    assert person_range_noise(6.0, 55.4) == pytest.approx(4.0 * person_range_noise(3.0, 55.4))
    assert person_range_noise(6.0, 3 * 55.4) == pytest.approx(person_range_noise(6.0, 55.4) / 3.0)
    with pytest.raises(ValueError):
        person_range_noise(0.0, 55.4)

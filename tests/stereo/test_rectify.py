"""Rectification against analytic projection: rows are epipolar lines, disparity is f·B/Z, distortion is undone."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
from stereo_scenes import trinocular_rig

from stereo.rectify import grid_transfer_maps, rectify_images, rectify_pair

DIST = (-0.08, 0.02, 0.0007, -0.0005, 0.003)


def float_maps(maps):
    mx, my = cv2.convertMaps(maps[0], maps[1], cv2.CV_32FC1)
    return mx, my


@pytest.fixture(scope="module")
def rig():
    return trinocular_rig(dist=DIST, jitter=0.01, seed=3)


@pytest.mark.parametrize("k", [1, 2])
def test_rectified_rows_and_disparity(rig, k: int) -> None:
    """Rectified-left pixel (u, v) at depth Z = f·B/d sees the world point whose right pixel is (u − d, v)."""
    a, b = rig.cameras[0], rig.cameras[k]
    pair = rectify_pair(a, b)
    assert pair.left == "cam0" and pair.right == b.name
    assert pair.vertical == (k == 2)
    assert pair.size == ((640, 480) if k == 1 else (480, 640))
    assert pair.baseline_m == pytest.approx(np.linalg.norm(a.center_world - b.center_world), rel=1e-12)
    rng = np.random.default_rng(k)
    w, h = pair.size
    d = rng.integers(8, 30, size=200).astype(float)
    u = rng.integers(80, w - 80, size=200).astype(float)
    v = rng.integers(60, h - 60, size=200).astype(float)
    z = pair.focal_px * pair.baseline_m / d
    Kinv = np.linalg.inv(pair.K_rect)
    x_rect = (np.stack([u, v, np.ones_like(u)], axis=1) @ Kinv.T) * z[:, None]
    x_world = pair.rect_to_world(x_rect).astype(np.float64)
    lx, ly = float_maps(pair.maps_left)
    rx, ry = float_maps(pair.maps_right)
    ui, vi, ri = u.astype(int), v.astype(int), (u - d).astype(int)
    np.testing.assert_allclose(np.stack([lx[vi, ui], ly[vi, ui]], 1), a.project(x_world), atol=0.05)
    np.testing.assert_allclose(np.stack([rx[vi, ri], ry[vi, ri]], 1), b.project(x_world), atol=0.05)


def test_vertical_pair_is_turned_so_camera0_is_left(rig) -> None:
    """cam2 is above cam0: a point's rectified column in cam2 is smaller (positive disparity) in the same row."""
    pair = rectify_pair(rig.cameras[0], rig.cameras[2])
    x_world = np.array([[0.3, 0.5, 1.1]])
    x_rect = x_world @ pair.rect_R.T + pair.rect_t
    p_left = pair.K_rect @ x_rect[0]
    p_right = pair.K_rect @ (x_rect[0] - np.array([pair.baseline_m, 0, 0]))
    p_left, p_right = p_left[:2] / p_left[2], p_right[:2] / p_right[2]
    assert p_right[1] == pytest.approx(p_left[1], abs=1e-9)
    assert p_left[0] - p_right[0] == pytest.approx(pair.focal_px * pair.baseline_m / x_rect[0, 2], rel=1e-9)
    # the rectified frame's x axis runs along the world's up direction (cam2 above cam0)
    x_axis_world = pair.rect_R[0]
    assert x_axis_world[2] > 0.99


def test_rectify_images_shapes(rig) -> None:
    pair = rectify_pair(rig.cameras[0], rig.cameras[2])
    img = np.full((480, 640, 3), 200, np.uint8)
    left, right = rectify_images(pair, img, img)
    assert left.shape == right.shape == (640, 480, 3)
    assert left[320, 240, 0] == 200


def test_grid_transfer_maps_follow_rays(rig) -> None:
    p0, p1 = rectify_pair(rig.cameras[0], rig.cameras[1]), rectify_pair(rig.cameras[0], rig.cameras[2])
    m1, _ = grid_transfer_maps(p1, p0)
    rng = np.random.default_rng(0)
    u, v = rng.integers(100, 540, 50), rng.integers(100, 380, 50)
    target = m1[v, u].astype(float)  # (x, y) in p1's grid
    x_world = p0.rect_to_world((np.stack([u, v, np.ones_like(u)], 1) @ np.linalg.inv(p0.K_rect).T) * 3.0)
    x1 = x_world.astype(np.float64) @ p1.rect_R.T + p1.rect_t
    q = x1 @ p1.K_rect.T
    np.testing.assert_allclose(target, q[:, :2] / q[:, 2:], atol=0.51)
    with pytest.raises(ValueError):
        grid_transfer_maps(rectify_pair(rig.cameras[1], rig.cameras[2]), p0)


def test_a_skewed_pair_keeps_camera0s_whole_view() -> None:
    """Camera 2 18 cm up, 6 cm aside and pitched 3° (the robustness benchmark's toed-in rig): keeping only
    valid pixels zoomed 2.2× and kept a fifth of camera 0's view; now the grid holds all of it, at camera 0's
    focal length, and rows are still epipolar lines with disparity f·B/Z."""
    from stereo.rig import Camera

    base = trinocular_rig(dist=DIST)
    a = base.cameras[0]
    centre = a.center_world - 0.18 * a.R[1] + 0.06 * a.R[0]
    R = cv2.Rodrigues(np.array([np.radians(3.0), 0.0, 0.0]))[0] @ a.R
    b = Camera(name="cam2", width=a.width, height=a.height, K=a.K.copy(), dist=a.dist.copy(), R=R, t=-R @ centre)
    pair = rectify_pair(a, b)
    assert pair.focal_px == pytest.approx(np.sqrt(a.K[0, 0] * a.K[1, 1]), rel=1e-9)
    # every pixel of camera 0 lands inside the rectified grid (its rays, turned into the rectified frame)
    u, v = np.meshgrid(np.arange(0, a.width, 7.0), np.arange(0, a.height, 7.0))
    rays = cv2.undistortPoints(np.stack([u.ravel(), v.ravel()], 1).reshape(-1, 1, 2), a.K, a.dist).reshape(-1, 2)
    x_rect = np.concatenate([rays, np.ones((len(rays), 1))], 1) @ pair.rect_from_cam.T
    q = x_rect @ pair.K_rect.T
    q = q[:, :2] / q[:, 2:]
    w, h = pair.size
    assert (q >= -0.5).all() and (q[:, 0] <= w - 0.5).all() and (q[:, 1] <= h - 0.5).all()
    # rows are epipolar lines: a point at depth Z seen at (u, v) on the left is at (u − f·B/Z, v) on the right
    rng = np.random.default_rng(5)
    d = rng.integers(8, 30, size=200).astype(float)
    uu, vv = rng.integers(w // 3, 2 * w // 3, 200).astype(float), rng.integers(h // 3, 2 * h // 3, 200).astype(float)
    z = pair.focal_px * pair.baseline_m / d
    x_world = pair.rect_to_world((np.stack([uu, vv, np.ones_like(uu)], 1) @ np.linalg.inv(pair.K_rect).T)
                                 * z[:, None]).astype(np.float64)
    lx, ly = float_maps(pair.maps_left)
    rx, ry = float_maps(pair.maps_right)
    ui, vi, ri = uu.astype(int), vv.astype(int), (uu - d).astype(int)
    np.testing.assert_allclose(np.stack([lx[vi, ui], ly[vi, ui]], 1), a.project(x_world), atol=0.05)
    np.testing.assert_allclose(np.stack([rx[vi, ri], ry[vi, ri]], 1), b.project(x_world), atol=0.05)


def test_pixel_rays_invert_the_projection(rig) -> None:
    # with lens distortion: the ray through a point's pixel points at the point
    cam = rig.cameras[1]
    rng = np.random.default_rng(4)
    points = cam.center_world + rng.normal(size=(200, 3)) * [0.6, 0.6, 0.6] + 3.0 * cam.R[2]
    px = cam.project(points)
    inside = (px[:, 0] > 0) & (px[:, 0] < cam.width) & (px[:, 1] > 0) & (px[:, 1] < cam.height)
    rays = cam.pixel_rays(px[inside])
    towards = points[inside] - cam.center_world
    towards /= np.linalg.norm(towards, axis=1, keepdims=True)
    np.testing.assert_allclose(np.linalg.norm(rays, axis=1), 1.0, atol=1e-12)
    assert np.max(np.linalg.norm(rays - towards, axis=1)) < 1e-6
    assert cam.pixel_rays(np.zeros((0, 2))).shape == (0, 3)

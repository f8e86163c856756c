"""Background, foreground mask, ROI, depth gate and the Open3D clean-up of the person's cloud."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial import cKDTree

from stereo.segment import (
    CleanParams,
    ForegroundParams,
    clean_cloud,
    depth_gate,
    drop_floor_patch,
    effective_threshold,
    exposure_gain,
    foreground_mask,
    foreground_outline,
    mask_roi,
    median_background,
    sample_indices,
)


def scene(seed: int = 0):
    rng = np.random.default_rng(seed)
    return rng.integers(0, 256, (120, 160, 3), dtype=np.uint8)


def test_median_background_removes_a_moving_object() -> None:
    bg = scene()
    frames = []
    for k in range(7):
        img = bg.copy()
        img[40:80, 10 + 20 * k: 30 + 20 * k] = 255  # a square walking across
        frames.append(img)
    np.testing.assert_array_equal(median_background(frames), bg)
    with pytest.raises(ValueError):
        median_background([])


def test_sample_indices() -> None:
    assert sample_indices(10, 25).tolist() == list(range(10))
    idx = sample_indices(1000, 25)
    assert len(idx) == 25 and idx[0] == 0 and idx[-1] == 999


def test_foreground_mask_finds_the_person_and_ignores_noise() -> None:
    rng = np.random.default_rng(1)
    bg = np.full((120, 160, 3), 90, np.uint8)
    img = np.clip(bg + rng.normal(scale=4, size=bg.shape), 0, 255).astype(np.uint8)
    img[30:100, 60:90] = 160  # the person
    img[5:7, 5:7] = 250  # a speck
    mask = foreground_mask(img, bg, ForegroundParams())
    assert mask[35:95, 65:85].all()
    assert not mask[:20].any() and not mask[:, :40].any()
    assert abs(int(mask.sum()) - 70 * 30) < 0.1 * 70 * 30


def exposed(scene_level: np.ndarray, exposure: float, rng: np.random.Generator, noise: float = 2.0) -> np.ndarray:
    """8-bit BGR image of a (H, W) linear scene (grey levels at exposure 1) at another exposure, with sensor noise
    of its own in each channel."""
    img = scene_level[..., None] * exposure + rng.normal(scale=noise, size=(*scene_level.shape, 3))
    return np.clip(np.rint(img), 0, 255).astype(np.uint8)


def textured_room(rng: np.random.Generator) -> np.ndarray:
    """(120, 160) float grey levels 80–120 varying smoothly, like a lit wall."""
    import cv2

    g = cv2.GaussianBlur(rng.random((120, 160)), (0, 0), 3)
    return 80 + 40 * (g - g.min()) / (g.max() - g.min())


def test_foreground_mask_finds_a_dimly_lit_person() -> None:
    # the same scene at exposure 1 and 0.3: the person's contrast (50 grey levels) shrinks to 15, under the
    # fixed threshold of 18; the threshold follows the background's level down (issue: dark captures lost 40 %
    # of the body, robustness benchmark exposure 0.5)
    rng = np.random.default_rng(3)
    room = textured_room(rng)
    person = room.copy()
    person[30:100, 60:90] += 50
    for exposure in (1.0, 0.3):
        mask = foreground_mask(exposed(person, exposure, rng), exposed(room, exposure, rng, noise=0.5))
        assert mask[35:95, 65:85].all(), exposure
        assert abs(int(mask.sum()) - 70 * 30) < 0.15 * 70 * 30, exposure


def test_foreground_threshold_stays_above_the_noise_of_a_dark_frame() -> None:
    rng = np.random.default_rng(4)
    room = textured_room(rng)
    dark, bg = exposed(room, 0.25, rng, noise=4.0), exposed(room, 0.25, rng, noise=0.5)
    assert not foreground_mask(dark, bg).any()
    params = ForegroundParams()
    bright = exposed(room, 1.0, rng)
    assert effective_threshold(np.zeros((120, 160), np.uint8), bright, params) == params.threshold


def test_foreground_mask_ignores_an_exposure_change_since_the_background() -> None:
    # the empty shot 25 % brighter than the capture (auto-exposure, daylight): before, every pixel differed
    # and the cloud was the room (robustness benchmark: 2.6 m error)
    rng = np.random.default_rng(5)
    room = textured_room(rng)
    person = room.copy()
    person[30:100, 60:90] += 50
    bg = exposed(room, 1.25, rng, noise=0.5)
    np.testing.assert_allclose(exposure_gain(exposed(room, 1.0, rng), bg), 0.8, atol=0.01)
    mask = foreground_mask(exposed(person, 1.0, rng), bg)
    assert mask[35:95, 65:85].all()
    assert abs(int(mask.sum()) - 70 * 30) < 0.15 * 70 * 30
    assert foreground_mask(exposed(person, 1.0, rng), bg, ForegroundParams(gain_tolerance=0.0)).mean() > 0.5


def test_foreground_mask_of_a_monochrome_camera() -> None:
    # one grey channel read as BGR: the person's contrast of 14 grey levels is found (the colour threshold, 18,
    # is for the largest of three channel differences)
    from stereo.segment import is_grey

    rng = np.random.default_rng(6)
    room = textured_room(rng)
    person = room.copy()
    person[30:100, 60:90] += 14
    grey = [np.repeat(exposed(s, 1.0, rng, noise=1.0)[..., :1], 3, axis=2) for s in (person, room)]
    assert is_grey(grey[0]) and not is_grey(exposed(room, 1.0, rng))
    mask = foreground_mask(*grey)
    assert mask[35:95, 65:85].all()
    assert abs(int(mask.sum()) - 70 * 30) < 0.15 * 70 * 30
    assert not foreground_mask(grey[1], grey[1]).any()


def test_mask_roi() -> None:
    m = np.zeros((100, 200), bool)
    assert mask_roi(m) is None
    m[20:40, 50:60] = True
    assert mask_roi(m, margin_px=0) == (50, 20, 60, 40)
    assert mask_roi(m, margin_px=30) == (20, 0, 90, 70)


def test_depth_gate() -> None:
    r = np.array([[3.0, 3.1, 2.9, 6.0, np.nan, 1.0]], np.float32)
    mask = np.ones_like(r, bool)
    keep = depth_gate(r, mask, min_m=1.5, max_m=8.0, gate_m=0.5)
    assert keep.tolist() == [[True, True, True, False, False, False]]
    assert not depth_gate(r, np.zeros_like(mask), min_m=1.5, max_m=8.0, gate_m=0.5).any()


def test_a_patch_of_floor_is_dropped_and_the_soles_alone_are_kept() -> None:
    rng = np.random.default_rng(4)
    body = rng.uniform([0, 3, 0.005], [0.4, 3.3, 1.7], size=(3000, 3)).astype(np.float32)
    body[:20, 2] = rng.uniform(0, 0.02, 20)  # the soles' lowest edge: under 1 %
    colours = rng.uniform(size=body.shape).astype(np.float32)
    out, out_colours = drop_floor_patch(body, colours, 0.02)
    assert out is body and out_colours is colours  # unchanged: no patch of floor
    shadow = np.column_stack([rng.uniform(-0.5, 0.9, 600), rng.uniform(3.0, 3.8, 600),
                              rng.normal(0.0, 0.006, 600)]).astype(np.float32)  # the floor in the shadow
    both = np.concatenate([body, shadow])
    out, out_colours = drop_floor_patch(both, np.concatenate([colours, colours[:600]]), 0.02)
    assert len(out) == len(out_colours) and out[:, 2].min() >= 0.02
    assert len(out) == np.count_nonzero(both[:, 2] >= 0.02)  # the body's points above 2 cm all kept
    assert drop_floor_patch(both, None, 0.02)[1] is None


def test_clean_cloud_keeps_the_person() -> None:
    rng = np.random.default_rng(2)
    # a 0.4 × 1.6 m sheet, densely sampled (5 mm), the "person"
    u, v = np.meshgrid(np.arange(0, 0.4, 0.005), np.arange(0, 1.6, 0.005))
    person = np.stack([u.ravel(), np.full(u.size, 3.0), v.ravel()], 1) + rng.normal(scale=0.003, size=(u.size, 3))
    blob = rng.normal(scale=0.02, size=(300, 3)) + [1.5, 3.0, 0.5]  # a smaller separate cluster
    stray = rng.uniform([-1, 2, 0], [2, 4, 2], size=(60, 3))  # isolated wrong matches
    pts = np.concatenate([person, blob, stray]).astype(np.float32)
    colors = np.tile(np.float32([0.2, 0.4, 0.6]), (len(pts), 1))
    out, out_colors = clean_cloud(pts, colors, CleanParams(voxel_m=0.02))
    assert out.dtype == np.float32 and out_colors is not None and out_colors.shape == out.shape
    np.testing.assert_allclose(out_colors, 0.2 * np.array([1, 2, 3]) * np.ones_like(out), atol=1e-6)
    # the blob is gone, nearly all survivors are on the sheet (a stray point right beside it may stay),
    # and the sheet is still covered
    on_sheet = (out[:, 0] > -0.03) & (out[:, 0] < 0.43) & (np.abs(out[:, 1] - 3.0) < 0.03)
    assert (~on_sheet).sum() <= 5 and not np.any(out[:, 0] > 1.0)
    assert len(out) > 0.8 * (0.4 / 0.02) * (1.6 / 0.02)
    # voxel spacing ~2 cm
    nn = cKDTree(out).query(out, k=2)[0][:, 1]
    assert 0.012 < np.median(nn) < 0.025


def test_clean_cloud_empty_and_no_cluster() -> None:
    out, colors = clean_cloud(np.zeros((0, 3), np.float32), None)
    assert out.shape == (0, 3) and colors is None
    sparse = np.random.default_rng(3).uniform(0, 10, size=(20, 3)).astype(np.float32)
    out, _ = clean_cloud(sparse, None, CleanParams(voxel_m=0.0, sor_neighbors=0))
    assert len(out) == 0


def test_grid_clusters_and_both_clusterings_agree() -> None:
    rng = np.random.default_rng(4)
    a = rng.uniform([0, 0, 0], [0.4, 0.3, 1.6], size=(2000, 3))
    b = rng.uniform([1.0, 0, 0], [1.2, 0.2, 0.3], size=(200, 3))
    from stereo.segment import grid_clusters

    labels = grid_clusters(np.concatenate([a, b]), 0.06)
    assert len(set(labels[:2000])) == 1 and len(set(labels[2000:])) == 1 and labels[0] != labels[-1]
    pts = np.concatenate([a, b]).astype(np.float32)
    grid, _ = clean_cloud(pts, None, CleanParams(voxel_m=0.0, sor_neighbors=0, cluster="grid"))
    for method in ("dbscan", "dbscan_full"):
        dbscan, _ = clean_cloud(pts, None, CleanParams(voxel_m=0.0, sor_neighbors=0, cluster=method))
        assert 0.95 * 2000 < len(dbscan) <= 2000, method  # DBSCAN may also drop sparse border points
    assert len(grid) == 2000
    with pytest.raises(ValueError):
        clean_cloud(pts, None, CleanParams(cluster="kmeans"))


def test_touches_border() -> None:
    from stereo.segment import touches_border

    m = np.zeros((100, 200), bool)
    assert not touches_border(m)
    m[20:80, 50:90] = True
    assert not touches_border(m)
    m[0, 100:105] = True  # a few stray pixels on the top row
    assert not touches_border(m)
    m[30:70, 0:20] = True  # a blob cut by the left edge
    assert touches_border(m)
    m[:] = False
    m[99, 10:60] = True  # the bottom row (feet cut off)
    assert touches_border(m)


def test_the_outline_is_the_largest_blobs_edge_thinned_and_off_the_border() -> None:
    mask = np.zeros((120, 160), dtype=bool)
    v, u = np.mgrid[:120, :160]
    mask[(u - 60) ** 2 + (v - 60) ** 2 <= 30 ** 2] = True   # the person
    mask[5:9, 140:144] = True                                 # a stray blob
    mask[100:, 120:] = True                                   # a blob cut by the image's edge, smaller
    px = foreground_outline(mask, max_pixels=10_000)
    radius = np.hypot(px[:, 0] - 60, px[:, 1] - 60)
    # the disk's rim only, half a pixel out from its edge pixels: between the last pixel in and the first out
    assert np.all((radius > 29.0) & (radius < 31.0)), (radius.min(), radius.max())
    assert abs(np.mean(radius) - 30.3) < 0.3, np.mean(radius)
    near = [mask[np.floor(px[:, 1] + dv).astype(int), np.floor(px[:, 0] + du).astype(int)]
            for du in (0.0, 0.5) for dv in (0.0, 0.5)]
    assert np.logical_or.reduce(near).all()                          # each half a pixel from one of the mask
    assert 150 < len(px) < 260                                                      # ≈ 2π·30 on a grid
    thinned = foreground_outline(mask, max_pixels=40)
    assert 30 <= len(thinned) <= 40 and set(map(tuple, thinned)) <= set(map(tuple, px))
    # a blob reaching the edge keeps only its outline inside the picture
    edge = np.zeros((50, 50), dtype=bool)
    edge[20:, 10:30] = True
    out = foreground_outline(edge)
    assert len(out) and out[:, 1].max() < 48
    assert foreground_outline(np.zeros((20, 20), dtype=bool)).shape == (0, 2)

"""Person extraction: background subtraction, the person's image ROI, depth gating, and cloud clean-up.

Image side (camera 0, before rectification): the person is where the frame differs from the background —
``DIR/background/`` when the folder has it, else a per-pixel median over a bounded sample of the sequence
(:func:`median_background`; right while the person covers any pixel in fewer than half of the sampled
frames, i.e. while they move). Cloud side (Open3D): voxel down-sampling to the target spacing, statistical
outlier removal, and the largest DBSCAN cluster — the person, not stray blobs of wrong matches.
The outline of camera 0's foreground (:func:`foreground_outline`) goes with the cloud: the rays through it
graze the person, a lateral cue as sharp as a pixel where the range is not.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import cv2
import numpy as np


@dataclass(frozen=True)
class ForegroundParams:
    """Background subtraction: grey-level threshold after a Gaussian blur of ``blur_px``, morphology sizes.

    ``threshold`` holds for a background whose mean level (over pixels and channels) is ``reference_level`` or
    brighter. Over a darker background every contrast shrinks with the exposure, so the threshold is scaled by
    level / reference_level, but kept above ``noise_factor`` × the median difference of the frame (its noise,
    the person covering well under half the image). ``reference_level = 0`` keeps the threshold fixed. When the
    frame is uniformly brighter or darker than the background (the light or the camera's exposure changed since
    the empty shot), the background is first scaled by the per-channel gain :func:`exposure_gain` measures, if
    it is more than ``gain_tolerance`` from 1 (0: never). Grey images (one channel, or three equal ones: a
    monochrome camera read as BGR) use ``grey_threshold`` instead of ``threshold``: their difference is one
    channel's, not the largest of three, so both the noise and the contrast it sees are smaller (a monochrome
    copy of the robustness benchmark's walk kept 85 % of the body at 18, 97 % at 10, precision as colour's).
    """

    threshold: float = 18.0
    grey_threshold: float = 10.0
    reference_level: float = 50.0
    noise_factor: float = 4.0
    gain_tolerance: float = 0.03
    blur_px: int = 5
    open_px: int = 3
    close_px: int = 9
    min_area_px: int = 400


@dataclass(frozen=True)
class CleanParams:
    """Cloud clean-up (metres): voxel size, statistical outlier removal, DBSCAN, and the depth gate.

    gate_m: points farther than this from the median range of the foreground are dropped (the person is
    well under a metre deep). floor_m: where the points lower than this (world z, the floor at z = 0 as
    ``rig.yaml`` has it) are a patch of floor (:func:`drop_floor_patch`), they are dropped before the clean-up:
    the floor differs from the background image where the person's shadow falls on it (or a reflection, a
    change of light), stereo sees it as well as the person, and it joins the feet (a lamp 3 m above the
    robustness benchmark's walk: 22.0 mm against 11.2 with the floor dropped). None: keep them (the stereo
    stage sets it so when the rig's cameras are not above z = 0: its world has no floor there).
    ``voxel_m = 0`` keeps every point. ``dbscan_eps_m = 0`` skips clustering.
    cluster: how the largest cluster is found —
    ``"dbscan"`` (default): Open3D's DBSCAN (eps ``dbscan_eps_m``, ``dbscan_min_points``) on the centroids
    of ``dbscan_eps_m / 2`` cells, each point taking its cell's label (:func:`coarse_dbscan`; ~10× cheaper
    than DBSCAN on every 2 cm point, with the same largest cluster on the sample sequences);
    ``"dbscan_full"``: Open3D's DBSCAN on every point;
    ``"grid"``: connected components of an occupancy grid of ``dbscan_eps_m`` cells, 26-connected
    (single-linkage clusters at a linking distance between one and two cells; no density threshold).
    """

    voxel_m: float = 0.02
    sor_neighbors: int = 12
    sor_std_ratio: float = 2.0
    dbscan_eps_m: float = 0.06
    dbscan_min_points: int = 6
    gate_m: float = 0.8
    cluster: str = "dbscan"
    floor_m: float | None = 0.02


def median_background(images: Sequence[np.ndarray]) -> np.ndarray:
    """Per-pixel median of a few frames (K, H, W, 3) uint8 → (H, W, 3) uint8: the empty scene.

    Memory is K·H·W·3 bytes (25 frames of 640×480: 23 MB); callers pass a bounded sample of frames.
    """
    if len(images) == 0:
        raise ValueError("median_background needs at least one image")
    stack = np.stack(images, axis=0)
    return np.median(stack, axis=0).round().astype(np.uint8)


def sample_indices(n_frames: int, max_frames: int) -> np.ndarray:
    """At most ``max_frames`` frame indices spread evenly over ``0..n_frames−1`` (for the median background)."""
    return np.unique(np.linspace(0, n_frames - 1, num=min(n_frames, max_frames)).round().astype(int))


def blur_for_mask(image: np.ndarray, params: ForegroundParams = ForegroundParams()) -> np.ndarray:
    """The Gaussian blur :func:`foreground_mask` compares; apply it once to a background that is reused."""
    k = params.blur_px | 1
    return cv2.GaussianBlur(image, (k, k), 0)


def foreground_mask(image: np.ndarray, background: np.ndarray, params: ForegroundParams = ForegroundParams(), *,
                    background_blurred: bool = False) -> np.ndarray:
    """Pixels that differ from the background: (H, W) bool, for (H, W, 3) uint8 BGR frame and background.

    The difference is the largest per-channel absolute difference of the blurred images (robust to sensor
    noise and to colour-only changes); then an opening removes specks, a closing fills small holes, and
    connected blobs smaller than ``min_area_px`` are dropped. ``background_blurred``: the background has
    already been through :func:`blur_for_mask` (a processor does it once, not every frame).
    """
    a = blur_for_mask(image, params)
    b = background if background_blurred else blur_for_mask(background, params)
    if params.gain_tolerance > 0:
        gain = exposure_gain(a, b)
        if np.any(np.abs(gain - 1.0) > params.gain_tolerance):
            b = np.clip(b * gain.astype(np.float32), 0, 255).round().astype(np.uint8)
    diff = cv2.absdiff(a, b)
    grey = a.ndim == 2 or is_grey(a)
    if diff.ndim == 3:  # max over channels; np.max(axis=2) is 20× slower on (H, W, 3) uint8
        diff = np.maximum(np.maximum(diff[..., 0], diff[..., 1]), diff[..., 2])
    mask = (diff > effective_threshold(diff, b, params, grey=grey)).astype(np.uint8)
    if params.open_px > 1:
        mask = cv2.morphologyEx(mask, cv2.MORPH_OPEN, np.ones((params.open_px, params.open_px), np.uint8))
    if params.close_px > 1:
        mask = cv2.morphologyEx(mask, cv2.MORPH_CLOSE, np.ones((params.close_px, params.close_px), np.uint8))
    if params.min_area_px > 0:
        n, labels, stats, _ = cv2.connectedComponentsWithStats(mask, connectivity=8)
        keep = np.zeros(n, dtype=bool)
        keep[1:] = stats[1:, cv2.CC_STAT_AREA] >= params.min_area_px
        return keep[labels]
    return mask.astype(bool)


def exposure_gain(image: np.ndarray, background: np.ndarray, *, step: int = 8) -> np.ndarray:
    """Per-channel gain (C,) float64 that best maps ``background`` onto ``image`` (both (H, W, C) or (H, W)
    uint8): the median ratio image / background over every ``step``-th pixel in both directions that is neither
    dark (< 16) nor saturated (> 250) in either. The person covers well under half the frame, so the median
    is the scene's; 1 where too few pixels qualify."""
    channels = image.shape[2] if image.ndim == 3 else 1
    a = image[::step, ::step].reshape(-1, channels)
    b = background[::step, ::step].reshape(-1, channels)
    ok = (a >= 16) & (b >= 16) & (a <= 250) & (b <= 250)
    ratio = a.astype(np.float32) / np.maximum(b, 1).astype(np.float32)
    gains = np.ones(channels)
    for c in range(channels):
        if np.count_nonzero(ok[:, c]) >= 100:
            gains[c] = float(np.median(ratio[ok[:, c], c]))
    return gains


def is_grey(image: np.ndarray, *, step: int = 8) -> bool:
    """True when a (H, W, 3) uint8 image's three channels are equal (on every ``step``-th pixel each way)."""
    sample = image[::step, ::step]
    return bool(np.array_equal(sample[..., 0], sample[..., 1]) and np.array_equal(sample[..., 0], sample[..., 2]))


def effective_threshold(diff: np.ndarray, background_blurred: np.ndarray, params: ForegroundParams, *,
                        grey: bool = False) -> float:
    """The grey-level threshold for this frame: ``params.threshold`` (``grey_threshold`` for grey images),
    lowered over a dark background (:class:`ForegroundParams`). diff: (H, W) uint8 largest channel
    difference; background_blurred: (H, W, 3) or (H, W) uint8."""
    base = params.grey_threshold if grey else params.threshold
    if params.reference_level <= 0:
        return base
    mean = cv2.mean(background_blurred)
    channels = background_blurred.shape[2] if background_blurred.ndim == 3 else 1
    level = sum(mean[:channels]) / channels
    if level >= params.reference_level:
        return base
    noise = float(np.median(diff[::4, ::4]))  # a sample is enough for a median over the whole frame
    return max(base * level / params.reference_level, params.noise_factor * noise, 1.0)


def mask_roi(mask: np.ndarray, margin_px: int = 8) -> tuple[int, int, int, int] | None:
    """Bounding box ``(x0, y0, x1, y1)`` (half-open, pixels) of a (H, W) bool mask grown by a margin; None if empty."""
    rows, cols = np.any(mask, axis=1), np.any(mask, axis=0)
    if not rows.any():
        return None
    y0, y1 = np.argmax(rows), len(rows) - np.argmax(rows[::-1])
    x0, x1 = np.argmax(cols), len(cols) - np.argmax(cols[::-1])
    h, w = mask.shape
    return (max(0, int(x0) - margin_px), max(0, int(y0) - margin_px), min(w, int(x1) + margin_px),
            min(h, int(y1) + margin_px))


# outline pixels kept a frame: most of a person's 3–4 m from a 640×480 camera. 800 rather than 400: over
# the nine sequences of benchmarks/tracking.py, mean lower-body MPJPE 28.1 → 27.2 mm (seed 0) and
# 29.4 → 27.7 mm (seeds 1, 2), knee 4.9 → 4.6°
OUTLINE_PIXELS = 800


def foreground_outline(mask: np.ndarray, *, max_pixels: int = OUTLINE_PIXELS, margin_px: int = 2) -> np.ndarray:
    """Points (K, 2) float32 (u, v: column, row, pixels) on the outline of the largest 8-connected component of
    a (H, W) bool foreground mask, thinned evenly (every k-th in raster order) to at most ``max_pixels``.

    Each is an edge pixel of the component (one with a 4-neighbour outside it) moved half a pixel towards
    those neighbours: the edge lies between the last pixel in and the first one out, so a ray through the
    pixel's centre would pass inside the silhouette by half a pixel on average. Pixels within
    ``margin_px`` of the image's edge are left out: there the mask ends because the picture does, not the
    person. Empty (0, 2) for an empty mask.
    """
    empty = np.zeros((0, 2), dtype=np.float32)
    n, labels, stats, _ = cv2.connectedComponentsWithStats(mask.astype(np.uint8), connectivity=8)
    if n < 2:
        return empty
    inside = np.pad(labels == 1 + int(np.argmax(stats[1:, cv2.CC_STAT_AREA])), 1)
    core = inside[1:-1, 1:-1]
    out_left, out_right = core & ~inside[1:-1, :-2], core & ~inside[1:-1, 2:]
    out_up, out_down = core & ~inside[:-2, 1:-1], core & ~inside[2:, 1:-1]
    edge = out_left | out_right | out_up | out_down
    m = margin_px
    edge[:m], edge[-m:], edge[:, :m], edge[:, -m:] = False, False, False, False
    rows, cols = np.nonzero(edge)
    if len(rows) == 0:
        return empty
    step = -(-len(rows) // max_pixels)  # ceil: at most max_pixels
    rows, cols = rows[::step], cols[::step]
    du = out_right[rows, cols].astype(np.float32) - out_left[rows, cols]
    dv = out_down[rows, cols].astype(np.float32) - out_up[rows, cols]
    return np.stack([cols + 0.5 * du, rows + 0.5 * dv], axis=1).astype(np.float32)


def touches_border(mask: np.ndarray, *, margin_px: int = 2, min_pixels: int = 15) -> bool:
    """True when at least ``min_pixels`` pixels of a (H, W) bool foreground mask lie within ``margin_px`` of
    the image's edge: the person runs out of the picture (a few stray pixels do not count)."""
    m = margin_px
    edge = (np.count_nonzero(mask[:m]) + np.count_nonzero(mask[-m:]) + np.count_nonzero(mask[m:-m, :m])
            + np.count_nonzero(mask[m:-m, -m:]))
    return edge >= min_pixels


def depth_gate(range_m: np.ndarray, mask: np.ndarray, *, min_m: float, max_m: float, gate_m: float) -> np.ndarray:
    """Mask (H, W) bool of foreground pixels whose range lies in [min_m, max_m] and within ``gate_m`` of their median.

    range_m: (H, W) metres (NaN = none); mask: (H, W) bool foreground.
    """
    with np.errstate(invalid="ignore"):
        keep = mask & (range_m >= min_m) & (range_m <= max_m)
    if not keep.any():
        return keep
    median = float(np.median(range_m[keep]))
    with np.errstate(invalid="ignore"):
        return keep & (np.abs(range_m - median) <= gate_m)


# a frame's points below CleanParams.floor_m are a patch of floor (dropped) when more than this share of them:
# the soles alone make at most 1.2 % of a cloud on the nine sequences of benchmarks/tracking.py (so those
# frames' clouds are as before), the shadow of a lamp 3 m above the walk 15–30 %
FLOOR_PATCH_FRACTION = 0.03


def drop_floor_patch(points: np.ndarray, colors: np.ndarray | None, floor_m: float,
                     fraction: float = FLOOR_PATCH_FRACTION) -> tuple[np.ndarray, np.ndarray | None]:
    """The points (N, 3) world m (and their colours (N, 3) or None) without those below z = ``floor_m``, when
    they are more than ``fraction`` of them: a patch of the floor at z = 0 (where the person's shadow makes it
    differ from the background image; :class:`CleanParams`), not the lowest edge of the soles."""
    below = points[:, 2] < floor_m
    if np.count_nonzero(below) <= fraction * len(points):
        return points, colors
    return points[~below], None if colors is None else colors[~below]


def clean_cloud(points: np.ndarray, colors: np.ndarray | None,
                params: CleanParams = CleanParams()) -> tuple[np.ndarray, np.ndarray | None]:
    """Voxel down-sampling, statistical outlier removal and the largest DBSCAN cluster (Open3D).

    points: (N, 3) float32 metres; colors: (N, 3) float32 in 0..1 or None. Returns the kept points (M, 3)
    float32 and colours (M, 3) float32 or None. Voxel first: the later steps then work on ~2 000 points
    instead of ~30 000, and averaging within a 2 cm voxel already damps the per-pixel matching noise.
    """
    import open3d as o3d

    if len(points) == 0:
        return points.reshape(0, 3).astype(np.float32), None if colors is None else colors.reshape(0, 3)
    pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(points.astype(np.float64)))
    if colors is not None:
        pcd.colors = o3d.utility.Vector3dVector(colors.astype(np.float64))
    if params.voxel_m > 0:
        pcd = pcd.voxel_down_sample(params.voxel_m)
    if params.sor_neighbors > 0 and len(pcd.points) > params.sor_neighbors:
        pcd, _ = pcd.remove_statistical_outlier(nb_neighbors=params.sor_neighbors, std_ratio=params.sor_std_ratio)
    if params.dbscan_eps_m > 0 and len(pcd.points) > 0:
        if params.cluster == "grid":
            labels = grid_clusters(np.asarray(pcd.points), params.dbscan_eps_m)
        elif params.cluster == "dbscan":
            labels = coarse_dbscan(np.asarray(pcd.points), params.dbscan_eps_m, params.dbscan_min_points)
        elif params.cluster == "dbscan_full":
            labels = np.asarray(pcd.cluster_dbscan(eps=params.dbscan_eps_m, min_points=params.dbscan_min_points))
        else:
            raise ValueError(f"cluster must be 'dbscan', 'dbscan_full' or 'grid', got {params.cluster!r}")
        if labels.max(initial=-1) >= 0:
            largest = np.bincount(labels[labels >= 0]).argmax()
            pcd = pcd.select_by_index(np.nonzero(labels == largest)[0])
        else:
            pcd = o3d.geometry.PointCloud()
    out = np.asarray(pcd.points, dtype=np.float32).reshape(-1, 3)
    out_colors = np.asarray(pcd.colors, dtype=np.float32).reshape(-1, 3) if colors is not None else None
    return out, out_colors


def grid_clusters(points: np.ndarray, cell_m: float) -> np.ndarray:
    """Cluster label (N,) int of each point (N, 3): connected components of the occupied ``cell_m`` cells.

    Cells touching by a face, an edge or a corner are connected (26-neighbourhood), so two points link
    when they are less than one cell apart and never when more than two cells apart.
    """
    from scipy import ndimage

    q = np.floor((points - points.min(axis=0)) / cell_m).astype(np.int64)
    occupied = np.zeros(tuple(q.max(axis=0) + 1), dtype=bool)
    occupied[q[:, 0], q[:, 1], q[:, 2]] = True
    labels, _ = ndimage.label(occupied, structure=np.ones((3, 3, 3), dtype=bool))
    return labels[q[:, 0], q[:, 1], q[:, 2]] - 1


def coarse_dbscan(points: np.ndarray, eps_m: float, min_points: int) -> np.ndarray:
    """DBSCAN labels (N,) int (−1 = noise) of points (N, 3), computed on the centroids of ``eps_m / 2`` cells.

    Each occupied cell becomes one point (the mean of its points); Open3D's DBSCAN (eps ``eps_m``,
    ``min_points``) labels the cells and every point takes its cell's label. On a surface a core cell has
    about a dozen cells within eps, so ``min_points`` keeps its meaning of "a dense patch", while the
    neighbour search runs over a few hundred cells instead of thousands of points.
    """
    import open3d as o3d

    cell = eps_m / 2
    q = np.floor((points - points.min(axis=0)) / cell).astype(np.int64)
    dims = q.max(axis=0) + 1
    keys = (q[:, 0] * dims[1] + q[:, 1]) * dims[2] + q[:, 2]
    _, inverse, counts = np.unique(keys, return_inverse=True, return_counts=True)
    centroids = np.stack([np.bincount(inverse, weights=points[:, k]) for k in range(3)], axis=1) / counts[:, None]
    pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(centroids))
    labels = np.asarray(pcd.cluster_dbscan(eps=eps_m, min_points=min_points))
    return labels[inverse]

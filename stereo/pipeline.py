"""The stereo stage's entry point: one image triple in, the person's cloud in the world frame out.

Per frame (``StereoProcessor.process``), each step a function of its own module:

1. background-subtract camera 0 and carry the mask into both rectified grids; its bounding box is the ROI
   SGBM runs on (:mod:`stereo.segment`);
2. rectify the pairs (cam0, cam1) and (cam0, cam2) — only the part SGBM reads — with undistortion
   included (:mod:`stereo.rectify`; the maps are computed once, in the constructor);
3. SGBM on both pairs, in two threads (OpenCV releases the GIL) (:mod:`stereo.disparity`);
4. ranges from disparities, the second pair's resampled onto the first's grid, and the fusion rule
   (:mod:`stereo.triangulate`);
5. depth gating of the foreground, back-projection to world points, and the Open3D clean-up — voxel
   grid, statistical outliers, largest DBSCAN cluster (:mod:`stereo.segment`); the outline of camera 0's
   foreground goes with the cloud (``Cloud.outline_px``).

With two cameras the stage runs the one pair; with more than three it pairs camera 0 with the two others
nearest to it among those looking the same way (:func:`stereo_partners`).
"""

from __future__ import annotations

import logging
import time
from collections.abc import Iterator
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field

import cv2
import numpy as np

from stereo.cloud import Cloud, write_cloud_ply
from stereo.disparity import (
    SGBMParams,
    compute_disparity,
    disparity_sigma,
    make_matcher,
    match_window,
    sgbm_params_for,
)
from stereo.floor_offset import floor_disparity_offset
from stereo.frames import InputFolder, iter_frames, read_background, read_frame
from stereo.rectify import RectifiedPair, grid_transfer_maps, rectify_pair, remap, remap_window
from stereo.rig import Rig, resized_camera
from stereo.segment import (
    CleanParams,
    ForegroundParams,
    blur_for_mask,
    clean_cloud,
    depth_gate,
    drop_floor_patch,
    foreground_mask,
    foreground_outline,
    mask_roi,
    median_background,
    sample_indices,
    touches_border,
)
from stereo.triangulate import FusionParams, fuse_ranges, points_at, range_from_disparity, ray_norms

log = logging.getLogger(__name__)

__all__ = ["STAGES", "Cloud", "StereoConfig", "StereoProcessor", "background_for_folder", "iter_clouds",
           "write_cloud_ply"]

FAR_DEPTH_M = 8.0  # StereoConfig.max_depth_m None: at least this far …
FAR_DISPARITY_PX = 8.0  # … and on to where the widest pair's disparity falls to this (under 10 px tracks poorly)
# smaller floor offsets are left: the 116 pairs of the benchmarks' calibrated captures measure 0.06 px at most as
# a constant, 0.24 px fitted with the floor's height (stereo.floor_offset.FloorOffset)
MIN_FLOOR_OFFSET_PX = 0.2
FLOOR_HEIGHT_WARNING_M = 0.05  # a pair that sees the floor this far from z = 0 says so (calibrated: up to 3.5 cm)
FLOOR_CAMERA_HEIGHT_M = 0.3  # cameras lower than this above z = 0: the rig's world has no floor at z = 0

STAGES = ("rectify", "mask", "sgbm_h", "sgbm_v", "sgbm", "fuse", "filter", "total")


@dataclass(frozen=True)
class StereoConfig:
    """Options of the stereo stage (depths in metres, sizes in pixels); defaults for 640×480 people at 2–6 m.

    min_depth_m/max_depth_m bound the SGBM search and the depth gate; ``max_depth_m`` None: the farther of
    :data:`FAR_DEPTH_M` and the depth where the rig's widest pair sees :data:`FAR_DISPARITY_PX` of disparity (a
    rig with a long lens or a wide baseline is built for people farther away: 9 m from a 0.3 m baseline behind a
    40° lens, 29 px, was out of an 8 m search and nobody was found). mode: ``sgbm_3way`` (default),
    ``sgbm``, ``hh`` or ``hh4``. use_roi: match only the foreground's bounding box. parallel: run the two
    pairs in two threads. background_frames: frames sampled for the median background when the folder has
    none. rectify_alpha: cv2.stereoRectify's scaling (0 = only valid pixels). refine_window: window of the
    subpixel refinement (:func:`stereo.disparity.refine_disparity`), 0 to keep SGBM's own subpixel values.
    """

    min_depth_m: float = 1.5
    max_depth_m: float | None = None
    # each pair's constant disparity offset (a calibration error) measured on the floor of the background images
    # and taken out (stereo.floor_offset), where it is at least MIN_FLOOR_OFFSET_PX
    floor_offset: bool = True
    block_size: int = 5
    mode: str = "sgbm_3way"
    uniqueness_ratio: int = 10
    speckle_window_size: int = 100
    speckle_range: int = 2
    disp12_max_diff: int = 1
    refine_window: int = 7
    rectify_alpha: float = 0.0
    use_roi: bool = True
    parallel: bool = True
    colors: bool = True
    background_frames: int = 25
    fusion: FusionParams = field(default_factory=FusionParams)
    foreground: ForegroundParams = field(default_factory=ForegroundParams)
    clean: CleanParams = field(default_factory=CleanParams)


PARTNER_MAX_ANGLE_DEG = 45.0  # stereo_partners: a partner's optical axis within this of camera 0's


def stereo_partners(rig: Rig) -> tuple:
    """The cameras camera 0 is paired with (one or two): cameras 1 and 2 of a rig of up to three; of a larger
    rig, the two nearest camera 0 (by the distance between their centres) among those whose optical axis is
    within :data:`PARTNER_MAX_ANGLE_DEG` of camera 0's — the others see the person from another side, where
    rectification and matching fail — or, if fewer qualify, the nearest of all."""
    ref, others = rig.cameras[0], rig.cameras[1:]
    if len(others) <= 2:
        return tuple(others)
    cos_max = np.cos(np.radians(PARTNER_MAX_ANGLE_DEG))
    facing = [c for c in others if float(c.R[2] @ ref.R[2]) >= cos_max]
    pool = facing if len(facing) >= 2 else list(others)
    return tuple(sorted(pool, key=lambda c: float(np.linalg.norm(c.center_world - ref.center_world)))[:2])


class StereoProcessor:
    """Rectification maps, matchers and grids of one rig, computed once; ``process`` turns a triple into a Cloud.

    rig: camera 0 is the reference, camera 1 beside it, camera 2 above or below it. background: camera name
    → (H, W, 3) uint8 BGR empty scene (only camera 0's is used); without it the whole image is matched and
    the largest cluster is kept.
    """

    def __init__(self, rig: Rig, config: StereoConfig = StereoConfig(),
                 background: dict[str, np.ndarray] | None = None) -> None:
        self.rig, self.config = rig, config
        ref = rig.cameras[0]
        chosen = stereo_partners(rig)
        if len(rig.cameras) > 3:
            log.warning("%s: %d cameras; stereo pairs %s with %s", rig.source or "rig", len(rig.cameras), ref.name,
                        " and ".join(c.name for c in chosen))
        # a partner camera of another image size is matched through its images resized to camera 0's (and its K
        # scaled alike): a rectified pair needs one size; camera 0, the reference, keeps its pixels
        self._resize = {cam.name: (ref.width, ref.height) for cam in chosen
                        if (cam.width, cam.height) != (ref.width, ref.height)}
        partners = [resized_camera(cam, ref.width, ref.height) if cam.name in self._resize else cam for cam in chosen]
        for cam in chosen:
            if cam.name in self._resize:
                log.info("%s: camera %s's %d×%d images resized to %s's %d×%d for stereo", rig.source or "rig",
                         cam.name, cam.width, cam.height, ref.name, ref.width, ref.height)
        self.reference = ref.name
        bg = None if background is None else background.get(ref.name)
        self._background_blurred = None if bg is None else blur_for_mask(bg, config.foreground)
        self.pairs: list[RectifiedPair] = [rectify_pair(ref, cam, alpha=config.rectify_alpha) for cam in partners]
        self.focal_baseline = max(p.focal_px * p.baseline_m for p in self.pairs)  # the widest pair's f·B (px·m)
        self.max_depth_m = (config.max_depth_m if config.max_depth_m is not None else
                            max(FAR_DEPTH_M, self.focal_baseline / FAR_DISPARITY_PX))
        self.params: list[SGBMParams] = [
            sgbm_params_for(p.focal_px, p.baseline_m, min_depth_m=config.min_depth_m,
                            max_depth_m=self.max_depth_m, block_size=config.block_size, mode=config.mode,
                            uniqueness_ratio=config.uniqueness_ratio, speckle_window_size=config.speckle_window_size,
                            speckle_range=config.speckle_range, disp12_max_diff=config.disp12_max_diff,
                            refine_window=config.refine_window)
            for p in self.pairs]
        self.matchers = [make_matcher(p) for p in self.params]
        # the floor at z = 0 (CleanParams.floor_m, the pairs' floor offsets) only where the rig has one: every
        # camera above it
        heights = [float(c.center_world[2]) for c in (ref, *chosen)]
        has_floor = min(heights) >= FLOOR_CAMERA_HEIGHT_M
        self._floor_m = config.clean.floor_m if has_floor else None
        if not has_floor and (config.clean.floor_m is not None or config.floor_offset):
            log.info("%s: camera at z = %.2f m: no floor at z = 0, points near it kept, no floor offsets",
                     rig.source or "rig", min(heights))
        # a calibration error's constant disparity offset of each pair, read off the floor of the empty scene
        self.disparity_offsets = (self._floor_offsets(chosen, background)
                                  if config.floor_offset and has_floor and background is not None
                                  else [0.0] * len(self.pairs))
        self.norms = [ray_norms(p.K_rect, p.size) for p in self.pairs]
        self.transfers = [grid_transfer_maps(p, self.pairs[0]) for p in self.pairs[1:]]
        # where each rectified-left pixel of pair 0 comes from in camera 0's image (for the points' colours)
        self._source_xy = cv2.convertMaps(*self.pairs[0].maps_left, cv2.CV_32FC1)
        self._pool = ThreadPoolExecutor(max_workers=2) if config.parallel and len(self.pairs) > 1 else None

    @classmethod
    def for_folder(cls, folder: InputFolder, config: StereoConfig = StereoConfig()) -> StereoProcessor:
        """A processor for an input folder, with its background (given, or the median of sampled frames)."""
        return cls(folder.rig, config, background_for_folder(folder, config))

    def close(self) -> None:
        if self._pool is not None:
            self._pool.shutdown()
            self._pool = None

    def __enter__(self) -> StereoProcessor:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # ------------------------------------------------------------------------------------------- steps
    def _floor_offsets(self, partners: tuple, background: dict[str, np.ndarray]) -> list[float]:
        """Each pair's disparity offset (pixels) to take out, read off the floor of the background images
        (:func:`stereo.floor_offset.floor_disparity_offset`; 0 where a camera has no background, the floor is
        not seen, or the offset is under :data:`MIN_FLOOR_OFFSET_PX`), each one found with a warning."""
        ref, where = self.rig.cameras[0], self.rig.source or "rig"
        offsets = [0.0] * len(self.pairs)
        for k, (pair, cam) in enumerate(zip(self.pairs, partners, strict=True)):
            if ref.name not in background or cam.name not in background:
                continue
            found = floor_disparity_offset(pair, self.params[k], self.matchers[k],
                                           self._grey(ref.name, background[ref.name]),
                                           self._grey(cam.name, background[cam.name]))
            if found is None:
                continue
            if abs(found.floor_z) >= FLOOR_HEIGHT_WARNING_M:
                log.warning("%s: pair %s–%s sees the floor at z = %+.3f m, not 0 (rig.yaml's world must have its "
                            "floor at z = 0)", where, ref.name, cam.name, found.floor_z)
            # an offset only where the constant and the fit with the floor's height both find one (a floor a few cm
            # off z = 0 moves the constant alone; a narrow range of floor depths, the fit alone)
            if min(abs(found.constant), abs(found.fitted)) >= MIN_FLOOR_OFFSET_PX and found.constant * found.fitted > 0:
                offsets[k] = found.constant
                log.warning("%s: pair %s–%s: the floor's disparity is off by %+.2f px (about %.2f° of rotation "
                            "between the cameras); taken out (over %d floor pixels), but the rig wants calibrating "
                            "again", where, ref.name, cam.name, found.constant,
                            np.degrees(np.arctan(abs(found.constant) / pair.focal_px)), found.pixels)
        return offsets

    def _grey(self, name: str, image: np.ndarray) -> np.ndarray:
        """Camera ``name``'s image in grey, at camera 0's size if it is a partner of another size (cv2.INTER_AREA
        to shrink, without aliasing; cubic to enlarge)."""
        grey = cv2.cvtColor(image, cv2.COLOR_BGR2GRAY) if image.ndim == 3 else image
        size = self._resize.get(name)
        if size is None:
            return grey
        return cv2.resize(grey, size, interpolation=cv2.INTER_AREA if size[0] < grey.shape[1] else cv2.INTER_CUBIC)

    def _match(self, k: int, left: np.ndarray, right: np.ndarray,
               roi: tuple[int, int, int, int]) -> tuple[np.ndarray, np.ndarray, float]:
        t0 = time.perf_counter()
        disp = compute_disparity(self.matchers[k], self.params[k], left, right, roi)
        if self.disparity_offsets[k]:
            disp -= self.disparity_offsets[k]
        x0, y0, x1, y1 = roi
        sigma = np.full_like(disp, np.nan)
        if x1 > x0 and y1 > y0:
            sigma[y0:y1, x0:x1] = disparity_sigma(disp[y0:y1, x0:x1])
        return disp, sigma, (time.perf_counter() - t0) * 1e3

    def _ranges(self, k: int, disp: np.ndarray, sigma: np.ndarray,
                box: tuple[int, int, int, int]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Range, its σ and the disparity σ inside ``box`` of pair k's grid (each (h, w) float32)."""
        x0, y0, x1, y1 = box
        d, s = disp[y0:y1, x0:x1], sigma[y0:y1, x0:x1]
        r, sr = range_from_disparity(self.pairs[k], d, s, self.norms[k][y0:y1, x0:x1])
        return r, sr, s

    def _colours(self, image: np.ndarray, rows: np.ndarray, cols: np.ndarray) -> np.ndarray:
        """RGB 0..1 (N, 3) float32 of camera 0's image at rectified pixels of pair 0 (nearest source pixel)."""
        mx, my = self._source_xy
        h, w = image.shape[:2]
        x = np.clip(np.rint(mx[rows, cols]).astype(np.int32), 0, w - 1)
        y = np.clip(np.rint(my[rows, cols]).astype(np.int32), 0, h - 1)
        return image[y, x][:, ::-1].astype(np.float32) * (1.0 / 255.0)

    def process(self, images: dict[str, np.ndarray], frame: int = 0) -> Cloud:
        """The person's cloud from one frame's images (camera name → (H, W, 3) uint8 BGR)."""
        cfg, pairs, t = self.config, self.pairs, {}
        clock = time.perf_counter()
        t_start = clock

        def lap(name: str) -> None:
            nonlocal clock
            now = time.perf_counter()
            t[name] = (now - clock) * 1e3
            clock = now

        ref_img = images[self.reference]
        at_border = False
        outline = np.zeros((0, 2), dtype=np.float32)
        if self._background_blurred is not None:
            fg = foreground_mask(ref_img, self._background_blurred, cfg.foreground,
                                 background_blurred=True).astype(np.uint8)
            at_border = touches_border(fg.astype(bool))
            outline = foreground_outline(fg.astype(bool))
            fg_rect = [remap(fg, p.maps_left, interpolation=cv2.INTER_NEAREST).astype(bool) for p in pairs]
        else:
            fg_rect = [np.ones((p.size[1], p.size[0]), dtype=bool) for p in pairs]
        # the box SGBM and the fusion work in: the foreground's bounding box (empty mask → empty box)
        boxes = [(mask_roi(m, margin_px=2 * cfg.block_size) or (0, 0, 0, 0)) if cfg.use_roi
                 else (0, 0, p.size[0], p.size[1]) for m, p in zip(fg_rect, pairs, strict=True)]
        lap("mask")

        grey = {name: self._grey(name, img) for name, img in images.items()}
        windows = [match_window(prm, box, p.size) for prm, box, p in zip(self.params, boxes, pairs, strict=True)]
        rect = [(remap_window(grey[p.left], p.maps_left, win, p.size),
                 remap_window(grey[p.right], p.maps_right, win, p.size)) for p, win in zip(pairs, windows, strict=True)]
        lap("rectify")

        jobs = [(k, *rect[k], boxes[k]) for k in range(len(pairs))]
        if self._pool is not None:
            results = list(self._pool.map(lambda job: self._match(*job), jobs))
        else:
            results = [self._match(*job) for job in jobs]
        t["sgbm_h"] = results[0][2]
        t["sgbm_v"] = results[1][2] if len(results) > 1 else 0.0
        lap("sgbm")

        x0, y0, x1, y1 = boxes[0]
        if x1 <= x0 or y1 <= y0:  # no foreground: nobody in view
            t["fuse"] = t["filter"] = 0.0
            t["total"] = (time.perf_counter() - t_start) * 1e3
            return Cloud(frame=frame, points=np.zeros((0, 3), np.float32),
                         colors=np.zeros((0, 3), np.float32) if cfg.colors else None, n_raw=0, timings_ms=t,
                         at_border=at_border, outline_px=outline)
        fused, sigma, d_sigma = self._ranges(0, results[0][0], results[0][1], boxes[0])
        for k in range(1, len(pairs)):
            h_k, w_k = pairs[k].size[1], pairs[k].size[0]
            stack = np.full((h_k, w_k, 3), np.nan, dtype=np.float32)
            bx0, by0, bx1, by1 = boxes[k]
            stack[by0:by1, bx0:bx1] = np.dstack(self._ranges(k, results[k][0], results[k][1], boxes[k]))
            maps = tuple(np.ascontiguousarray(m[y0:y1, x0:x1]) if m is not None and m.size else m
                         for m in self.transfers[k - 1])
            moved = _transfer(stack, maps)
            fused, _source = fuse_ranges(fused, sigma, d_sigma, moved[..., 0], moved[..., 1], moved[..., 2],
                                         cfg.fusion)
        keep = depth_gate(fused, fg_rect[0][y0:y1, x0:x1], min_m=cfg.min_depth_m, max_m=self.max_depth_m,
                          gate_m=cfg.clean.gate_m)
        rows, cols = np.nonzero(keep)
        points = points_at(pairs[0], fused[rows, cols], rows + y0, cols + x0)
        colours = self._colours(ref_img, rows + y0, cols + x0) if cfg.colors else None
        if self._floor_m is not None:
            points, colours = drop_floor_patch(points, colours, self._floor_m)
        lap("fuse")

        cleaned, cleaned_colours = clean_cloud(points, colours, cfg.clean)
        lap("filter")
        t["total"] = (time.perf_counter() - t_start) * 1e3
        return Cloud(frame=frame, points=cleaned, colors=cleaned_colours, n_raw=len(points), timings_ms=t,
                     at_border=at_border, outline_px=outline)


def _transfer(stack: np.ndarray, maps: tuple[np.ndarray, np.ndarray]) -> np.ndarray:
    """Resample an (H, W, C) float32 map onto another grid, nearest neighbour, NaN outside."""
    return cv2.remap(np.ascontiguousarray(stack, dtype=np.float32), maps[0], maps[1], cv2.INTER_NEAREST,
                     borderMode=cv2.BORDER_CONSTANT, borderValue=(np.nan,) * 4)


def background_for_folder(folder: InputFolder, config: StereoConfig = StereoConfig()) -> dict[str, np.ndarray]:
    """The empty scene of camera 0 and its stereo partners: ``DIR/background/`` where present, else a median
    of sampled frames (camera 0's for the person's mask; the partners' for the pairs' floor offsets,
    :mod:`stereo.floor_offset`).

    Returns camera name → (H, W, 3) uint8 BGR. The median reads ``config.background_frames`` frames spread
    over the sequence (one at a time, keeping only the images of the cameras without a background).
    """
    used = [folder.rig.cameras[0].name, *(c.name for c in stereo_partners(folder.rig))]
    given = dict(read_background(folder) or {})
    missing = [name for name in used if name not in given]
    if not missing:
        return given
    idx = sample_indices(folder.n_frames, config.background_frames)
    log.info("no background image for %s: median of %d frames", ", ".join(missing), len(idx))
    samples: dict[str, list[np.ndarray]] = {name: [] for name in missing}
    for i in idx:
        images = read_frame(folder, int(i))
        for name in missing:
            samples[name].append(images[name])
    return {**given, **{name: median_background(samples[name]) for name in missing}}


def iter_clouds(folder: InputFolder, config: StereoConfig = StereoConfig()) -> Iterator[Cloud]:
    """Stream the person's cloud of every frame of an input folder (one frame in memory at a time)."""
    with StereoProcessor.for_folder(folder, config) as proc:
        for index, images in iter_frames(folder):
            yield proc.process(images, frame=index)

"""Stereo rectification of a camera pair, so that matching runs along image rows.

For a pair (reference camera ``a``, other camera ``b``) we take the rectifying rotations of
``cv2.stereoRectify`` (with ``CALIB_ZERO_DISPARITY``, so both rectified images share one intrinsic matrix)
and compose them with a rotation ``S`` about the rectified optical axis that turns the baseline into the
rectified +x axis. Then, whatever the layout — camera 1 beside camera 0, camera 2 above or below it — camera
``a`` is the *left* image of the rectified pair, epipolar lines are rows, and a point at depth Z appears at
``u_b = u_a − f·B/Z``: the disparity ``d = f·B/Z`` is positive. For a vertical pair S is a 90° rotation: the
"rotate the rectified images so SGBM runs along rows" step is baked into the remap tables, at no run-time
cost. Undistortion is included in the same tables (``cv2.initUndistortRectifyMap``), computed once per rig.

Frames: ``rect_from_world`` maps world points (metres) into the rectified frame of camera ``a`` (origin at
``a``'s optical centre, x along the baseline towards ``b``, z forward); pixels of the rectified images follow
``K_rect`` in that frame.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from stereo.rig import Camera


@dataclass(frozen=True)
class RectifiedPair:
    """Rectification of one camera pair; ``left`` is the reference camera (its rectified image is the left one).

    size: (width, height) of both rectified images, pixels (a vertical pair's is the camera's transposed).
    K_rect: (3, 3) intrinsics of both rectified images. baseline_m: distance between the optical centres.
    rect_R, rect_t: (3, 3), (3,) world → rectified-left frame, ``x_rect = rect_R · x_world + rect_t``.
    rect_from_cam: (3, 3) rotation from the left camera's own frame into the rectified-left frame.
    maps_left, maps_right: fixed-point ``cv2.remap`` tables (CV_16SC2 map, CV_16UC1 interpolation map).
    """

    left: str
    right: str
    vertical: bool
    size: tuple[int, int]
    K_rect: np.ndarray
    baseline_m: float
    rect_R: np.ndarray
    rect_t: np.ndarray
    rect_from_cam: np.ndarray
    maps_left: tuple[np.ndarray, np.ndarray]
    maps_right: tuple[np.ndarray, np.ndarray]

    @property
    def focal_px(self) -> float:
        return float(self.K_rect[0, 0])

    def depth_from_disparity(self, disparity_px: np.ndarray) -> np.ndarray:
        """Z = f·B/d in metres (rectified frame), for positive disparities (any shape)."""
        return self.focal_px * self.baseline_m / disparity_px

    def rect_to_world(self, points_rect: np.ndarray) -> np.ndarray:
        """(N, 3) rectified-left-frame points → (N, 3) float32 world points (metres).

        ``x_world = Rᵀ·(x_rect − t)``, applied with ``cv2.transform`` (no BLAS call, whose worker threads
        would contend with OpenCV's on a small machine).
        """
        R_inv = self.rect_R.T
        M = np.hstack([R_inv, (-R_inv @ self.rect_t)[:, None]]).astype(np.float32)
        pts = np.ascontiguousarray(points_rect, dtype=np.float32).reshape(-1, 1, 3)
        return cv2.transform(pts, M).reshape(-1, 3)


def _baseline_rotation(direction: np.ndarray) -> np.ndarray:
    """Rotation S about z (3, 3) taking the xy-part of ``direction`` to +x (rows of S are the new axes)."""
    x = np.array([direction[0], direction[1], 0.0])
    x /= np.linalg.norm(x)
    z = np.array([0.0, 0.0, 1.0])
    return np.stack([x, np.cross(z, x), z])


def rectify_pair(left: Camera, right: Camera, *, alpha: float = 0.0, max_zoom: float = 1.15) -> RectifiedPair:
    """Rectify (``left``, ``right``): maps, shared intrinsics and frames (see module docstring).

    alpha: cv2.stereoRectify's free scaling, 0 (only valid pixels, zoomed in) … 1 (every source pixel kept).
    Both cameras must have the same image size. When keeping only valid pixels would zoom in by more than
    ``max_zoom`` over ``left``'s focal length (a baseline far from horizontal or vertical, cameras turned
    against each other), most of ``left``'s view would be lost, and with it a person off the centre; the
    rectified grid then keeps ``left``'s focal length and grows to hold all of ``left``'s image (its corners
    lie outside ``right``'s view, where nothing matches). The robustness benchmark's toed-in rig (camera 2
    18 cm up, 6 cm aside, pitched 3°) zoomed 2.2× and kept about a fifth of camera 0's view.
    """
    if (left.width, left.height) != (right.width, right.height):
        raise ValueError(f"cameras {left.name} and {right.name} differ in image size")
    size = (left.width, left.height)
    R_rel = right.R @ left.R.T  # left camera frame → right camera frame
    T_rel = (right.t - R_rel @ left.t).reshape(3, 1)
    R1, R2, P1, P2, _Q, _roi1, _roi2 = cv2.stereoRectify(
        left.K, left.dist, right.K, right.dist, size, R_rel, T_rel,
        flags=cv2.CALIB_ZERO_DISPARITY, alpha=alpha)
    # centre of `right` in the rectified-left frame: −R2ᵀ·(R2·T)… simply R1 · (centre of right in left frame)
    centre_right = R1 @ (-R_rel.T @ T_rel.ravel())
    vertical = abs(centre_right[1]) > abs(centre_right[0])
    S = _baseline_rotation(centre_right)
    # rotate the rectified image plane: pixel offsets from the principal point turn with S's 2×2 block
    f, c = P1[0, 0], P1[:2, 2]
    w, h = size
    corners = np.array([[0, 0], [w - 1, 0], [0, h - 1], [w - 1, h - 1]], dtype=float) - c
    turned = corners @ S[:2, :2].T
    c_new = -turned.min(axis=0)
    span = turned.max(axis=0) - turned.min(axis=0)
    R1n, R2n = S @ R1, S @ R2
    f_left = float(np.sqrt(left.K[0, 0] * left.K[1, 1]))
    if f > max_zoom * f_left:
        f, c_new, span = f_left, *_covering_grid(left, R1n, f_left)
    size_new = (int(round(span[0])) + 1, int(round(span[1])) + 1)
    K_rect = np.array([[f, 0.0, c_new[0]], [0.0, f, c_new[1]], [0.0, 0.0, 1.0]])
    maps_l = cv2.initUndistortRectifyMap(left.K, left.dist, R1n, K_rect, size_new, cv2.CV_16SC2)
    maps_r = cv2.initUndistortRectifyMap(right.K, right.dist, R2n, K_rect, size_new, cv2.CV_16SC2)
    return RectifiedPair(
        left=left.name, right=right.name, vertical=bool(vertical), size=size_new, K_rect=K_rect,
        baseline_m=float(np.linalg.norm(T_rel)), rect_R=R1n @ left.R, rect_t=R1n @ left.t,
        rect_from_cam=R1n, maps_left=maps_l, maps_right=maps_r)


def _covering_grid(camera: Camera, rect_from_cam: np.ndarray, f: float) -> tuple[np.ndarray, np.ndarray]:
    """Principal point (2,) and span (2,) px of a rectified grid of focal ``f`` that holds all of ``camera``'s
    image: the bounding box of its border pixels, undistorted and turned by ``rect_from_cam`` (each side at
    most twice the image's longer side)."""
    w, h = camera.width, camera.height
    xs, ys = np.linspace(0, w - 1, 33), np.linspace(0, h - 1, 25)
    border = np.concatenate([np.stack([xs, np.zeros_like(xs)], 1), np.stack([xs, np.full_like(xs, h - 1)], 1),
                             np.stack([np.zeros_like(ys), ys], 1), np.stack([np.full_like(ys, w - 1), ys], 1)])
    rect = cv2.undistortPoints(border.reshape(-1, 1, 2), camera.K, camera.dist, R=rect_from_cam).reshape(-1, 2) * f
    lo, hi = rect.min(axis=0), rect.max(axis=0)
    span = np.minimum(hi - lo, 2.0 * max(w, h))
    return -lo, span


def remap(image: np.ndarray, maps: tuple[np.ndarray, np.ndarray], *,
          interpolation: int = cv2.INTER_LINEAR) -> np.ndarray:
    """Warp one image (H, W[, C]) into a rectified grid with precomputed ``maps`` (black outside)."""
    return cv2.remap(image, maps[0], maps[1], interpolation, borderMode=cv2.BORDER_CONSTANT, borderValue=0)


def remap_window(image: np.ndarray, maps: tuple[np.ndarray, np.ndarray], window: tuple[int, int, int, int],
                 size: tuple[int, int]) -> np.ndarray:
    """A rectified image of grid ``size`` (width, height) with only ``window`` (x0, y0, x1, y1) computed (0 elsewhere).

    Remapping just the part a matcher reads saves most of the remap cost when the person fills a small box.
    """
    x0, y0, x1, y1 = window
    out = np.zeros((size[1], size[0]) + image.shape[2:], dtype=image.dtype)
    if x1 > x0 and y1 > y0:
        sub = tuple(np.ascontiguousarray(m[y0:y1, x0:x1]) if m is not None and m.size else m for m in maps)
        out[y0:y1, x0:x1] = remap(image, sub)
    return out


def rectify_images(pair: RectifiedPair, left_image: np.ndarray,
                   right_image: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The rectified (left, right) images of ``pair``, each (size[1], size[0][, C])."""
    return remap(left_image, pair.maps_left), remap(right_image, pair.maps_right)


def grid_transfer_maps(src: RectifiedPair, dst: RectifiedPair) -> tuple[np.ndarray, np.ndarray]:
    """Nearest-neighbour remap tables sampling ``src``'s rectified-left grid at ``dst``'s pixels.

    Both pairs must share their left camera: the two rectified-left frames then differ by a rotation about
    the optical centre, so a ``dst`` pixel's ray lands on the ``src`` pixel ``K_src · R · K_dst⁻¹ · [u v 1]``.
    Used to bring one pair's range map onto the other's grid for fusion (ranges are invariant to rotation).
    """
    if src.left != dst.left:
        raise ValueError("grid transfer needs pairs that share their left camera")
    w, h = dst.size
    u, v = np.meshgrid(np.arange(w, dtype=np.float64), np.arange(h, dtype=np.float64))
    rays = np.stack([u, v, np.ones_like(u)], axis=-1) @ np.linalg.inv(dst.K_rect).T
    R = src.rect_from_cam @ dst.rect_from_cam.T
    p = rays @ (src.K_rect @ R).T
    map_x = (p[..., 0] / p[..., 2]).astype(np.float32)
    map_y = (p[..., 1] / p[..., 2]).astype(np.float32)
    return cv2.convertMaps(map_x, map_y, cv2.CV_16SC2, nninterpolation=True)

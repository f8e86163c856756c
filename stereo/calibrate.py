"""Calibrating a multi-camera rig from synchronised views of a planar board (:mod:`stereo.board`).

Model
-----
Camera c sees corner j (board frame ``X_j``, metres) of the board in view v at the pixel

    u_cvj = π(θ_c; R_c · (B_v X_j + b_v) + t_c)                                               (1)

where ``(B_v, b_v)`` is the board's pose in camera 0's frame (camera0_from_board), ``(R_c, t_c)`` camera c's
pose relative to camera 0 (camera_c_from_camera0; camera 0 is fixed at (I, 0), which fixes the gauge; the
known square size fixes the scale), and π the OpenCV pinhole + distortion model with intrinsics
θ_c = (fx, fy, cx, cy, k1, k2, p1, p2, k3) (:func:`stereo.bundle.project_points`, Eq. 2).

Steps (:func:`calibrate_rig` only calls them)
---------------------------------------------
1. Intrinsics per camera (:func:`calibrate_intrinsics`): ``cv2.calibrateCamera`` (Zhang's method, then
   Levenberg–Marquardt) over the views where that camera found at least ``min_corners`` non-collinear corners;
   it also gives camera_c_from_board for each of those views.
2. Relative poses (:func:`relative_pose`): each view that camera c shares with camera 0 gives one estimate
   ``T_cb(v) · T_0b(v)⁻¹``; they are averaged robustly (the medoid by rotation angle, then the chordal mean
   of the rotations and the mean of the translations within three median deviations of it).
3. Board poses in camera 0's frame: camera 0's own estimate, else ``T_c0⁻¹ · T_cb(v)`` from a camera that saw it.
4. Joint refinement of (1) over every observation (:func:`stereo.bundle.refine`): all intrinsics, relative
   poses and board poses by Levenberg–Marquardt with a Huber loss (1 px scale, by reweighting); the Jacobian
   (:func:`stereo.bundle.reprojection_jacobian`) by central differences grouped by its sparsity — a residual
   depends only on its camera's intrinsics and pose and its view's board pose, so 42 evaluations give all of
   it — and each step solves the sparse normal equations directly. (``scipy.optimize.least_squares`` with
   ``jac_sparsity`` was tried first: its iterative LSMR steps crawl on this ill-conditioned problem — the
   principal point, p1 and p2 trade off — and it stopped at its evaluation limit with the principal point
   still 0.5 px from the optimum.)
5. World frame (:func:`world_from_floor`, :func:`world_upright`): the board lying on the floor in a chosen
   view defines Z = 0 with Z up (world = board x, −y, −z: the printed face looks up), else camera 0's frame
   turned so that its y axis points down the world's Z (world X = camera x, Y = camera z, Z = −camera y;
   origin at camera 0).
"""

from __future__ import annotations

import logging
from collections.abc import Sequence
from dataclasses import dataclass

import cv2
import numpy as np

from stereo.board import BoardSpec, Detection, charuco_board
from stereo.bundle import Observations, refine, reprojection_residuals, rotation_matrices, unpack_parameters
from stereo.errors import InputError
from stereo.rig import Camera, Rig

log = logging.getLogger(__name__)

BOARD_FROM_WORLD = np.diag([1.0, -1.0, -1.0, 1.0])  # floor board: world = (x, −y, −z) of the board (its own inverse)
CAMERA0_FROM_UPRIGHT = np.array([[1.0, 0, 0, 0], [0, 0, -1, 0], [0, 1, 0, 0], [0, 0, 0, 1]])


@dataclass(frozen=True)
class CalibrationOptions:
    """fps: the rig's frame rate; floor_view: image index of the board lying on the floor (None: camera 0
    upright); min_views: images per camera with the board; min_corners: corners for an image to count;
    min_shared_views: images a camera must share with camera 0."""

    fps: float = 14.0
    floor_view: int | None = None
    min_views: int = 5
    min_corners: int = 6
    min_shared_views: int = 3


@dataclass(frozen=True)
class CameraReport:
    """How well one camera is calibrated: ``views`` the image indices used, ``view_rms_px`` the RMS
    reprojection error (px) of each after the joint refinement, ``rms_px`` over all its corners, and
    ``initial_rms_px`` that of its own ``calibrateCamera`` (step 1)."""

    name: str
    views: tuple[int, ...]
    view_rms_px: tuple[float, ...]
    rms_px: float
    initial_rms_px: float

    def worst_views(self, k: int = 3) -> list[tuple[int, float]]:
        """The ``k`` views with the largest RMS error: (image index, px), worst first."""
        order = np.argsort(self.view_rms_px)[::-1][:k]
        return [(self.views[i], self.view_rms_px[i]) for i in order]


@dataclass(frozen=True)
class Calibration:
    """A calibrated rig and its report. ``board_views`` (V,) the image indices of ``camera0_from_board``
    (V, 4, 4); ``camera0_from_world`` (4, 4) the world frame chosen; ``rms_px`` over every corner."""

    rig: Rig
    reports: tuple[CameraReport, ...]
    board_views: tuple[int, ...]
    camera0_from_board: np.ndarray
    camera0_from_world: np.ndarray
    rms_px: float
    iterations: int

    @property
    def baselines_m(self) -> tuple[float, ...]:
        """Distance (m) of each camera's centre from camera 0's."""
        c0 = self.rig.cameras[0].center_world
        return tuple(float(np.linalg.norm(c.center_world - c0)) for c in self.rig.cameras)


# ----------------------------------------------------------------------------------------------- poses
def _transform(R: np.ndarray, t: np.ndarray) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R, np.asarray(t).ravel()
    return T


def _pose_from_vectors(rvec: np.ndarray, tvec: np.ndarray) -> np.ndarray:
    return _transform(rotation_matrices(rvec)[0], tvec)


def _vectors_from_pose(T: np.ndarray) -> np.ndarray:
    return np.concatenate([cv2.Rodrigues(T[:3, :3])[0].ravel(), T[:3, 3]])


def _angle_between(Ra: np.ndarray, Rb: np.ndarray) -> np.ndarray:
    """Rotation angles (rad) of Ra_i Rb_jᵀ: (N, 3, 3) × (M, 3, 3) → (N, M)."""
    trace = np.einsum("nab,mab->nm", Ra, Rb)
    return np.arccos(np.clip((trace - 1) / 2, -1.0, 1.0))


# ----------------------------------------------------------------------------------------------- steps 1–3
def usable_views(detections: Sequence[Detection], spec: BoardSpec, min_corners: int) -> list[int]:
    """Indices of the detections with ≥ ``min_corners`` corners, not all on one line (ChArUco)."""
    board = charuco_board(spec) if spec.kind == "charuco" else None
    keep = []
    for i, det in enumerate(detections):
        if det.count < min_corners:
            continue
        if board is not None and board.checkCharucoCornersCollinear(det.ids.reshape(-1, 1).astype(np.int32)):
            continue
        keep.append(i)
    return keep


def calibrate_intrinsics(detections: Sequence[Detection], views: Sequence[int], spec: BoardSpec,
                         size: tuple[int, int]) -> tuple[np.ndarray, np.ndarray, list[np.ndarray], float]:
    """Step 1 for one camera: (K (3, 3), dist (5,), camera_from_board (4, 4) per view in ``views``, RMS px)."""
    corners = spec.corner_points().astype(np.float32)
    obj = [corners[detections[v].ids] for v in views]
    img = [detections[v].pixels.astype(np.float32).reshape(-1, 1, 2) for v in views]
    criteria = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 100, 1e-12)
    rms, K, dist, rvecs, tvecs = cv2.calibrateCamera(obj, img, tuple(size), None, None, criteria=criteria)
    poses = [_transform(cv2.Rodrigues(r)[0], t) for r, t in zip(rvecs, tvecs, strict=True)]
    return K, np.asarray(dist, dtype=np.float64).ravel()[:5], poses, float(rms)


def relative_pose(camera_from_board: Sequence[np.ndarray], camera0_from_board: Sequence[np.ndarray]) -> np.ndarray:
    """Step 2: camera_from_camera0 (4, 4), the robust mean of ``T_cb(v) T_0b(v)⁻¹`` over shared views v."""
    cands = np.array([Tc @ np.linalg.inv(T0) for Tc, T0 in zip(camera_from_board, camera0_from_board, strict=True)])
    Rs, ts = cands[:, :3, :3], cands[:, :3, 3]
    angles = _angle_between(Rs, Rs)
    medoid = int(np.argmin(angles.sum(axis=1)))
    dev_r = angles[medoid]
    dev_t = np.linalg.norm(ts - ts[medoid], axis=1)
    keep = (dev_r <= max(3 * np.median(dev_r), 1e-3)) & (dev_t <= max(3 * np.median(dev_t), 1e-3))
    U, _, Vt = np.linalg.svd(Rs[keep].sum(axis=0))
    R = U @ np.diag([1.0, 1.0, np.linalg.det(U @ Vt)]) @ Vt
    return _transform(R, ts[keep].mean(axis=0))


# ----------------------------------------------------------------------------------------------- step 5
def world_from_floor(camera0_from_board: np.ndarray) -> np.ndarray:
    """camera0_from_world (4, 4) for a board (camera0_from_board (4, 4)) lying face up on the floor:
    world = board x, −y, −z, so the floor is Z = 0 with Z up and the board's corner at the origin."""
    return camera0_from_board @ BOARD_FROM_WORLD


def world_upright() -> np.ndarray:
    """camera0_from_world (4, 4) of camera 0's frame turned so that its y axis points down the world's Z."""
    return CAMERA0_FROM_UPRIGHT.copy()


# ----------------------------------------------------------------------------------------------- entry point
def _check_inputs(detections, spec, sizes, names, opts: CalibrationOptions) -> int:
    if len(names) < 2 or len(detections) != len(names) or len(sizes) != len(names):
        raise InputError(f"calibration needs ≥ 2 cameras with detections and image sizes, found {len(names)} "
                         f"names, {len(detections)} detection lists, {len(sizes)} sizes")
    n_images = len(detections[0])
    if any(len(d) != n_images for d in detections):
        raise InputError(f"cameras have different numbers of images: {[len(d) for d in detections]}")
    if opts.floor_view is not None and not 0 <= opts.floor_view < n_images:
        raise InputError(f"--floor: image index {opts.floor_view} out of range 0..{n_images - 1}")
    return n_images


def _too_few_views(name: str, found: int, n_images: int, detections: Sequence[Detection], spec: BoardSpec,
                   min_views: int) -> InputError:
    """The error for a camera that found the board too rarely, saying whether the spec looks wrong."""
    text = f"camera {name}: the board was found in {found} of {n_images} images (need at least {min_views})"
    markers = sum(max(d.markers, 0) for d in detections)
    with_markers = sum(d.markers > 0 for d in detections)
    corners = sum(d.count for d in detections)
    if spec.kind == "charuco" and markers == 0:
        hint = f"no {spec.dictionary} markers in any image: is the dictionary (--board …:DICT) right?"
    elif spec.kind == "charuco" and corners == 0:
        hint = (f"{markers} {spec.dictionary} markers in {with_markers} images but no board corners: do the size "
                f"({spec.cols}x{spec.rows} squares) and the square/marker lengths match the board?")
    elif spec.kind == "chessboard" and corners == 0:
        hint = (f"no {spec.cols}x{spec.rows}-square chessboard in any image: COLSxROWS counts squares, not inner "
                "corners; is the whole board in view?")
    else:
        hint = "take more images with the board in view of this camera"
    return InputError(f"{text}; {hint}")


def check_views(name: str, detections: Sequence[Detection], spec: BoardSpec, *, min_views: int = 5,
                min_corners: int = 6) -> list[int]:
    """The usable views of camera ``name`` (:func:`usable_views`); InputError naming the camera and the count,
    and saying whether the board spec looks wrong, when there are fewer than ``min_views``."""
    views = usable_views(detections, spec, min_corners)
    if len(views) < min_views:
        raise _too_few_views(name, len(views), len(detections), detections, spec, min_views)
    return views


def _board_poses(views: list[int], per_camera: list[dict[int, np.ndarray]],
                 camera_from_camera0: list[np.ndarray]) -> np.ndarray:
    """Step 3: camera0_from_board (V, 4, 4) for every view seen by some camera."""
    poses = []
    for v in views:
        c = next(c for c, seen in enumerate(per_camera) if v in seen)
        poses.append(np.linalg.inv(camera_from_camera0[c]) @ per_camera[c][v])
    return np.array(poses)


def calibrate_rig(detections: Sequence[Sequence[Detection]], spec: BoardSpec, sizes: Sequence[tuple[int, int]],
                  names: Sequence[str], options: CalibrationOptions | None = None) -> Calibration:
    """Calibrate a rig from board detections: ``detections[c][i]`` camera c's corners in image i (all cameras
    the same number of synchronised images), ``sizes[c]`` its (width, height) px, ``names[c]`` its name;
    camera 0 is the reference. Raises InputError for too few or badly matching board views."""
    opts = options or CalibrationOptions()
    _check_inputs(detections, spec, sizes, names, opts)
    used = [check_views(name, d, spec, min_views=opts.min_views, min_corners=opts.min_corners)
            for name, d in zip(names, detections, strict=True)]
    intrinsics = [calibrate_intrinsics(d, v, spec, s) for d, v, s in zip(detections, used, sizes, strict=True)]
    per_camera = [dict(zip(v, poses, strict=True)) for v, (_, _, poses, _) in zip(used, intrinsics, strict=True)]
    relative = [np.eye(4)]
    for c in range(1, len(names)):
        shared = sorted(set(per_camera[c]) & set(per_camera[0]))
        if len(shared) < opts.min_shared_views:
            raise InputError(f"camera {names[c]}: sees the board in only {len(shared)} images together with camera "
                             f"{names[0]} (need at least {opts.min_shared_views})")
        relative.append(relative_pose([per_camera[c][v] for v in shared], [per_camera[0][v] for v in shared]))
    views = sorted(set().union(*map(set, used)))
    if opts.floor_view is not None and opts.floor_view not in views:
        raise InputError(f"--floor: no camera found the board in image {opts.floor_view}")
    boards = _board_poses(views, per_camera, relative)
    obs = _observations(detections, used, views, spec)
    x0 = np.concatenate(
        [np.concatenate([[K[0, 0], K[1, 1], K[0, 2], K[1, 2]], d]) for K, d, _, _ in intrinsics]
        + [_vectors_from_pose(T) for T in relative[1:]] + [_vectors_from_pose(T) for T in boards])
    result = refine(x0, obs, len(names), len(views))
    return _assemble(result, obs, names, sizes, used, views, intrinsics, opts)


def _observations(detections, used, views, spec: BoardSpec) -> Observations:
    index = {v: i for i, v in enumerate(views)}
    corners = spec.corner_points()
    cam, view, pts, pix = [], [], [], []
    for c, vs in enumerate(used):
        for v in vs:
            det = detections[c][v]
            cam.append(np.full(det.count, c))
            view.append(np.full(det.count, index[v]))
            pts.append(corners[det.ids])
            pix.append(det.pixels)
    return Observations(np.concatenate(cam), np.concatenate(view), np.concatenate(pts), np.concatenate(pix))


def _assemble(result, obs: Observations, names, sizes, used, views, intrinsics, opts: CalibrationOptions
              ) -> Calibration:
    """The rig (in the world frame of step 5) and the report from the refined parameters."""
    n_cameras, n_views = len(names), len(views)
    intr, ext, board_vecs = unpack_parameters(result.x, n_cameras, n_views)
    boards = np.array([_pose_from_vectors(b[:3], b[3:]) for b in board_vecs])
    if opts.floor_view is None:
        camera0_from_world = world_upright()
    else:
        camera0_from_world = world_from_floor(boards[views.index(opts.floor_view)])
    err = np.linalg.norm(reprojection_residuals(result.x, obs, n_cameras, n_views).reshape(-1, 2), axis=1)
    cameras, reports = [], []
    for c, name in enumerate(names):
        k = intr[c]
        K = np.array([[k[0], 0.0, k[2]], [0.0, k[1], k[3]], [0.0, 0.0, 1.0]])
        T = _pose_from_vectors(ext[c, :3], ext[c, 3:]) @ camera0_from_world
        cameras.append(Camera(name=name, width=int(sizes[c][0]), height=int(sizes[c][1]), K=K, dist=k[4:].copy(),
                              R=T[:3, :3], t=T[:3, 3]))
        mine = obs.camera == c
        view_rms = tuple(float(np.sqrt(np.mean(err[mine & (obs.view == views.index(v))] ** 2))) for v in used[c])
        reports.append(CameraReport(name, tuple(used[c]), view_rms, float(np.sqrt(np.mean(err[mine] ** 2))),
                                    intrinsics[c][3]))
    return Calibration(Rig(tuple(cameras), float(opts.fps)), tuple(reports), tuple(views), boards,
                       camera0_from_world, float(np.sqrt(np.mean(err**2))), int(result.iterations))

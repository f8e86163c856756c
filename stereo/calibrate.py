"""Calibrating a multi-camera rig from synchronised views of a planar board (:mod:`stereo.board`).

Model
-----
Camera c sees corner j (board frame ``X_j``, metres) of the board in view v at the pixel

    u_cvj = π(θ_c; R_c · (B_v X_j + b_v) + t_c)                                               (1)

where ``(B_v, b_v)`` is the board's pose in camera 0's frame (camera0_from_board), ``(R_c, t_c)`` camera c's
pose relative to camera 0 (camera_c_from_camera0; camera 0 is fixed at (I, 0), which fixes the gauge; the
known square size fixes the scale), and π the OpenCV pinhole + distortion model with intrinsics
θ_c = (fx, fy, cx, cy, k1, k2, p1, p2, k3) (:func:`project_points`, Eq. 2).

Steps (:func:`calibrate_rig` only calls them)
---------------------------------------------
1. Intrinsics per camera (:func:`calibrate_intrinsics`): ``cv2.calibrateCamera`` (Zhang's method, then
   Levenberg–Marquardt) over the views where that camera found at least ``min_corners`` non-collinear corners;
   it also gives camera_c_from_board for each of those views.
2. Relative poses (:func:`relative_pose`): each view that camera c shares with camera 0 gives one estimate
   ``T_cb(v) · T_0b(v)⁻¹``; they are averaged robustly (the medoid by rotation angle, then the chordal mean
   of the rotations and the mean of the translations within three median deviations of it).
3. Board poses in camera 0's frame: camera 0's own estimate, else ``T_c0⁻¹ · T_cb(v)`` from a camera that saw it.
4. Joint refinement of (1) over every observation (:func:`refine`): all intrinsics, relative poses and board
   poses by ``scipy.optimize.least_squares`` (trust-region reflective, Huber loss with a 1 px scale, the
   Jacobian by finite differences grouped by its sparsity pattern: a residual depends only on its camera's
   intrinsics and pose and its view's board pose).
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
from scipy.sparse import csr_matrix, diags
from scipy.sparse.linalg import spsolve

from stereo.board import BoardSpec, Detection, charuco_board
from stereo.errors import InputError
from stereo.rig import Camera, Rig

log = logging.getLogger(__name__)

N_INTRINSICS = 9  # fx fy cx cy k1 k2 p1 p2 k3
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


# ----------------------------------------------------------------------------------------------- geometry
def rotation_matrices(rvecs: np.ndarray) -> np.ndarray:
    """Rodrigues: (N, 3) rotation vectors (rad) → (N, 3, 3) matrices, R = I + a[r]ₓ + b[r]ₓ² with
    a = sin θ/θ, b = (1 − cos θ)/θ² (series below 1e-4 rad)."""
    r = np.asarray(rvecs, dtype=np.float64).reshape(-1, 3)
    theta2 = np.sum(r * r, axis=1)
    theta = np.sqrt(theta2)
    small = theta < 1e-4
    safe = np.where(small, 1.0, theta)
    a = np.where(small, 1 - theta2 / 6, np.sin(safe) / safe)
    b = np.where(small, 0.5 - theta2 / 24, (1 - np.cos(safe)) / safe**2)
    K = np.zeros((len(r), 3, 3))
    K[:, 0, 1], K[:, 0, 2], K[:, 1, 2] = -r[:, 2], r[:, 1], -r[:, 0]
    K[:, 1, 0], K[:, 2, 0], K[:, 2, 1] = r[:, 2], -r[:, 1], r[:, 0]
    return np.eye(3) + a[:, None, None] * K + b[:, None, None] * (K @ K)


def project_points(points_cam: np.ndarray, intrinsics: np.ndarray) -> np.ndarray:
    """The OpenCV camera model (Eq. 2): (M, 3) camera-frame points (m) and (M, 9) or (9,) intrinsics
    (fx fy cx cy k1 k2 p1 p2 k3) → (M, 2) pixels. With x = X/Z, y = Y/Z, r² = x² + y²:
    x' = x(1 + k1 r² + k2 r⁴ + k3 r⁶) + 2 p1 x y + p2 (r² + 2x²), y' likewise with p1 ↔ p2; u = fx x' + cx."""
    p = np.asarray(points_cam, dtype=np.float64)
    k = np.broadcast_to(np.asarray(intrinsics, dtype=np.float64), (len(p), N_INTRINSICS))
    x, y = p[:, 0] / p[:, 2], p[:, 1] / p[:, 2]
    r2 = x * x + y * y
    radial = 1 + r2 * (k[:, 4] + r2 * (k[:, 5] + r2 * k[:, 8]))
    xd = x * radial + 2 * k[:, 6] * x * y + k[:, 7] * (r2 + 2 * x * x)
    yd = y * radial + k[:, 6] * (r2 + 2 * y * y) + 2 * k[:, 7] * x * y
    return np.stack([k[:, 0] * xd + k[:, 2], k[:, 1] * yd + k[:, 3]], axis=1)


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


# ----------------------------------------------------------------------------------------------- step 4
@dataclass(frozen=True)
class Observations:
    """Every corner seen: ``camera`` (M,), ``view`` (M,) index into the refined board poses, ``points`` (M, 3)
    board-frame corner positions (m), ``pixels`` (M, 2) detected positions (px)."""

    camera: np.ndarray
    view: np.ndarray
    points: np.ndarray
    pixels: np.ndarray


def _unpack(x: np.ndarray, n_cameras: int, n_views: int):
    n_i = N_INTRINSICS * n_cameras
    intr = x[:n_i].reshape(n_cameras, N_INTRINSICS)
    ext = np.vstack([np.zeros((1, 6)), x[n_i:n_i + 6 * (n_cameras - 1)].reshape(n_cameras - 1, 6)])
    boards = x[n_i + 6 * (n_cameras - 1):].reshape(n_views, 6)
    return intr, ext, boards


def reprojection_residuals(x: np.ndarray, obs: Observations, n_cameras: int, n_views: int) -> np.ndarray:
    """Residuals (2M,) px of Eq. 1: predicted minus detected pixel, per observation (u, v) interleaved."""
    intr, ext, boards = _unpack(x, n_cameras, n_views)
    Rb = rotation_matrices(boards[:, :3])
    Rc = rotation_matrices(ext[:, :3])
    in_cam0 = np.einsum("mab,mb->ma", Rb[obs.view], obs.points) + boards[obs.view, 3:]
    in_cam = np.einsum("mab,mb->ma", Rc[obs.camera], in_cam0) + ext[obs.camera, 3:]
    return (project_points(in_cam, intr[obs.camera]) - obs.pixels).ravel()


def reprojection_jacobian(x: np.ndarray, obs: Observations, n_cameras: int, n_views: int) -> csr_matrix:
    """Sparse Jacobian (2M, n) of :func:`reprojection_residuals` by central differences.

    A residual depends only on its camera's 9 intrinsics, its camera's 6 pose parameters (none for camera 0)
    and its view's 6 board-pose parameters, so the k-th parameter of every camera (or of every view) is
    perturbed at once: 2·(9 + 6 + 6) evaluations give the whole Jacobian, whatever the number of views.
    Steps: 1e-6·max(1, |x|).
    """
    m = len(obs.camera)
    n_i, n_e = N_INTRINSICS * n_cameras, 6 * (n_cameras - 1)
    cams, views = np.arange(n_cameras), np.arange(n_views)
    groups = [N_INTRINSICS * cams + k for k in range(N_INTRINSICS)]
    owners = [obs.camera] * N_INTRINSICS
    groups += [n_i + 6 * (cams - 1) + k for k in range(6)]  # camera 0's entry (−6 + k) is masked below
    owners += [obs.camera] * 6
    groups += [n_i + n_e + 6 * views + k for k in range(6)]
    owners += [obs.view] * 6
    rows, cols, vals = [], [], []
    for g, (group, owner) in enumerate(zip(groups, owners, strict=True)):
        valid = (obs.camera > 0) if N_INTRINSICS <= g < N_INTRINSICS + 6 else np.ones(m, bool)
        live = group[1:] if N_INTRINSICS <= g < N_INTRINSICS + 6 else group
        h = 1e-6 * np.maximum(1.0, np.abs(x[live]))
        xp, xm = x.copy(), x.copy()
        xp[live] += h
        xm[live] -= h
        d = (reprojection_residuals(xp, obs, n_cameras, n_views)
             - reprojection_residuals(xm, obs, n_cameras, n_views)).reshape(m, 2)
        step = np.zeros(len(group))
        step[len(group) - len(live):] = h
        idx = np.flatnonzero(valid)
        col = group[owner[idx]]
        d = d[idx] / (2 * step[owner[idx]])[:, None]
        rows += [2 * idx, 2 * idx + 1]
        cols += [col, col]
        vals += [d[:, 0], d[:, 1]]
    n = n_i + n_e + 6 * n_views
    return csr_matrix((np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))), shape=(2 * m, n))


@dataclass(frozen=True)
class RefineResult:
    """The joint refinement's outcome: ``x`` (n,), ``cost`` ½Σρ(‖r‖²) (px²), ``iterations``, ``status``
    (1: converged, 0: iteration limit), ``message``."""

    x: np.ndarray
    cost: float
    iterations: int
    status: int
    message: str


def _robust(r: np.ndarray, scale_px: float) -> tuple[float, np.ndarray]:
    """Huber cost ½Σρ(‖r_i‖²) of per-corner residuals (2M,) and the IRLS weights (M,) (1 inside scale_px)."""
    norm = np.linalg.norm(r.reshape(-1, 2), axis=1)
    inside = norm <= scale_px
    rho = np.where(inside, norm**2, 2 * scale_px * norm - scale_px**2)
    return 0.5 * float(rho.sum()), np.where(inside, 1.0, scale_px / np.maximum(norm, 1e-12))


def refine(x0: np.ndarray, obs: Observations, n_cameras: int, n_views: int, *, max_iterations: int = 50,
           scale_px: float = 1.0, ftol: float = 1e-10) -> RefineResult:
    """Step 4: Levenberg–Marquardt on Eq. 1 from ``x0`` with a Huber loss (scale ``scale_px``) by iteratively
    reweighted least squares; each step solves (JᵀWJ + λ·diag JᵀWJ) δ = −JᵀWr with a sparse direct solver."""
    x = np.asarray(x0, dtype=np.float64).copy()
    r = reprojection_residuals(x, obs, n_cameras, n_views)
    cost, w = _robust(r, scale_px)
    lam = 1e-3
    for it in range(1, max_iterations + 1):
        J = reprojection_jacobian(x, obs, n_cameras, n_views)
        W = np.repeat(w, 2)
        A = (J.T @ J.multiply(W[:, None])).tocsc()
        g = J.T @ (W * r)
        diag = A.diagonal()
        while True:
            step = spsolve(A + diags(lam * np.maximum(diag, 1e-12)), -g)
            x_new = x + step
            r_new = reprojection_residuals(x_new, obs, n_cameras, n_views)
            cost_new, w_new = _robust(r_new, scale_px)
            if np.isfinite(cost_new) and cost_new <= cost:
                break
            lam *= 10
            if lam > 1e12:
                return RefineResult(x, cost, it, 1, "no further decrease")
        decrease = cost - cost_new
        x, r, cost, w = x_new, r_new, cost_new, w_new
        lam = max(lam / 10, 1e-12)
        if decrease <= ftol * max(cost, 1e-12):
            return RefineResult(x, cost, it, 1, "converged (relative decrease below ftol)")
    return RefineResult(x, cost, max_iterations, 0, "iteration limit reached")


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
    intr, ext, board_vecs = _unpack(result.x, n_cameras, n_views)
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

"""Bundle adjustment of a rig from board corners: Eq. 1 of :mod:`stereo.calibrate`, its Jacobian, and the solver.

Parameters ``x`` (n,): per camera the 9 intrinsics (fx fy cx cy k1 k2 p1 p2 k3), per camera after the first
its pose relative to camera 0 (rotation vector, translation m: camera_c_from_camera0), per view the board's
pose in camera 0's frame (rotation vector, translation m: camera0_from_board). Residuals (2M,) px: predicted
minus detected pixel of each observed corner, (u, v) interleaved. Shaped like ``scipy.optimize.least_squares``:
``reprojection_residuals(x) -> (m,)``, ``reprojection_jacobian(x) -> (m, n)`` (sparse), ``refine(...) ->
RefineResult(x, cost, iterations, status, message)``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.sparse import csr_matrix, diags
from scipy.sparse.linalg import spsolve

N_INTRINSICS = 9  # fx fy cx cy k1 k2 p1 p2 k3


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


@dataclass(frozen=True)
class Observations:
    """Every corner seen: ``camera`` (M,), ``view`` (M,) index into the refined board poses, ``points`` (M, 3)
    board-frame corner positions (m), ``pixels`` (M, 2) detected positions (px)."""

    camera: np.ndarray
    view: np.ndarray
    points: np.ndarray
    pixels: np.ndarray


def unpack_parameters(x: np.ndarray, n_cameras: int, n_views: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """x (n,) → intrinsics (C, 9), camera poses (C, 6) (camera 0's row zero), board poses (V, 6)."""
    n_i = N_INTRINSICS * n_cameras
    intr = x[:n_i].reshape(n_cameras, N_INTRINSICS)
    ext = np.vstack([np.zeros((1, 6)), x[n_i:n_i + 6 * (n_cameras - 1)].reshape(n_cameras - 1, 6)])
    boards = x[n_i + 6 * (n_cameras - 1):].reshape(n_views, 6)
    return intr, ext, boards


def reprojection_residuals(x: np.ndarray, obs: Observations, n_cameras: int, n_views: int) -> np.ndarray:
    """Residuals (2M,) px of Eq. 1: predicted minus detected pixel, per observation (u, v) interleaved."""
    intr, ext, boards = unpack_parameters(x, n_cameras, n_views)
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

"""stereo.bundle: the rotation and camera models against OpenCV, the grouped sparse Jacobian against dense
finite differences, and the solver on a problem with a known optimum."""

from __future__ import annotations

import cv2
import numpy as np
from board_scenes import SPEC, board_rig, detections, random_poses
from scipy.optimize._numdiff import approx_derivative

from stereo import bundle as B
from stereo import calibrate as C


def test_rotation_matrices_match_rodrigues():
    rng = np.random.default_rng(0)
    rvecs = np.concatenate([rng.normal(size=(20, 3)), 1e-6 * rng.normal(size=(5, 3)), np.zeros((1, 3))])
    expected = np.array([cv2.Rodrigues(r)[0] for r in rvecs])
    np.testing.assert_allclose(B.rotation_matrices(rvecs), expected, atol=1e-12)


def test_project_points_matches_opencv():
    rng = np.random.default_rng(1)
    pts = np.column_stack([rng.uniform(-1.5, 1.5, 200), rng.uniform(-1, 1, 200), rng.uniform(1, 5, 200)])
    K = np.array([[550.0, 0, 320], [0, 552, 240], [0, 0, 1]])
    dist = np.array([-0.08, 0.02, 0.0004, -0.0003, 0.01])
    expected, _ = cv2.projectPoints(pts, np.zeros(3), np.zeros(3), K, dist)
    intr = np.array([550.0, 552, 320, 240, *dist])
    np.testing.assert_allclose(B.project_points(pts, intr), expected.reshape(-1, 2), atol=1e-9)


def test_sparse_jacobian_matches_dense_finite_differences():
    rng = np.random.default_rng(5)
    rig = board_rig()
    dets = detections(rig, random_poses(rig, rng, 5), rng)
    views = list(range(5))
    used = [views] * 3
    obs = C._observations([d[:5] for d in dets], used, views, SPEC)
    x = np.concatenate([[550, 551, 320, 240, -0.08, 0.02, 0, 0, 0]] * 3 + [rng.normal(scale=0.05, size=6)] * 2
                       + [np.r_[rng.normal(scale=0.3, size=3), 0, 0, 3]] * 5)
    J = B.reprojection_jacobian(x, obs, 3, 5).toarray()
    expected = approx_derivative(B.reprojection_residuals, x, method="3-point", args=(obs, 3, 5))
    np.testing.assert_allclose(J, expected, rtol=1e-5, atol=1e-5 * np.abs(expected).max())
    assert np.all(J[:, 9 * 3:9 * 3 + 12][np.repeat(obs.camera == 0, 2)] == 0)  # camera 0 has no pose


def test_refine_reaches_the_exact_solution_from_a_perturbed_start():
    """Noise-free corners: the solver must return the true parameters (cost → 0) from a perturbed start."""
    rng = np.random.default_rng(6)
    rig = board_rig()
    poses = random_poses(rig, rng, 6)
    dets = detections(rig, poses, rng, noise_px=0.0)
    views = list(range(6))
    obs = C._observations(dets, [views] * 3, views, SPEC)
    T0 = np.eye(4)
    T0[:3, :3], T0[:3, 3] = rig.cameras[0].R, rig.cameras[0].t
    truth = []
    for cam in rig.cameras:
        truth += [cam.K[0, 0], cam.K[1, 1], cam.K[0, 2], cam.K[1, 2], *cam.dist]
    for cam in rig.cameras[1:]:
        T = np.eye(4)
        T[:3, :3], T[:3, 3] = cam.R, cam.t
        truth += list(C._vectors_from_pose(T @ np.linalg.inv(T0)))
    for P in poses:
        truth += list(C._vectors_from_pose(T0 @ P))
    truth = np.array(truth)
    assert np.max(np.abs(B.reprojection_residuals(truth, obs, 3, 6))) < 1e-9
    start = truth + rng.normal(scale=1e-3, size=truth.size) * np.maximum(1.0, np.abs(truth)) * 0.5
    result = B.refine(start, obs, 3, 6)
    assert result.status == 1 and result.cost < 1e-12
    np.testing.assert_allclose(result.x[:27], truth[:27], rtol=1e-6, atol=1e-6)

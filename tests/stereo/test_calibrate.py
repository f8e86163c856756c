"""stereo.calibrate against analytic truth: exact projections of a known rig plus seeded Gaussian noise.

The rendered-image tests (detection + calibration of `strider synth --board` sequences) are in
tests/app/test_cmd_calibrate.py; these stay fast and need no images.
"""

from __future__ import annotations

import cv2
import numpy as np
import pytest
from scipy.optimize._numdiff import approx_derivative

from stereo import calibrate as C
from stereo.board import Detection, empty_detection, parse_board
from stereo.errors import InputError
from stereo.rig import Camera, Rig, look_at

SPEC = parse_board("charuco:7x5:0.16:0.12")
SIZE = (640, 480)


def _rig() -> Rig:
    """An L-shaped trinocular rig, camera 0 at 1.3 m looking slightly down along +Y, each camera different."""
    centre = np.array([0.0, 0.0, 1.3])
    R0, _ = look_at(centre, np.array([0.0, 3.5, 0.9]))
    cams = []
    for i, (offset, f, pp, dist, rot) in enumerate([
        (np.zeros(3), 554.0, (321.6, 238.1), (-0.08, 0.02, 0.0004, -0.0003, 0.0), (0, 0, 0)),
        (0.1 * R0[0], 556.5, (317.8, 240.4), (-0.076, 0.018, -0.0002, 0.0003, 0.0), (0.0015, -0.002, 0.001)),
        (-0.1 * R0[1], 552.6, (320.3, 241.8), (-0.083, 0.022, 0.0003, 0.0002, 0.001), (-0.0012, 0.001, -0.0015)),
    ]):
        R = cv2.Rodrigues(np.array(rot, float))[0] @ R0
        K = np.array([[f, 0, pp[0]], [0, f * 1.0005, pp[1]], [0, 0, 1]])
        cams.append(Camera(f"cam{i}", *SIZE, K, np.array(dist), R, -R @ (centre + offset)))
    return Rig(tuple(cams), 14.0)


def _floor_pose() -> np.ndarray:
    """world_from_board of the board lying face up on the floor 2.7 m ahead (x = world X, y = −world Y)."""
    T = np.eye(4)
    T[:3, :3] = np.diag([1.0, -1.0, -1.0])
    T[:3, 3] = [-0.56, 2.7 + 0.4, 0.0]
    return T


def _random_poses(rig: Rig, rng: np.random.Generator, n: int) -> list[np.ndarray]:
    """world_from_board poses 2–5 m from camera 0, tilted up to 50°, at least half their corners in view."""
    cam0 = rig.cameras[0]
    poses = []
    while len(poses) < n:
        centre_cam = np.array([rng.uniform(-0.6, 0.6), rng.uniform(-0.45, 0.45), 1.0]) * rng.uniform(2, 5)
        z = centre_cam / np.linalg.norm(centre_cam)
        x = np.array([1.0, 0, 0]) - z * z[0]
        x /= np.linalg.norm(x)
        axes = np.stack([x, np.cross(z, x), z], axis=1)
        phi = rng.uniform(0, 2 * np.pi)
        tilt = cv2.Rodrigues((np.cos(phi) * axes[:, 0] + np.sin(phi) * axes[:, 1]) * np.radians(rng.uniform(0, 50)))[0]
        roll = cv2.Rodrigues(z * rng.uniform(-0.5, 0.5))[0]
        R = cam0.R.T @ tilt @ roll @ axes
        T = np.eye(4)
        T[:3, :3] = R
        T[:3, 3] = cam0.R.T @ (centre_cam - cam0.t) - R @ np.array([0.56, 0.4, 0.0])
        if min(_inside(cam, SPEC.corner_points() @ R.T + T[:3, 3]).mean() for cam in rig.cameras) >= 0.5:
            poses.append(T)
    return poses


def _inside(cam: Camera, points_world: np.ndarray) -> np.ndarray:
    px = cam.project(points_world)
    ahead = cam.world_to_camera(points_world)[:, 2] > 0.1
    return ahead & (px[:, 0] > 3) & (px[:, 0] < cam.width - 4) & (px[:, 1] > 3) & (px[:, 1] < cam.height - 4)


def _detections(rig: Rig, poses: list[np.ndarray], rng: np.random.Generator, noise_px: float = 0.1):
    """Per camera per pose: the corners in view, projected exactly, plus N(0, noise_px²) per coordinate."""
    out = []
    P = SPEC.corner_points()
    for cam in rig.cameras:
        dets = []
        for T in poses:
            X = P @ T[:3, :3].T + T[:3, 3]
            ok = _inside(cam, X)
            px = cam.project(X[ok]) + rng.normal(scale=noise_px, size=(int(ok.sum()), 2))
            dets.append(Detection(np.flatnonzero(ok), px, markers=17))
        out.append(dets)
    return out


def _relative(cam: Camera, ref: Camera) -> np.ndarray:
    return cam.R @ ref.R.T


def _angle_deg(Ra: np.ndarray, Rb: np.ndarray) -> float:
    return float(np.degrees(np.arccos(np.clip((np.trace(Ra @ Rb.T) - 1) / 2, -1, 1))))


@pytest.fixture(scope="module")
def scene():
    rng = np.random.default_rng(4)
    rig = _rig()
    poses = [_floor_pose()] + _random_poses(rig, rng, 24)
    return rig, poses, _detections(rig, poses, rng)


# ----------------------------------------------------------------------------------------------- geometry
def test_rotation_matrices_match_rodrigues():
    rng = np.random.default_rng(0)
    rvecs = np.concatenate([rng.normal(size=(20, 3)), 1e-6 * rng.normal(size=(5, 3)), np.zeros((1, 3))])
    expected = np.array([cv2.Rodrigues(r)[0] for r in rvecs])
    np.testing.assert_allclose(C.rotation_matrices(rvecs), expected, atol=1e-12)


def test_project_points_matches_opencv():
    rng = np.random.default_rng(1)
    pts = np.column_stack([rng.uniform(-1.5, 1.5, 200), rng.uniform(-1, 1, 200), rng.uniform(1, 5, 200)])
    K = np.array([[550.0, 0, 320], [0, 552, 240], [0, 0, 1]])
    dist = np.array([-0.08, 0.02, 0.0004, -0.0003, 0.01])
    expected, _ = cv2.projectPoints(pts, np.zeros(3), np.zeros(3), K, dist)
    intr = np.array([550.0, 552, 320, 240, *dist])
    np.testing.assert_allclose(C.project_points(pts, intr), expected.reshape(-1, 2), atol=1e-9)


def test_sparse_jacobian_matches_dense_finite_differences(scene):
    rig, poses, dets = scene
    views = list(range(5))
    used = [views] * 3
    obs = C._observations([d[:5] for d in dets], used, views, SPEC)
    rng = np.random.default_rng(2)
    x = np.concatenate([[550, 551, 320, 240, -0.08, 0.02, 0, 0, 0]] * 3 + [rng.normal(scale=0.05, size=6)] * 2
                       + [np.r_[rng.normal(scale=0.3, size=3), 0, 0, 3]] * 5)
    J = C.reprojection_jacobian(x, obs, 3, 5).toarray()
    expected = approx_derivative(C.reprojection_residuals, x, method="3-point", args=(obs, 3, 5))
    np.testing.assert_allclose(J, expected, rtol=1e-5, atol=1e-5 * np.abs(expected).max())
    assert np.all(J[:, 9 * 3:9 * 3 + 12][np.repeat(obs.camera == 0, 2)] == 0)  # camera 0 has no pose


def test_relative_pose_ignores_an_outlier():
    rng = np.random.default_rng(3)
    R_true = cv2.Rodrigues(np.array([0.01, -0.02, 0.005]))[0]
    t_true = np.array([-0.1, 0.0, 0.002])
    T_c0 = np.eye(4)
    T_c0[:3, :3], T_c0[:3, 3] = R_true, t_true
    boards0, boards_c = [], []
    for k in range(9):
        T = np.eye(4)
        T[:3, :3] = cv2.Rodrigues(rng.normal(scale=0.5, size=3))[0]
        T[:3, 3] = [rng.uniform(-1, 1), rng.uniform(-1, 1), rng.uniform(2, 5)]
        noisy = T_c0.copy() if k else T_c0 @ np.array([[1, 0, 0, 0.3], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1.0]])
        noisy[:3, :3] = cv2.Rodrigues(rng.normal(scale=2e-4, size=3))[0] @ noisy[:3, :3]
        boards0.append(T)
        boards_c.append(noisy @ T)
    est = C.relative_pose(boards_c, boards0)
    assert _angle_deg(est[:3, :3], R_true) < 0.03
    assert np.linalg.norm(est[:3, 3] - t_true) < 1e-3


# ----------------------------------------------------------------------------------------------- calibration
def test_recovers_the_rig_from_noisy_corners(scene):
    rig, poses, dets = scene
    cal = C.calibrate_rig(dets, SPEC, [SIZE] * 3, rig.names, C.CalibrationOptions(floor_view=0))
    for rep in cal.reports:
        assert 0.10 < rep.rms_px < 0.2  # √2 · 0.1 px of noise per coordinate
        assert len(rep.views) == 25 and len(rep.worst_views()) == 3
    for est, true in zip(cal.rig.cameras, rig.cameras, strict=True):
        assert np.max(np.abs(np.diag(est.K)[:2] / np.diag(true.K)[:2] - 1)) < 0.002
        assert np.max(np.abs(est.K[:2, 2] - true.K[:2, 2])) < 1.5
    for c in (1, 2):
        assert _angle_deg(_relative(cal.rig.cameras[c], cal.rig.cameras[0]),
                          _relative(rig.cameras[c], rig.cameras[0])) < 0.05
        true_base = np.linalg.norm(rig.cameras[c].center_world - rig.cameras[0].center_world)
        assert abs(cal.baselines_m[c] - true_base) < 5e-4
    # --floor 0: the world is the floor board's, which _floor_pose placed at a known spot
    board_from_world = C.BOARD_FROM_WORLD
    true_world_from_calib = _floor_pose() @ board_from_world
    for est, true in zip(cal.rig.cameras, rig.cameras, strict=True):
        R = est.R @ true_world_from_calib[:3, :3].T
        assert _angle_deg(R, true.R) < 0.15
        centre = true_world_from_calib[:3, :3] @ est.center_world + true_world_from_calib[:3, 3]
        assert np.linalg.norm(centre - true.center_world) < 0.01


def test_upright_world_frame_without_floor(scene):
    rig, poses, dets = scene
    cal = C.calibrate_rig(dets, SPEC, [SIZE] * 3, rig.names, C.CalibrationOptions(fps=30.0))
    cam0 = cal.rig.cameras[0]
    np.testing.assert_allclose(cam0.R, [[1, 0, 0], [0, 0, -1], [0, 1, 0]], atol=1e-12)
    np.testing.assert_allclose(cam0.t, 0, atol=1e-12)
    assert cal.rig.fps == 30.0
    np.testing.assert_allclose(cam0.R.T @ [0, 1, 0], [0, 0, -1], atol=1e-12)  # camera y points down Z


def test_views_missed_by_some_cameras_still_calibrate(scene):
    rig, poses, dets = scene
    dets = [list(d) for d in dets]
    for v in (3, 4, 5):
        dets[1][v] = empty_detection(0)  # camera 1 misses the board
    dets[0][6] = empty_detection(0)  # camera 0 misses it: its pose comes from another camera
    cal = C.calibrate_rig(dets, SPEC, [SIZE] * 3, rig.names)
    assert 6 in cal.board_views and 6 not in cal.reports[0].views
    assert len(cal.reports[1].views) == 22
    assert _angle_deg(_relative(cal.rig.cameras[1], cal.rig.cameras[0]),
                      _relative(rig.cameras[1], rig.cameras[0])) < 0.06


# ----------------------------------------------------------------------------------------------- errors
def test_too_few_views_names_the_camera_and_count(scene):
    rig, poses, dets = scene
    dets = [list(d) for d in dets]
    dets[2] = [d if i < 3 else empty_detection(17) for i, d in enumerate(dets[2])]
    with pytest.raises(InputError, match=r"camera cam2: the board was found in 3 of 25 images \(need at least 5\)"):
        C.calibrate_rig(dets, SPEC, [SIZE] * 3, rig.names)


def test_no_markers_says_check_the_dictionary(scene):
    rig, poses, dets = scene
    blind = [empty_detection(0)] * 25
    with pytest.raises(InputError, match="no DICT_4X4_50 markers in any image: is the dictionary"):
        C.calibrate_rig([dets[0], blind, dets[2]], SPEC, [SIZE] * 3, rig.names)


def test_markers_without_corners_says_check_the_size(scene):
    rig, poses, dets = scene
    with pytest.raises(InputError, match="markers in 25 images but no board corners: do the size"):
        C.calibrate_rig([[empty_detection(9)] * 25] + dets[1:], SPEC, [SIZE] * 3, rig.names)


def test_too_few_shared_views(scene):
    rig, poses, dets = scene
    dets = [list(d) for d in dets]
    for v in range(25):  # cameras 0 and 1 never see the board at the same time
        dets[1 if v % 2 else 0][v] = empty_detection(0)
    with pytest.raises(InputError, match="camera cam1: sees the board in only 0 images together with camera cam0"):
        C.calibrate_rig(dets, SPEC, [SIZE] * 3, rig.names)


def test_floor_view_out_of_range_or_unseen(scene):
    rig, poses, dets = scene
    with pytest.raises(InputError, match=r"--floor: image index 25 out of range 0\.\.24"):
        C.calibrate_rig(dets, SPEC, [SIZE] * 3, rig.names, C.CalibrationOptions(floor_view=25))
    dets = [list(d) for d in dets]
    for d in dets:
        d[7] = empty_detection(0)
    with pytest.raises(InputError, match="--floor: no camera found the board in image 7"):
        C.calibrate_rig(dets, SPEC, [SIZE] * 3, rig.names, C.CalibrationOptions(floor_view=7))


def test_cameras_with_different_image_counts(scene):
    rig, poses, dets = scene
    with pytest.raises(InputError, match="different numbers of images"):
        C.calibrate_rig([dets[0], dets[1][:-1], dets[2]], SPEC, [SIZE] * 3, rig.names)

"""stereo.calibrate against analytic truth: exact projections of a known rig plus seeded Gaussian noise.

The rendered-image tests (detection + calibration of `strider synth --board` sequences) are in
tests/app/test_cmd_calibrate.py; these stay fast and need no images.
"""

from __future__ import annotations

import cv2
import numpy as np
import pytest
from board_scenes import SIZE, SPEC, board_rig, detections, floor_pose, random_poses

from stereo import calibrate as C
from stereo.board import BoardSpec, empty_detection
from stereo.errors import InputError
from stereo.rig import Camera


def _relative(cam: Camera, ref: Camera) -> np.ndarray:
    return cam.R @ ref.R.T


def _angle_deg(Ra: np.ndarray, Rb: np.ndarray) -> float:
    return float(np.degrees(np.arccos(np.clip((np.trace(Ra @ Rb.T) - 1) / 2, -1, 1))))


@pytest.fixture(scope="module")
def scene():
    rng = np.random.default_rng(4)
    rig = board_rig()
    poses = [floor_pose()] + random_poses(rig, rng, 24)
    return rig, poses, detections(rig, poses, rng)


# ----------------------------------------------------------------------------------------------- steps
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
    # --floor 0: the world is the floor board's, which floor_pose placed at a known spot
    board_from_world = C.BOARD_FROM_WORLD
    true_world_from_calib = floor_pose() @ board_from_world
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


def test_chessboard_views_calibrate_too(scene):
    """A chessboard is found only whole: keep the views every corner of which is in view."""
    rig, poses, dets = scene
    spec = BoardSpec("chessboard", SPEC.cols, SPEC.rows, SPEC.square_m)  # same corners as SPEC
    whole = [d if d.count == spec.n_corners else empty_detection() for cam in dets for d in cam]
    whole = [whole[i * 25:(i + 1) * 25] for i in range(3)]
    cal = C.calibrate_rig(whole, spec, [SIZE] * 3, rig.names)
    assert min(len(r.views) for r in cal.reports) >= 5
    assert _angle_deg(_relative(cal.rig.cameras[1], cal.rig.cameras[0]),
                      _relative(rig.cameras[1], rig.cameras[0])) < 0.1

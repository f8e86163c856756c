"""Board scenes for the calibration tests: a known trinocular rig, board poses, and exact corner projections
plus seeded Gaussian noise (no images)."""

from __future__ import annotations

import cv2
import numpy as np

from stereo.board import Detection, parse_board
from stereo.rig import Camera, Rig, look_at

SPEC = parse_board("charuco:7x5:0.16:0.12")
SIZE = (640, 480)


def board_rig() -> Rig:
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


def floor_pose() -> np.ndarray:
    """world_from_board of the board lying face up on the floor 2.7 m ahead (x = world X, y = −world Y)."""
    T = np.eye(4)
    T[:3, :3] = np.diag([1.0, -1.0, -1.0])
    T[:3, 3] = [-0.56, 2.7 + 0.4, 0.0]
    return T


def random_poses(rig: Rig, rng: np.random.Generator, n: int) -> list[np.ndarray]:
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
        if min(inside(cam, SPEC.corner_points() @ R.T + T[:3, 3]).mean() for cam in rig.cameras) >= 0.5:
            poses.append(T)
    return poses


def inside(cam: Camera, points_world: np.ndarray) -> np.ndarray:
    px = cam.project(points_world)
    ahead = cam.world_to_camera(points_world)[:, 2] > 0.1
    return ahead & (px[:, 0] > 3) & (px[:, 0] < cam.width - 4) & (px[:, 1] > 3) & (px[:, 1] < cam.height - 4)


def detections(rig: Rig, poses: list[np.ndarray], rng: np.random.Generator, noise_px: float = 0.1):
    """Per camera per pose: the corners in view, projected exactly, plus N(0, noise_px²) per coordinate."""
    out = []
    P = SPEC.corner_points()
    for cam in rig.cameras:
        dets = []
        for T in poses:
            X = P @ T[:3, :3].T + T[:3, 3]
            ok = inside(cam, X)
            px = cam.project(X[ok]) + rng.normal(scale=noise_px, size=(int(ok.sum()), 2))
            dets.append(Detection(np.flatnonzero(ok), px, markers=17))
        out.append(dets)
    return out

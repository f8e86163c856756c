"""Small analytic test scenes for the stereo stage: an L-shaped trinocular rig and ray-cast textured meshes.

Images are rendered by casting one ray per pixel (through the camera's lens distortion, inverted with
cv2.undistortPoints) into an Open3D RaycastingScene; the grey/colour value is a smooth aperiodic texture
defined on 3-D space (a sum of random sinusoids), so it sticks to the surfaces and stereo can match it.
Depth is exact, so reconstructed points can be compared with the true surfaces.
"""

from __future__ import annotations

import cv2
import numpy as np
import open3d as o3d

from stereo.rig import Camera, Rig, look_at


def trinocular_rig(*, f: float = 500.0, size: tuple[int, int] = (640, 480), baseline: float = 0.1,
                   centre=(0.0, -3.0, 1.2), target=(0.0, 0.0, 1.0), dist=(0.0, 0.0, 0.0, 0.0, 0.0),
                   fps: float = 14.0, names=("cam0", "cam1", "cam2"), jitter: float = 0.0, seed: int = 0) -> Rig:
    """cam0 at ``centre`` looking at ``target``; cam1 ``baseline`` to its right; cam2 ``baseline`` above it.

    jitter > 0 gives each camera its own small rotation (``jitter`` rad), focal (×(1 ± jitter)) and
    principal point (± 100·jitter px), like a real, imperfectly aligned rig.
    """
    rng = np.random.default_rng(seed)
    w, h = size
    K = np.array([[f, 0.0, (w - 1) / 2 + 3.0], [0.0, f * 1.001, (h - 1) / 2 - 2.0], [0.0, 0.0, 1.0]])
    R0, _ = look_at(np.asarray(centre, float), np.asarray(target, float))
    c0 = np.asarray(centre, float)
    centres = [c0, c0 + baseline * R0[0], c0 - baseline * R0[1]]  # right = +x_cam, up = −y_cam
    cams = []
    for name, c in zip(names, centres, strict=True):
        Kc, Rc = K.copy(), R0.copy()
        if jitter > 0:
            Rc = cv2.Rodrigues(rng.normal(scale=jitter, size=3))[0] @ R0
            Kc[0, 0] *= 1 + rng.uniform(-jitter, jitter)
            Kc[1, 1] *= 1 + rng.uniform(-jitter, jitter)
            Kc[:2, 2] += rng.uniform(-100 * jitter, 100 * jitter, size=2)
        cams.append(Camera(name=name, width=w, height=h, K=Kc, dist=np.asarray(dist, float), R=Rc, t=-Rc @ c))
    return Rig(tuple(cams), fps)


def texture(points: np.ndarray, seed: int = 0) -> np.ndarray:
    """(N, 3) world points → (N, 3) uint8 BGR: random sinusoids, wavelengths 3–25 cm, an aperiodic pattern."""
    rng = np.random.default_rng(seed)
    k = 24
    dirs = rng.normal(size=(k, 3))
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    wavelengths = np.exp(rng.uniform(np.log(0.03), np.log(0.25), size=k))
    omega = dirs * (2 * np.pi / wavelengths)[:, None]
    phase = rng.uniform(0, 2 * np.pi, size=(3, k))
    a = (points @ omega.T).astype(np.float32)  # sin(a + φ) = sin a cos φ + cos a sin φ
    v = (np.sin(a) @ np.cos(phase).T.astype(np.float32) + np.cos(a) @ np.sin(phase).T.astype(np.float32))
    v /= np.sqrt(k / 2)  # ~unit variance per channel
    return np.clip(128 + 45 * v, 0, 255).astype(np.uint8)


def render(rig: Rig, meshes: list[o3d.geometry.TriangleMesh], *, seed: int = 0, texture_seed: int = 0,
           noise_std: float = 0.0, background_value: int | None = None) -> tuple[dict, dict]:
    """Render every camera: (images camera → (H, W, 3) uint8 BGR, ranges camera → (H, W) metres, inf = none).

    seed: the sensor noise (``noise_std`` grey levels); texture_seed: the surface pattern.
    """
    scene = o3d.t.geometry.RaycastingScene()
    for m in meshes:
        scene.add_triangles(o3d.t.geometry.TriangleMesh.from_legacy(m))
    rng = np.random.default_rng(seed + 1)
    images, ranges = {}, {}
    for cam in rig.cameras:
        u, v = np.meshgrid(np.arange(cam.width, dtype=np.float64), np.arange(cam.height, dtype=np.float64))
        px = np.stack([u.ravel(), v.ravel()], axis=1).reshape(-1, 1, 2)
        norm = cv2.undistortPoints(px, cam.K, cam.dist, R=None, P=None, criteria=
                                       (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 40, 1e-10)).reshape(-1, 2)
        d_cam = np.concatenate([norm, np.ones((len(norm), 1))], axis=1)
        d_cam /= np.linalg.norm(d_cam, axis=1, keepdims=True)
        d_world = d_cam @ cam.R  # Rᵀ · d
        origin = np.broadcast_to(cam.center_world, d_world.shape)
        rays = o3d.core.Tensor(np.concatenate([origin, d_world], axis=1).astype(np.float32))
        hit = scene.cast_rays(rays)
        t = hit["t_hit"].numpy().astype(np.float64)
        ok = np.isfinite(t)
        pts = origin + d_world * np.where(ok, t, 0)[:, None]
        img = texture(pts, texture_seed)
        if background_value is not None:
            img[~ok] = background_value
        img = img.astype(np.float64)
        if noise_std > 0:
            img += rng.normal(scale=noise_std, size=img.shape)
        images[cam.name] = np.clip(img, 0, 255).round().astype(np.uint8).reshape(cam.height, cam.width, 3)
        ranges[cam.name] = np.where(ok, t, np.inf).reshape(cam.height, cam.width)
    return images, ranges


def plane(centre, normal, size: float = 4.0) -> o3d.geometry.TriangleMesh:
    """A square of side ``size`` metres centred at ``centre`` with the given normal."""
    n = np.asarray(normal, float) / np.linalg.norm(normal)
    a = np.cross(n, [0.0, 0.0, 1.0] if abs(n[2]) < 0.9 else [1.0, 0.0, 0.0])
    a /= np.linalg.norm(a)
    b = np.cross(n, a)
    c = np.asarray(centre, float)
    s = size / 2
    verts = np.array([c - s * a - s * b, c + s * a - s * b, c + s * a + s * b, c - s * a + s * b])
    mesh = o3d.geometry.TriangleMesh(o3d.utility.Vector3dVector(verts),
                                     o3d.utility.Vector3iVector(np.array([[0, 1, 2], [0, 2, 3]])))
    return mesh


def box(centre, extent, yaw: float = 0.0) -> o3d.geometry.TriangleMesh:
    """An axis-aligned box (extent metres) rotated by ``yaw`` about world z, centred at ``centre``."""
    mesh = o3d.geometry.TriangleMesh.create_box(*extent)
    mesh.translate(-np.asarray(extent, float) / 2)
    c, s = np.cos(yaw), np.sin(yaw)
    mesh.rotate(np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]]), center=(0, 0, 0))
    mesh.translate(np.asarray(centre, float))
    return mesh

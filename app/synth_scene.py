"""The synthetic scene and its renderer: a Digiclops-like rig, a textured room, a textured body, a sensor.

Rig (:func:`digiclops_rig`)
---------------------------
An L-shaped trinocular rig like the paper's Digiclops (§4.1): three parallel cameras, ``cam1`` beside
``cam0`` (+x of the image, horizontal baseline) and ``cam2`` above it (−y of the image, vertical
baseline), 10 cm apart by default, 640×480 px, 60° horizontal field of view (fx ≈ 554 px), mild barrel
distortion, camera 0 at 1.3 m looking at a point 0.9 m above the floor ``look_distance_m`` ahead (so it is
tilted slightly down). Each camera has its own small focal, principal-point, distortion and orientation
differences, as a calibrated real rig would; they are fixed numbers, not random.

Room (:class:`Room`)
--------------------
The floor z = 0 and a back wall, a vertical plane facing camera 0, ``wall_gap_m`` (2 m) behind the
walk's farthest point; both are infinite planes with procedural textures (:mod:`app.synth_texture`).

Rendering
---------
Each pixel's ray goes through the *undistorted* direction of that distorted pixel (``cv2.undistortPoints``
of the pixel grid), so the images are exactly consistent with K and dist. Rays are stored in the world
frame with unit camera-z component, so a ray's hit parameter t is the pixel's depth (camera z, metres).
The room is intersected analytically once per camera; the body is ray-cast per frame with Open3D's
``RaycastingScene`` over the pixels its projected bounding box covers, and wins where it is nearer than
the room. Shading: Lambert from a point light above and behind the rig (or where ``--light`` puts it), plus
ambient, with a mild cos⁴ vignette. With ``shadows`` (:func:`shadow_mask`) the body casts its shadow on the
room: a room pixel whose point does not see the light keeps the ambient term alone — what a real scene, or a
renderer that traces shadows, shows a background subtraction. Sensor (:func:`expose`): optical blur, low
exposure, Gaussian shot + read noise, 8 bits.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np
import open3d as o3d

from app.synth_texture import body_albedo, floor_albedo, wall_albedo
from stereo.rig import Camera, Rig, look_at

CAMERA_NAMES = ("cam0", "cam1", "cam2")
AMBIENT = 0.35
DIFFUSE = 0.75


def digiclops_rig(*, fps: float = 14.0, width: int = 640, height: int = 480, hfov_deg: float = 60.0,
                  baseline_m: float = 0.10, camera_height_m: float = 1.3, look_distance_m: float = 3.5,
                  look_height_m: float = 0.9) -> Rig:
    """A trinocular L-shaped rig (module docstring). Camera 0 sits at (0, 0, camera_height_m), looking along
    +Y at the point (0, look_distance_m, look_height_m). Sizes in pixels, lengths in metres."""
    f = 0.5 * width / math.tan(math.radians(hfov_deg) / 2)
    s = width / 640.0
    center0 = np.array([0.0, 0.0, camera_height_m])
    R0, _ = look_at(center0, np.array([0.0, look_distance_m, look_height_m]))
    # (focal scale, principal point offset px at 640 wide, k1, k2, p1, p2, small rotation (rad) about x y z)
    quirks = (
        (1.000, (2.1, -1.4), -0.080, 0.020, 0.0004, -0.0003, (0.0, 0.0, 0.0)),
        (1.004, (-1.7, 0.9), -0.076, 0.018, -0.0002, 0.0003, (0.0015, -0.0020, 0.0010)),
        (0.997, (0.8, 2.3), -0.083, 0.022, 0.0003, 0.0002, (-0.0012, 0.0010, -0.0015)),
    )
    offsets = (np.zeros(3), baseline_m * R0[0], -baseline_m * R0[1])
    cameras = []
    for name, quirk, offset in zip(CAMERA_NAMES, quirks, offsets, strict=True):
        fscale, (dx, dy), k1, k2, p1, p2, rot = quirk
        K = np.array([[f * fscale, 0.0, (width - 1) / 2 + dx * s],
                      [0.0, f * fscale, (height - 1) / 2 + dy * s],
                      [0.0, 0.0, 1.0]])
        tweak, _ = cv2.Rodrigues(np.array(rot, dtype=float))
        R = tweak @ R0
        centre = center0 + offset
        cameras.append(Camera(name=name, width=width, height=height, K=K,
                              dist=np.array([k1, k2, p1, p2, 0.0]), R=R, t=-R @ centre))
    return Rig(tuple(cameras), float(fps))


def camera_rays(camera: Camera) -> np.ndarray:
    """World-frame ray directions (H, W, 3) float32 through every pixel centre, with unit camera-z.

    The undistorted normalised coordinates of each (distorted) pixel come from ``cv2.undistortPoints``;
    direction = Rᵀ (x_n, y_n, 1), so the ray parameter t of a hit equals its depth (camera z, metres).
    """
    u, v = np.meshgrid(np.arange(camera.width, dtype=np.float64), np.arange(camera.height, dtype=np.float64))
    pix = np.stack([u.ravel(), v.ravel()], axis=1).reshape(-1, 1, 2)
    criteria = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 50, 1e-10)
    norm = cv2.undistortPoints(pix, camera.K, camera.dist, None, None, None, criteria).reshape(-1, 2)
    dirs_cam = np.concatenate([norm, np.ones((norm.shape[0], 1))], axis=1)
    return (dirs_cam @ camera.R).reshape(camera.height, camera.width, 3).astype(np.float32)


@dataclass(frozen=True)
class Room:
    """Floor z = 0 and a vertical back wall through ``wall_point_m`` (3,) with unit normal ``wall_normal``
    (3,, horizontal, pointing towards the cameras); ``light_m`` (3,) the point light; ``seed`` the textures'."""

    wall_point_m: np.ndarray
    wall_normal: np.ndarray
    light_m: np.ndarray
    seed: int


def room_for(camera: Camera, track_m: np.ndarray, *, wall_gap_m: float = 2.0, seed: int = 0,
             light_m: tuple[float, float, float] | np.ndarray | None = None) -> Room:
    """The room around a walk (root track ``track_m`` (F, 3), world m) seen by ``camera`` (camera 0): the
    back wall stands ``wall_gap_m`` behind the track's farthest point along the camera's viewing direction.
    ``light_m`` (3 numbers): the point light (world m); None: 1.4 m above camera 0, 0.6 m behind it, 0.3 m right."""
    forward = camera.R[2].copy()
    forward[2] = 0.0
    forward /= np.linalg.norm(forward)
    centre = camera.center_world
    right = np.cross(forward, [0.0, 0.0, 1.0])
    light = centre - 0.6 * forward + 0.3 * right + np.array([0.0, 0.0, 1.4])
    far = float(np.max((np.atleast_2d(track_m) - centre) @ forward))
    wall_point = centre + (far + wall_gap_m) * forward
    wall_point[2] = 0.0
    if light_m is not None:
        light = np.asarray(light_m, dtype=float).reshape(3)
    return Room(wall_point_m=wall_point, wall_normal=-forward, light_m=light, seed=int(seed))


def _light(points: np.ndarray, normals: np.ndarray, room: Room, reference_m: float) -> np.ndarray:
    """Lambert + ambient shading (N,) of points (N, 3) with unit normals (N, 3) (normalised so that a surface
    facing the light ``reference_m`` metres away gets ambient + diffuse)."""
    to_light = room.light_m[None, :] - points
    dist = np.linalg.norm(to_light, axis=1)
    cos = np.clip(np.sum(normals * to_light, axis=1) / dist, 0.0, 1.0)
    return AMBIENT + DIFFUSE * cos * (reference_m / dist) ** 2


def _vignette(camera: Camera, rays_cam_z: np.ndarray) -> np.ndarray:
    """Mild cos⁴ falloff (H, W): 1 on the axis, about 0.8 in the corners."""
    cos = 1.0 / np.linalg.norm(rays_cam_z, axis=-1)
    return 0.55 + 0.45 * cos**4


@dataclass(frozen=True)
class CameraView:
    """Per-camera quantities that do not change over a sequence.

    rays: (H, W, 3) float32 world directions (unit camera-z); room_radiance: (H, W, 3) float32 linear RGB
    of the empty room (vignetted); room_depth_m: (H, W) float32 camera-z depth of the room; room_ambient:
    (H, W, 3) float32 the room's radiance from the ambient term alone (where the body shadows it).
    """

    camera: Camera
    rays: np.ndarray
    room_radiance: np.ndarray
    room_depth_m: np.ndarray
    vignette: np.ndarray
    room_ambient: np.ndarray | None = None


def _room_hits(origin: np.ndarray, rays: np.ndarray, room: Room) -> tuple[np.ndarray, np.ndarray]:
    """Ray parameter t (N,) of the first room surface along rays (N, 3) from ``origin`` (inf: none) and
    whether it is the floor (N,) bool."""
    with np.errstate(divide="ignore", invalid="ignore"):
        t_floor = np.where(rays[:, 2] < 0, -origin[2] / rays[:, 2], np.inf)
        denom = rays @ room.wall_normal
        t_wall = np.where(denom < 0, ((room.wall_point_m - origin) @ room.wall_normal) / denom, np.inf)
    floor = t_floor <= t_wall
    return np.where(floor, t_floor, t_wall), floor


def room_depth(camera: Camera, room: Room, rays: np.ndarray | None = None) -> np.ndarray:
    """Camera-z depth (H, W) float32 of the empty room (inf where no surface is seen)."""
    rays = camera_rays(camera) if rays is None else rays
    t, _ = _room_hits(camera.center_world, rays.reshape(-1, 3).astype(np.float64), room)
    return t.reshape(camera.height, camera.width).astype(np.float32)


def render_room(camera: Camera, room: Room, reference_m: float) -> CameraView:
    """Ray-cast the empty room for one camera (analytic planes); see :class:`CameraView`."""
    rays = camera_rays(camera).reshape(-1, 3).astype(np.float64)
    origin = camera.center_world
    t, floor = _room_hits(origin, rays, room)
    hit = np.isfinite(t)
    points = origin[None, :] + np.where(hit, t, 0.0)[:, None] * rays
    albedo = np.zeros_like(points)
    albedo[floor & hit] = floor_albedo(points[floor & hit, :2], room.seed)
    wall = ~floor & hit
    along = np.cross(room.wall_normal, [0.0, 0.0, 1.0])
    uz = np.stack([(points[wall] - room.wall_point_m) @ along, points[wall, 2]], axis=1)
    albedo[wall] = wall_albedo(uz, room.seed)
    normals = np.where(floor[:, None], np.array([0.0, 0.0, 1.0]), room.wall_normal[None, :])
    radiance = albedo * _light(points, normals, room, reference_m)[:, None]
    radiance[~hit] = 0.02
    ambient = albedo * AMBIENT
    ambient[~hit] = 0.02
    rays_cam = (rays @ camera.R.T).reshape(camera.height, camera.width, 3)
    vignette = _vignette(camera, rays_cam).astype(np.float32)
    shape = (camera.height, camera.width, 3)
    radiance = radiance.reshape(shape).astype(np.float32) * vignette[..., None]
    ambient = ambient.reshape(shape).astype(np.float32) * vignette[..., None]
    depth = np.where(hit, t, np.inf).reshape(camera.height, camera.width).astype(np.float32)
    return CameraView(camera, rays.reshape(shape).astype(np.float32), radiance, depth, vignette, ambient)


def shadow_mask(view: CameraView, room: Room, scene: o3d.t.geometry.RaycastingScene) -> np.ndarray:
    """(H, W) bool: the room pixels of ``view`` whose surface point does not see ``room.light_m`` past the
    body in ``scene`` (one Open3D ray from each point towards the light, stopped at the light)."""
    seen = np.isfinite(view.room_depth_m)
    rays = view.rays[seen].astype(np.float64)
    points = view.camera.center_world[None, :] + view.room_depth_m[seen][:, None].astype(np.float64) * rays
    to_light = room.light_m[None, :] - points
    dist = np.linalg.norm(to_light, axis=1)
    direction = to_light / dist[:, None]
    start = points + 1e-3 * direction  # off the room's surface
    result = scene.cast_rays(o3d.core.Tensor(np.concatenate([start, direction], axis=1).astype(np.float32)))
    out = np.zeros(view.room_depth_m.shape, dtype=bool)
    out[seen] = result["t_hit"].numpy() < dist - 1e-3
    return out


@dataclass(frozen=True)
class BodyHits:
    """Where the body is seen in one camera.

    rows, cols: (M,) pixel indices of the rays that hit the body before the room (if a room was given);
    depth_m: (M,) camera-z depth; triangle: (M,) hit triangle; uv: (M, 2) barycentric (hit = (1−u−v)·v0 +
    u·v1 + v·v2); part: (M,) part of the triangle's dominant vertex.
    """

    rows: np.ndarray
    cols: np.ndarray
    depth_m: np.ndarray
    triangle: np.ndarray
    uv: np.ndarray
    part: np.ndarray


def body_scene(vertices: np.ndarray, triangles: np.ndarray) -> o3d.t.geometry.RaycastingScene:
    """An Open3D ray-casting scene holding one triangle mesh (V, 3) m / (T, 3)."""
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(o3d.core.Tensor(np.ascontiguousarray(vertices, dtype=np.float32)),
                        o3d.core.Tensor(np.ascontiguousarray(triangles, dtype=np.uint32)))
    return scene


def _roi(camera: Camera, vertices: np.ndarray, margin: int = 3) -> tuple[int, int, int, int] | None:
    """Pixel box (r0, r1, c0, c1) covering the projected mesh, or None if it is wholly outside the image."""
    cam_pts = camera.world_to_camera(vertices)
    if np.any(cam_pts[:, 2] <= 0.05):
        return 0, camera.height, 0, camera.width
    px = camera.project(vertices)
    c0, r0 = np.floor(px.min(axis=0)).astype(int) - margin
    c1, r1 = np.ceil(px.max(axis=0)).astype(int) + margin + 1
    r0, c0 = max(r0, 0), max(c0, 0)
    r1, c1 = min(r1, camera.height), min(c1, camera.width)
    if r0 >= r1 or c0 >= c1:
        return None
    return int(r0), int(r1), int(c0), int(c1)


def cast_body(view_camera: Camera, rays: np.ndarray, scene: o3d.t.geometry.RaycastingScene, vertices: np.ndarray,
              triangles: np.ndarray, vertex_part: np.ndarray, room_depth_m: np.ndarray | None) -> BodyHits:
    """Ray-cast the body mesh in one camera (rays (H, W, 3) from :func:`camera_rays`); see :class:`BodyHits`."""
    box = _roi(view_camera, vertices)
    empty = np.zeros(0, dtype=np.int64)
    if box is None:
        return BodyHits(empty, empty, np.zeros(0), empty, np.zeros((0, 2)), empty)
    r0, r1, c0, c1 = box
    sub = rays[r0:r1, c0:c1].reshape(-1, 3)
    origin = np.broadcast_to(view_camera.center_world.astype(np.float32), sub.shape)
    result = scene.cast_rays(o3d.core.Tensor(np.ascontiguousarray(np.concatenate([origin, sub], axis=1))))
    t = result["t_hit"].numpy()
    hit = np.isfinite(t)
    rr, cc = np.divmod(np.flatnonzero(hit), c1 - c0)
    rows, cols = rr + r0, cc + c0
    t = t[hit].astype(np.float64)
    tri = result["primitive_ids"].numpy()[hit].astype(np.int64)
    uv = result["primitive_uvs"].numpy()[hit].astype(np.float64)
    if room_depth_m is not None:
        front = t < room_depth_m[rows, cols]
        rows, cols, t, tri, uv = rows[front], cols[front], t[front], tri[front], uv[front]
    bary = np.stack([1.0 - uv[:, 0] - uv[:, 1], uv[:, 0], uv[:, 1]], axis=1)
    corner = np.argmax(bary, axis=1)
    part = vertex_part[triangles[tri, corner]].astype(np.int64)
    return BodyHits(rows, cols, t, tri, uv, part)


def shade_body(hits: BodyHits, camera: Camera, rays: np.ndarray, triangles: np.ndarray, normals: np.ndarray,
               albedo: np.ndarray, room: Room, reference_m: float) -> np.ndarray:
    """Linear RGB radiance (M, 3) of the body hits (vertex albedo (V, 3) and normals (V, 3) interpolated)."""
    if hits.rows.size == 0:
        return np.zeros((0, 3))
    bary = np.stack([1.0 - hits.uv[:, 0] - hits.uv[:, 1], hits.uv[:, 0], hits.uv[:, 1]], axis=1)
    corners = triangles[hits.triangle]  # (M, 3)
    colour = np.einsum("mk,mkc->mc", bary, albedo[corners])
    normal = np.einsum("mk,mkc->mc", bary, normals[corners])
    normal /= np.maximum(np.linalg.norm(normal, axis=1, keepdims=True), 1e-12)
    d = rays[hits.rows, hits.cols].astype(np.float64)
    normal = np.where((np.sum(normal * d, axis=1) > 0)[:, None], -normal, normal)  # face the camera
    points = camera.center_world[None, :] + hits.depth_m[:, None] * d
    return colour * _light(points, normal, room, reference_m)[:, None]


@dataclass(frozen=True)
class BodyLabels:
    """Per-pixel truth of one camera: ``part`` (H, W) int16 body-part index (−1 off the body) and
    ``depth_m`` (H, W) float32 camera-z depth of the skin (NaN off the body)."""

    part: np.ndarray
    depth_m: np.ndarray

    @property
    def mask(self) -> np.ndarray:
        """(H, W) bool, True on body pixels."""
        return self.part >= 0


def body_labels(camera: Camera, skin, *, rays: np.ndarray | None = None,
                room_depth_m: np.ndarray | None = None) -> BodyLabels:
    """Body mask, part-id image and depth of a skin mesh (``SkinMesh``) seen by ``camera`` (with its lens
    distortion). rays: :func:`camera_rays` of the camera (computed if None); room_depth_m: (H, W) depth of
    the room (:func:`room_depth`) so that skin below the floor is hidden as in the images."""
    rays = camera_rays(camera) if rays is None else rays
    scene = body_scene(skin.vertices, skin.triangles)
    hits = cast_body(camera, rays, scene, skin.vertices, skin.triangles, skin.vertex_part, room_depth_m)
    part = np.full((camera.height, camera.width), -1, dtype=np.int16)
    depth = np.full((camera.height, camera.width), np.nan, dtype=np.float32)
    part[hits.rows, hits.cols] = hits.part
    depth[hits.rows, hits.cols] = hits.depth_m
    return BodyLabels(part=part, depth_m=depth)


def skin_albedo(skin, part_names: tuple[str, ...], seed: int, contrast: float = 1.0) -> np.ndarray:
    """Vertex albedo (V, 3) of a skin mesh (``vertex_local``, ``vertex_part``), see :func:`body_albedo`."""
    return body_albedo(skin.vertex_local, skin.vertex_part, part_names, seed, contrast)


def expose(radiance: np.ndarray, rng: np.random.Generator, *, exposure: float, noise: float,
           blur_px: float = 0.5) -> np.ndarray:
    """Sensor model: linear radiance (H, W, 3) → 8-bit RGB (H, W, 3).

    Blur (Gaussian, ``blur_px``), scale by ``exposure`` (low: a short shutter, §4.1), add Gaussian noise of
    variance ``noise² · (2.5² + 0.06 · DN)`` in digital numbers (read + shot noise), round and clip.
    """
    img = radiance.astype(np.float32)
    if blur_px > 0:
        img = cv2.GaussianBlur(img, (0, 0), blur_px)
    dn = img * np.float32(255.0 * exposure)
    if noise > 0:
        sigma = np.float32(noise) * np.sqrt(np.float32(2.5**2) + np.float32(0.06) * np.maximum(dn, 0))
        dn = dn + sigma * rng.standard_normal(dn.shape, dtype=np.float32)
    return np.clip(np.rint(dn), 0, 255).astype(np.uint8)

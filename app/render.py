"""Off-screen rendering of a track: cloud, skin mesh, skeleton and floor grid, seen from camera 0, the side,
the top, or all three in a 2×2 grid, and :func:`render_video`, which writes them as an H.264 MP4.

Modules: this one holds the Open3D renderer, the view cameras, the frame layout and the entry point;
:mod:`app.render_geometry` builds the meshes (pure arrays), :mod:`app.render_input` gathers what is shown
(from a Track or an output folder, plus camera 0's images), :mod:`app.video` encodes.

Renderer choice
---------------
Open3D's legacy :class:`open3d.visualization.Visualizer`, created once with ``create_window(visible=False)``
and fed new geometry every frame (``update_geometry``), read back with ``capture_screen_float_buffer``.
On a headless CPU-only Linux machine it renders through EGL and Mesa's llvmpipe with no X server, in a few
milliseconds a frame (benchmarks/README.md, "Rendering"). The Filament ``OffscreenRenderer`` was rejected:
it needs Vulkan (``libvulkan1 mesa-vulkan-drivers``), takes 0.1–20 s a frame on the CPU for lit scenes, and
aborts the whole process — uncatchably — when libvulkan is installed without a driver. A window is created
once per video, not per frame: creating one (an EGL context, shaders compiled on first draw) costs 10–50 ms,
more than drawing a frame, and every geometry would be uploaded afresh.

Two limits of the legacy viewer are worked around here:

- Its pinhole conversion keeps only ``fy`` and centres the principal point. A camera with any other K is
  rendered through a centred square-pixel camera whose field of view covers it, then warped to K by the
  exact affine map between the two (:func:`render_intrinsics`).
- It has no transparency. The skeleton lives in a second window and is composited over the scene, so it
  shows through the opaque skin; over camera 0's image the scene is blended at ``style.image_alpha``.

Frames: the world frame is Z up, metres; every view is a :class:`stereo.rig.Camera` (OpenCV pinhole, zero
distortion), so ``camera.project`` gives exactly where a world point lands in the rendered image. Images
here are ``(H, W, 3) uint8`` RGB.
"""

from __future__ import annotations

import atexit
import logging
import os
import shutil
import tempfile
from dataclasses import dataclass

import cv2
import numpy as np

from app.render_geometry import (
    BACKGROUND,
    BONE_COLOURS,
    CLOUD_COLOUR,
    GRID_COLOUR,
    JOINT_COLOUR,
    SKIN_COLOURS,
    Mesh,
    SkinSource,
    bones_of,
    floor_grid,
    skeleton_mesh,
)
from app.render_input import Backdrop, RenderSequence, read_output_folder, sequence_from_track
from stereo.errors import InputError
from stereo.rig import Camera, look_at

log = logging.getLogger(__name__)

VIEWS = ("cam0", "side", "top", "grid")


def _ensure_runtime_dir() -> None:
    """Give Mesa's EGL a private ``XDG_RUNTIME_DIR`` when the environment has none (headless machines, CI):
    without one it prints "XDG_RUNTIME_DIR is invalid or not set" on stderr for every window, harmlessly
    but alarmingly. The folder (mode 0700) is removed when the process exits."""
    current = os.environ.get("XDG_RUNTIME_DIR")
    if current and os.path.isdir(current):
        return
    folder = tempfile.mkdtemp(prefix="strider-xdg-")
    os.chmod(folder, 0o700)
    atexit.register(shutil.rmtree, folder, True)
    os.environ["XDG_RUNTIME_DIR"] = folder


class RendererUnavailable(InputError):
    """No off-screen OpenGL context could be created (EGL/Mesa missing): a set-up problem the user fixes."""


@dataclass(frozen=True)
class RenderStyle:
    """What to draw and how. Lengths in metres, sizes in pixels; alphas in [0, 1]."""

    show_cloud: bool = True
    show_mesh: bool = True
    show_skeleton: bool = True
    show_grid: bool = True
    point_size_px: float = 2.0
    joint_radius_m: float = 0.022
    bone_radius_m: float = 0.011
    skeleton_alpha: float = 0.9         # the skeleton over the (opaque) skin
    image_alpha: float = 0.65           # the scene over camera 0's image
    grid_step_m: float = 0.5
    voxel_m: float = 0.02               # skin mesh resolution (tracking.body; 1 cm costs 4× more)
    skin_refresh_frames: int = 1        # rebuild the skin every n frames, carry it rigidly in between


# ------------------------------------------------------------------------------------------------ cameras
def render_intrinsics(camera: Camera, max_fov_deg: float = 89.0) -> tuple[float, np.ndarray]:
    """The centred, square-pixel focal length f (px) the legacy viewer can render, and the (2, 3) affine map
    from that render's pixels to ``camera``'s (OpenCV convention: pixel centres at integers).

    f is the largest focal length whose image covers all of ``camera``'s, so nothing is cropped; Open3D
    caps the vertical field of view below 90°, which may crop a very wide camera's border.
    """
    w, h = camera.width, camera.height
    fx, fy, cx, cy = camera.K[0, 0], camera.K[1, 1], camera.K[0, 2], camera.K[1, 2]
    crx, cry = (w - 1) / 2, (h - 1) / 2
    f = min(fx * (w / 2) / max(cx + 0.5, w - 0.5 - cx), fy * (h / 2) / max(cy + 0.5, h - 0.5 - cy))
    f = max(f, (h / 2) / np.tan(np.deg2rad(max_fov_deg) / 2))
    sx, sy = fx / f, fy / f
    return float(f), np.array([[sx, 0.0, cx - sx * crx], [0.0, sy, cy - sy * cry]])


def pinhole(name: str, width: int, height: int, focal_px: float, center: np.ndarray, target: np.ndarray,
            up=(0.0, 0.0, 1.0)) -> Camera:
    """A distortion-free camera at ``center`` (world m) looking at ``target``, principal point centred."""
    R, t = look_at(center, target, up)
    K = np.array([[focal_px, 0, (width - 1) / 2], [0, focal_px, (height - 1) / 2], [0, 0, 1.0]])
    return Camera(name, width, height, K, np.zeros(5), R, t)


# ---------------------------------------------------------------------------------------------- renderer
class SceneRenderer:
    """Two hidden Open3D legacy windows of ``width`` × ``height`` px, created once: the scene (grid, cloud,
    skin) and the skeleton. :meth:`set_frame` uploads one frame's geometry; :meth:`capture` renders it
    from a :class:`Camera` of the same size over a background image.

    Raises :class:`RendererUnavailable` when no off-screen OpenGL context can be created.
    """

    def __init__(self, width: int, height: int, *, grid_x: tuple[float, float], grid_y: tuple[float, float],
                 style: RenderStyle = RenderStyle()) -> None:
        import open3d as o3d

        _ensure_runtime_dir()
        self.o3d = o3d
        self.width, self.height, self.style = int(width), int(height), style
        self.scene = o3d.visualization.Visualizer()
        self.overlay = o3d.visualization.Visualizer()
        for vis in (self.scene, self.overlay):
            with o3d.utility.VerbosityContextManager(o3d.utility.VerbosityLevel.Error):  # no EGL/GLFW chatter
                created = vis.create_window(window_name="strider", width=self.width, height=self.height,
                                            visible=False)
            if not created:
                self.close()
                raise RendererUnavailable(
                    "Open3D could not create an off-screen OpenGL window (EGL/Mesa): install libegl1 libgl1 "
                    "libegl-mesa0 libgl1-mesa-dri (make setup) — or set DISPLAY to a working X server")
            opt = vis.get_render_option()
            opt.background_color = np.zeros(3)
            opt.point_size = max(1.0, style.point_size_px * self.height / 480)
            opt.light_on = True
        v3 = o3d.utility.Vector3dVector
        pts, lines = floor_grid(grid_x, grid_y, style.grid_step_m)
        self.grid = o3d.geometry.LineSet(v3(pts), o3d.utility.Vector2iVector(lines))
        self.grid.paint_uniform_color(GRID_COLOUR)
        self.cloud = o3d.geometry.PointCloud()
        self.skin = o3d.geometry.TriangleMesh()
        self.bones = o3d.geometry.TriangleMesh()
        self._added: dict[int, list] = {id(self.scene): [], id(self.overlay): []}  # geometries held per window
        # Each window's first geometry fixes its bounding box, which the viewer's camera maths divides by:
        # start both with the grid's corners (zero-length lines: nothing drawn) so it is never degenerate.
        corners = np.array([[grid_x[0], grid_y[0], 0.0], [grid_x[1], grid_y[1], 2.0]])
        for vis in (self.scene, self.overlay):
            self._put(vis, o3d.geometry.LineSet(v3(corners), o3d.utility.Vector2iVector([[0, 0], [1, 1]])))

    def _put(self, vis, geometry) -> None:
        added = self._added[id(vis)]
        if any(g is geometry for g in added):
            vis.update_geometry(geometry)
        else:
            vis.add_geometry(geometry, reset_bounding_box=not added)
            added.append(geometry)

    @staticmethod
    def _fill(target, mesh: Mesh | None, o3d) -> None:
        if mesh is None or not len(mesh.triangles):   # an empty frame: one degenerate triangle far below
            mesh = Mesh(np.full((3, 3), -1e3), np.array([[0, 1, 2]]), np.tile([0, 0, 1.0], (3, 1)), np.zeros((3, 3)))
        target.vertices = o3d.utility.Vector3dVector(np.asarray(mesh.vertices, dtype=np.float64))
        target.triangles = o3d.utility.Vector3iVector(np.asarray(mesh.triangles, dtype=np.int32))
        target.vertex_normals = o3d.utility.Vector3dVector(np.asarray(mesh.normals, dtype=np.float64))
        target.vertex_colors = o3d.utility.Vector3dVector(np.asarray(mesh.colours, dtype=np.float64))
        target.compute_triangle_normals()  # the legacy viewer shades (Phong) only meshes that have them

    def set_frame(self, *, cloud: np.ndarray | None, skin: Mesh | None, skeleton: Mesh | None) -> None:
        """One frame's geometry: cloud (N, 3) world m (or None), skin and skeleton meshes (or None)."""
        o3d, s = self.o3d, self.style
        if s.show_grid:
            self._put(self.scene, self.grid)
        if s.show_cloud:
            pts = np.asarray(cloud, dtype=np.float64).reshape(-1, 3) if cloud is not None else np.zeros((0, 3))
            if not len(pts):
                pts = np.full((1, 3), -1e3)
            self.cloud.points = o3d.utility.Vector3dVector(pts)
            self.cloud.paint_uniform_color(CLOUD_COLOUR)
            self._put(self.scene, self.cloud)
        if s.show_mesh:
            self._fill(self.skin, skin, o3d)
            self._put(self.scene, self.skin)
        if s.show_skeleton:
            self._fill(self.bones, skeleton, o3d)
            self._put(self.overlay, self.bones)

    def _shoot(self, vis, camera: Camera, focal: float) -> np.ndarray:
        o3d = self.o3d
        params = o3d.camera.PinholeCameraParameters()
        params.intrinsic = o3d.camera.PinholeCameraIntrinsic(self.width, self.height, focal, focal,
                                                             (self.width - 1) / 2, (self.height - 1) / 2)
        extrinsic = np.eye(4)
        extrinsic[:3, :3], extrinsic[:3, 3] = camera.R, camera.t
        params.extrinsic = extrinsic
        view = vis.get_view_control()
        if not view.convert_from_pinhole_camera_parameters(params, allow_arbitrary=True):
            raise ValueError(f"camera {camera.name}: Open3D rejected the view (focal {focal:.1f} px)")
        view.set_constant_z_near(0.05)
        view.set_constant_z_far(200.0)
        return np.asarray(vis.capture_screen_float_buffer(do_render=True))

    def capture(self, camera: Camera, background: np.ndarray | None = None, *, alpha: float = 1.0) -> np.ndarray:
        """Render from ``camera`` (its size must be the renderer's) over ``background`` → (H, W, 3) uint8 RGB.

        background: (H, W, 3) uint8 RGB, or None for the plain backdrop. The scene is blended over it with
        ``alpha``, the skeleton with ``style.skeleton_alpha`` over both.
        """
        if (camera.width, camera.height) != (self.width, self.height):
            raise ValueError(f"camera {camera.name} is {camera.width}×{camera.height}, renderer "
                             f"{self.width}×{self.height}")
        focal, affine = render_intrinsics(camera)
        layers = []
        if self.style.show_grid or self.style.show_cloud or self.style.show_mesh:
            layers.append((self._shoot(self.scene, camera, focal), alpha))
        if self.style.show_skeleton:
            layers.append((self._shoot(self.overlay, camera, focal), self.style.skeleton_alpha))
        if background is None:
            out = np.empty((self.height, self.width, 3), np.uint8)
            out[:] = np.round(np.array(BACKGROUND) * 255).astype(np.uint8)
        else:
            out = np.ascontiguousarray(background, dtype=np.uint8).copy()
        identity = np.allclose(affine, [[1, 0, 0], [0, 1, 0]], atol=1e-9)
        for rgb, a in layers:
            mask = (np.maximum(np.maximum(rgb[..., 0], rgb[..., 1]), rgb[..., 2]) > 1.5 / 255).view(np.uint8)
            layer = (rgb * 255 + 0.5).astype(np.uint8)
            if not identity:
                size = (self.width, self.height)
                layer = cv2.warpAffine(layer, affine, size, flags=cv2.INTER_LINEAR)
                mask = cv2.warpAffine(mask, affine, size, flags=cv2.INTER_NEAREST)
            if a < 1.0:
                layer = cv2.addWeighted(layer, a, out, 1.0 - a, 0.0)
            cv2.copyTo(layer, mask, out)
        return out

    def close(self) -> None:
        for vis in (self.scene, self.overlay):
            vis.destroy_window()

    def __enter__(self) -> SceneRenderer:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


# --------------------------------------------------------------------------------------------------- views
def follow_targets(root_world: np.ndarray, fps: float, window_s: float = 1.0) -> np.ndarray:
    """Where the side and top cameras look, per frame (T, 3) world m: the root's position smoothed over
    ``window_s`` (so the camera glides instead of bobbing with each step), at the root's median height."""
    root = np.asarray(root_world, dtype=float)
    half = max(int(round(window_s * fps / 2)), 0)
    padded = np.pad(root[:, :2], ((half, half), (0, 0)), mode="edge")
    kernel = np.ones(2 * half + 1) / (2 * half + 1)
    xy = np.stack([np.convolve(padded[:, k], kernel, mode="valid") for k in range(2)], axis=1)
    return np.column_stack([xy, np.full(len(root), np.median(root[:, 2]))])


def walking_direction(global_poses: np.ndarray) -> np.ndarray:
    """Unit (2,) direction of travel on the floor: the root's overall displacement, or where the body faces
    (−Y at rest, turned by θz) when it hardly moves."""
    xy = np.asarray(global_poses, dtype=float)[:, :2]
    d = xy[-1] - xy[0]
    if np.linalg.norm(d) < 0.3:
        heading = float(np.median(global_poses[:, 5]))
        d = np.array([np.sin(heading), -np.cos(heading)])
    return d / np.linalg.norm(d)


def side_camera(target: np.ndarray, direction: np.ndarray, width: int, height: int,
                distance_m: float = 4.0) -> Camera:
    """Looking at the person's right side (travel from the image's left to its right) from ``distance_m``,
    a little above hip height; about 2.4 m of height in view."""
    right = np.array([direction[1], -direction[0], 0.0])
    center = target + right * distance_m + np.array([0.0, 0.0, 0.5])
    return pinhole("side", width, height, height * distance_m / 2.4, center, target)


def top_camera(target: np.ndarray, direction: np.ndarray, width: int, height: int, height_m: float = 7.0) -> Camera:
    """Looking straight down from ``height_m``, direction of travel up the image; about 2.4 m of floor in view."""
    ground = np.array([target[0], target[1], 0.0])
    up = np.array([direction[0], direction[1], 0.0])
    return pinhole("top", width, height, height * height_m / 2.4, ground + [0, 0, height_m], ground, up)


def front_camera(target: np.ndarray, direction: np.ndarray, width: int, height: int,
                 distance_m: float = 4.5) -> Camera:
    """Facing the person from ``distance_m`` ahead (used in the grid when there is no camera 0)."""
    ahead = np.array([direction[0], direction[1], 0.0])
    center = target + ahead * distance_m + np.array([0.0, 0.0, 0.5])
    return pinhole("front", width, height, height * distance_m / 2.8, center, target)


# -------------------------------------------------------------------------------------------------- frames
def label(image: np.ndarray, lines: tuple[str, ...] | list[str], *, scale: float = 0.45,
          colour=(20, 20, 20), origin=(6, 16)) -> np.ndarray:
    """Write lines of text onto an (H, W, 3) uint8 RGB image in place (on a light band); returns it."""
    step = int(22 * scale / 0.45)
    for k, text in enumerate(lines):
        org = (origin[0], origin[1] + k * step)
        cv2.putText(image, text, org, cv2.FONT_HERSHEY_SIMPLEX, scale, (255, 255, 255), 3, cv2.LINE_AA)
        cv2.putText(image, text, org, cv2.FONT_HERSHEY_SIMPLEX, scale, colour, 1, cv2.LINE_AA)
    return image


class VideoFrames:
    """Frames of one sequence in one view, ``size`` = (width, height) px; holds the Open3D windows.

    ``with VideoFrames(sequence, "grid") as frames: image = frames.render(t)`` → (H, W, 3) uint8 RGB.
    The grid is 2×2: camera 0 | side / top | captions (camera 0's cell shows a front view when the
    sequence has no camera 0). Raises InputError for an unknown view or a cam0 view without camera 0.
    """

    def __init__(self, sequence: RenderSequence, view: str = "grid", size: tuple[int, int] = (640, 480),
                 style: RenderStyle = RenderStyle()) -> None:
        if view not in VIEWS:
            raise InputError(f"--view: expected one of {', '.join(VIEWS)}, found {view!r}")
        if view == "cam0" and sequence.camera0 is None:
            raise InputError("--view cam0: needs the input folder (rig.yaml and camera 0's images); "
                             "pass --input DIR")
        self.seq, self.view, self.style = sequence, view, style
        self.size = (int(size[0]), int(size[1]))
        w, h = self.size if view != "grid" else (self.size[0] // 2, self.size[1] // 2)
        self.cell = (w, h)
        self.targets = follow_targets(sequence.global_poses[:, :3], sequence.fps)
        self.direction = walking_direction(sequence.global_poses)
        xy = sequence.global_poses[:, :2]
        self.skin = None
        if style.show_mesh:
            self.skin = SkinSource(sequence.skeleton, voxel_m=style.voxel_m,
                                   refresh_frames=style.skin_refresh_frames)
        self.bones = bones_of(sequence.skeleton.parents, sequence.skeleton.offsets)
        self.backdrop = None
        if sequence.camera0 is not None and view in ("cam0", "grid"):
            self.backdrop = Backdrop(sequence.camera0, sequence.images0, w, h)
            cam_xy = self.backdrop.camera.center_world[:2]
            xy = np.vstack([xy, cam_xy[None]])
        self.renderer = SceneRenderer(w, h, grid_x=(xy[:, 0].min() - 1.5, xy[:, 0].max() + 1.5),
                                      grid_y=(xy[:, 1].min() - 1.5, xy[:, 1].max() + 1.5), style=style)

    def cameras(self, t: int) -> list[Camera]:
        """The view cameras of frame t, in panel order (one, or three for the grid)."""
        w, h = self.cell
        target, d = self.targets[t], self.direction
        side, top = side_camera(target, d, w, h), top_camera(target, d, w, h)
        first = self.backdrop.camera if self.backdrop is not None else front_camera(target, d, w, h)
        return {"cam0": [first], "side": [side], "top": [top], "grid": [first, side, top]}[self.view]

    def render(self, t: int) -> np.ndarray:
        """Frame t as (H, W, 3) uint8 RGB."""
        seq = self.seq
        skin = None
        if self.skin is not None:
            skin = self.skin.mesh(t, seq.global_poses[t], seq.joint_angles[t])
        bones = None
        if self.style.show_skeleton:
            bones = skeleton_mesh(seq.joints[t], self.bones, seq.skeleton.names,
                                  joint_radius_m=self.style.joint_radius_m, bone_radius_m=self.style.bone_radius_m)
        self.renderer.set_frame(cloud=seq.cloud(t) if self.style.show_cloud else None, skin=skin, skeleton=bones)
        panels = []
        for camera in self.cameras(t):
            if self.backdrop is not None and camera is self.backdrop.camera:
                image = self.renderer.capture(camera, self.backdrop.image(t), alpha=self.style.image_alpha)
            else:
                image = self.renderer.capture(camera)
            panels.append(label(image, [camera.name]) if self.view == "grid" else image)
        if self.view != "grid":
            return panels[0]
        return np.vstack([np.hstack(panels[:2]), np.hstack([panels[2], self.info_panel(t)])])

    def info_panel(self, t: int) -> np.ndarray:
        """The grid's fourth cell: frame t's captions, a colour legend and a progress bar."""
        w, h = self.cell
        info = np.full((h, w, 3), 250, np.uint8)
        label(info, list(self.seq.captions[t]), scale=0.5, origin=(10, 24))
        legend = [("cloud", CLOUD_COLOUR), ("skin L", SKIN_COLOURS["left"]), ("skin R", SKIN_COLOURS["right"]),
                  ("bones L", BONE_COLOURS["left"]), ("bones R", BONE_COLOURS["right"]), ("joints", JOINT_COLOUR)]
        y0 = h - 30 - 18 * ((len(legend) + 1) // 2)
        for k, (name, colour) in enumerate(legend):
            x, y = 10 + (k % 2) * (w // 2), y0 + 18 * (k // 2)
            rgb = tuple(int(min(255, 300 * c)) for c in colour)
            cv2.rectangle(info, (x, y - 9), (x + 14, y + 3), rgb, -1)
            cv2.putText(info, name, (x + 20, y + 2), cv2.FONT_HERSHEY_SIMPLEX, 0.4, (40, 40, 40), 1, cv2.LINE_AA)
        bar = int(round((w - 20) * (t + 1) / self.seq.n_frames))
        cv2.rectangle(info, (10, h - 18), (10 + bar, h - 10), (90, 90, 90), -1)
        return info

    def close(self) -> None:
        self.renderer.close()

    def __enter__(self) -> VideoFrames:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def render_video(out_dir: str | os.PathLike[str], video_path: str | os.PathLike[str], *,
                 input_dir: str | os.PathLike[str] | None = None, view: str = "grid", quiet: bool = False,
                 track=None, clouds: list[np.ndarray] | None = None, fps: float | None = None,
                 png_dir: str | os.PathLike[str] | None = None, size: tuple[int, int] = (640, 480),
                 style: RenderStyle = RenderStyle()) -> int:
    """Render a tracked sequence to an H.264 MP4 at ``video_path`` (and PNGs into ``png_dir``); returns
    the number of frames.

    With ``track`` (and its ``clouds``, T × (N_t, 3) world m) nothing is re-read from ``out_dir``;
    otherwise the sequence comes from the output folder (poses.bvh, track.json, clouds/*.ply).
    input_dir: the input folder, for camera 0 (default: the one recorded in track.json).
    fps: the video's frame rate (default: the sequence's). size: (width, height) px, even.
    """
    from app.progress import Progress
    from app.video import VideoWriter, check_frame_size

    if view not in VIEWS:
        raise InputError(f"--view: expected one of {', '.join(VIEWS)}, found {view!r}")
    check_frame_size(*size)
    if track is not None:
        sequence = sequence_from_track(track, clouds, input_dir=input_dir)
    else:
        sequence = read_output_folder(out_dir, input_dir=input_dir)
    with (VideoFrames(sequence, view, size, style) as frames,
          VideoWriter(video_path, fps=fps or sequence.fps, size=size, png_dir=png_dir) as video,
          Progress("render", sequence.n_frames, quiet=quiet) as progress):
        for t in range(sequence.n_frames):
            video.write(frames.render(t))
            progress.step()
    return sequence.n_frames

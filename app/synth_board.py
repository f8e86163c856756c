"""``strider synth --board SPEC -o DIR``: a calibration-board sequence rendered through a known rig.

The board (:mod:`stereo.board`) is shown in ``poses`` positions across the capture volume of camera 0
(centres 2–5 m deep, anywhere in camera 0's image, turned in its plane by up to ±45° and tilted by up to
``max_tilt_deg`` about a random in-plane axis, printed face towards every camera, above the floor), each with at
least ``min_inside`` (half) of its corners inside every camera's image: boards cut by the image border put
corners near the edges and corners of the images, which pins the distortion and the principal point down
(with whole boards only, the tangential terms p1, p2 trade off against the principal point and the relative
rotations come out about twice as uncertain). Frame 0,
unless ``floor=False``, shows the board lying face up on the floor (z = 0) straight ahead of camera 0, its
x axis along camera 0's horizontal right and its y axis towards camera 0, at the nearest distance where all
cameras see three quarters of its corners (the nearer, the less grazing the view and the better its pose) —
the frame for ``strider calibrate --floor 0``.

Rendering reuses the synthetic renderer (:mod:`app.synth_scene`): the room (floor, and a back wall 3 m beyond
``far_m``) behind the board, the rays through the *undistorted* direction of every (distorted) pixel, and the
sensor model (:func:`~app.synth_scene.expose`). The board is textured exactly: its printed image
(``CharucoBoard.generateImage``, or the chessboard) with a white margin of half a square is looked up
bilinearly (``cv2.remap``) at the board-frame coordinates of each ray's hit on the board plane
(intersected analytically: the board is one rectangle). Each pixel averages ``supersample``² rays at
sub-pixel positions (rays of a virtual camera with K scaled by the factor), so edges are anti-aliased and
corner positions unbiased. Shading: Lambert from the room's light, constant over a board, times the
vignette.

Output folder::

    DIR/<camera>/000000.jpg …     one image per pose and camera
    DIR/truth_rig.yaml            the rig the images were rendered through (stereo.rig.write_rig_yaml)
    DIR/truth_boards.json         the board spec, the floor frame and per frame world_from_board (4×4)

Written into a temporary folder and renamed at the end; the same options give the same bytes.
"""

from __future__ import annotations

import json
import math
import time
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from app.progress import Progress
from app.synth import SynthResult, commit_output, encode_image, prepare_output
from app.synth_scene import CameraView, digiclops_rig, expose, render_room, room_for
from stereo.board import BoardSpec, board_image, parse_board
from stereo.errors import InputError
from stereo.rig import Camera, Rig, read_rig_yaml, write_rig_yaml

WHITE, BLACK = 0.75, 0.04  # albedo of the board's paper and ink
_EDGE_SAMPLES = 16


@dataclass(frozen=True)
class BoardSynthOptions:
    """Everything that defines a board sequence (lengths in metres, angles in degrees)."""

    board: str
    output: Path
    poses: int = 25
    seed: int = 0
    rig_yaml: Path | None = None
    fps: float | None = None
    floor: bool = True
    near_m: float = 2.0
    far_m: float = 5.0
    max_tilt_deg: float = 50.0
    min_inside: float = 0.5
    supersample: int = 3
    exposure: float = 1.3
    noise: float = 1.0
    image_format: str = "jpg"
    jpeg_quality: int = 92
    width: int = 640
    height: int = 480
    hfov_deg: float = 60.0
    baseline_m: float = 0.10
    camera_height_m: float = 1.3
    overwrite: bool = False
    quiet: bool = False


def _check(opts: BoardSynthOptions) -> None:
    checks = [
        (opts.poses >= 1, "--poses", "at least 1", opts.poses),
        (opts.seed >= 0, "--seed", "an integer ≥ 0", opts.seed),
        (opts.fps is None or (math.isfinite(opts.fps) and opts.fps > 0), "--fps", "a positive rate", opts.fps),
        (0 < opts.exposure <= 4, "--exposure", "a factor in (0, 4]", opts.exposure),
        (0 <= opts.noise <= 20, "--noise", "a factor in [0, 20]", opts.noise),
        (opts.image_format in ("jpg", "png"), "--format", "jpg or png", opts.image_format),
        (1 <= opts.jpeg_quality <= 100, "--jpeg-quality", "1 to 100", opts.jpeg_quality),
        (1 <= opts.supersample <= 8, "supersample", "1 to 8", opts.supersample),
    ]
    for ok, name, expected, found in checks:
        if not ok:
            raise InputError(f"{name}: expected {expected}, found {found}")


def board_rig(opts: BoardSynthOptions) -> Rig:
    """The rig to render through: ``opts.rig_yaml``'s, else the Digiclops-like synth rig."""
    if opts.rig_yaml is not None:
        rig = read_rig_yaml(opts.rig_yaml)
        return Rig(rig.cameras, float(opts.fps or rig.fps))
    return digiclops_rig(fps=float(opts.fps or 14.0), width=opts.width, height=opts.height, hfov_deg=opts.hfov_deg,
                         baseline_m=opts.baseline_m, camera_height_m=opts.camera_height_m)


def _outline(spec: BoardSpec) -> np.ndarray:
    """(4·E, 3) board-frame points (m) along the outer edge of the paper (pattern + half-square margin)."""
    w, h = spec.size_m
    m = spec.square_m / 2
    s = np.linspace(0.0, 1.0, _EDGE_SAMPLES, endpoint=False)
    x0, x1, y0, y1 = -m, w + m, -m, h + m
    up, down = x0 + (x1 - x0) * s, y0 + (y1 - y0) * s
    edges = [np.stack([up, np.full_like(s, y0)], 1), np.stack([np.full_like(s, x1), down], 1),
             np.stack([up[::-1], np.full_like(s, y1)], 1), np.stack([np.full_like(s, x0), down[::-1]], 1)]
    xy = np.concatenate(edges)
    return np.concatenate([xy, np.zeros((len(xy), 1))], axis=1)


def _visible(rig: Rig, spec: BoardSpec, world_from_board: np.ndarray, *, min_inside: float = 1.0,
             margin_px: float = 8.0, max_view_deg: float = 75.0, min_height_m: float = 0.05) -> bool:
    """Whether the board (world_from_board (4, 4)) stays ``min_height_m`` above the floor and every camera
    sees its printed face (at most ``max_view_deg`` off its normal) with at least the fraction ``min_inside``
    of its inner corners inside the image (``margin_px`` from the edges); 1.0 asks for the whole paper."""
    R, origin = world_from_board[:3, :3], world_from_board[:3, 3]
    outline = _outline(spec) @ R.T + origin
    corners = spec.corner_points() @ R.T + origin
    if np.min(outline[:, 2]) < min_height_m:
        return False  # (partly) below the floor
    centre = R @ np.array([*np.array(spec.size_m) / 2, 0.0]) + origin
    for cam in rig.cameras:
        view = centre - cam.center_world
        if view @ R[:, 2] < math.cos(math.radians(max_view_deg)) * np.linalg.norm(view):
            return False
        if np.any(cam.world_to_camera(outline)[:, 2] < 0.2):
            return False
        px = cam.project(outline if min_inside >= 1.0 else corners)
        inside = (px >= margin_px).all(axis=1) & (px[:, 0] <= cam.width - 1 - margin_px) & \
            (px[:, 1] <= cam.height - 1 - margin_px)
        if inside.mean() < min_inside:
            return False
    return True


def _pose(rotation: np.ndarray, centre: np.ndarray, spec: BoardSpec) -> np.ndarray:
    """world_from_board (4, 4) of a board with axes ``rotation`` (3, 3 columns x y z) centred at ``centre``."""
    T = np.eye(4)
    T[:3, :3] = rotation
    T[:3, 3] = centre - rotation @ np.array([*np.array(spec.size_m) / 2, 0.0])
    return T


def floor_pose(rig: Rig, spec: BoardSpec, min_inside: float = 0.75) -> np.ndarray | None:
    """world_from_board (4, 4) of the board lying face up on the floor ahead of camera 0 (module docstring)
    at the nearest distance where every camera sees the fraction ``min_inside`` of its corners (1.0: the whole
    board, then 10 cm further), or None when no distance up to 12 m does."""
    cam0 = rig.cameras[0]
    forward = cam0.R[2].copy()
    forward[2] = 0.0
    if np.linalg.norm(forward) < 1e-6:
        return None
    forward /= np.linalg.norm(forward)
    right = np.cross(forward, [0.0, 0.0, 1.0])
    rotation = np.stack([right, -forward, [0.0, 0.0, -1.0]], axis=1)
    ground = cam0.center_world * np.array([1.0, 1.0, 0.0])
    for d in np.arange(0.5, 12.0, 0.05):
        pose = _pose(rotation, ground + d * forward, spec)
        if _visible(rig, spec, pose, min_inside=min_inside, margin_px=12.0, max_view_deg=85.0, min_height_m=-1e-9):
            return pose if min_inside < 1.0 else _pose(rotation, ground + (d + 0.1) * forward, spec)
    return None


def random_pose(rig: Rig, spec: BoardSpec, rng: np.random.Generator, *, near_m: float, far_m: float,
                max_tilt_deg: float, min_inside: float, attempts: int = 2000) -> np.ndarray:
    """A random world_from_board (4, 4) (module docstring) of which every camera sees at least the fraction
    ``min_inside`` of the corners; InputError if the rig's common view cannot hold the board at those depths."""
    cam0 = rig.cameras[0]
    for _ in range(attempts):
        uv = np.array([[rng.uniform(0.0, 1.0) * cam0.width, rng.uniform(0.0, 1.0) * cam0.height]])
        xn = cv2.undistortPoints(uv.reshape(1, 1, 2), cam0.K, cam0.dist).reshape(2)
        centre_cam = np.array([xn[0], xn[1], 1.0]) * rng.uniform(near_m, far_m)
        z = centre_cam / np.linalg.norm(centre_cam)
        x = np.array([1.0, 0.0, 0.0]) - z * z[0]
        x /= np.linalg.norm(x)
        axes = np.stack([x, np.cross(z, x), z], axis=1)
        roll = cv2.Rodrigues(z * rng.uniform(-math.pi / 4, math.pi / 4))[0]
        phi = rng.uniform(0, 2 * math.pi)
        axis = math.cos(phi) * axes[:, 0] + math.sin(phi) * axes[:, 1]
        tilt = cv2.Rodrigues(axis * math.radians(rng.uniform(0.0, max_tilt_deg)))[0]
        cam_axes = tilt @ roll @ axes
        pose = _pose(cam0.R.T @ cam_axes, cam0.R.T @ (centre_cam - cam0.t), spec)
        if _visible(rig, spec, pose, min_inside=min_inside):
            return pose
    raise InputError(f"--board: a {spec.size_m[0]:g}×{spec.size_m[1]:g} m board is not seen by every camera at "
                     f"{near_m:g}–{far_m:g} m; use a smaller board")


def supersampled_camera(cam: Camera, factor: int) -> Camera:
    """A virtual camera whose pixel grid has ``factor``² sub-pixels per pixel of ``cam``: sub-pixel (u', v')
    lies at ((u' − (f − 1)/2)/f, …) of ``cam``, so K' = diag(f, f, 1)·K shifted by (f − 1)/2."""
    K = cam.K.copy()
    K[:2] *= factor
    K[:2, 2] += (factor - 1) / 2
    return Camera(cam.name, cam.width * factor, cam.height * factor, K, cam.dist, cam.R, cam.t)


def subpixel_rays(view: CameraView, factor: int) -> np.ndarray:
    """World rays (f·H, f·W, 3) float32 (unit camera-z) through the sub-pixels of :func:`supersampled_camera`.

    The undistorted normalised coordinates of the pixel centres (from ``view.rays``, exact) are interpolated
    bilinearly at the sub-pixel offsets (linearly extrapolated by half a pixel at the borders): the
    undistortion map is smooth, so this matches ``camera_rays(supersampled_camera(…))`` to ~1e-4 px at a
    fraction of its cost.
    """
    cam = view.camera
    norm = (view.rays.astype(np.float64) @ cam.R.T)[..., :2]
    grid = np.pad(norm, ((1, 1), (1, 1), (0, 0)), mode="reflect", reflect_type="odd")  # 2·edge − inner
    h, w = cam.height, cam.width
    out = np.empty((h, factor, w, factor, 2))
    offsets = (np.arange(factor) - (factor - 1) / 2) / factor
    for a, dy in enumerate(offsets):
        y0 = int(np.floor(dy))
        rows = (1 - (dy - y0)) * grid[1 + y0:1 + y0 + h] + (dy - y0) * grid[2 + y0:2 + y0 + h]
        for b, dx in enumerate(offsets):
            x0 = int(np.floor(dx))
            out[:, a, :, b] = (1 - (dx - x0)) * rows[:, 1 + x0:1 + x0 + w] + (dx - x0) * rows[:, 2 + x0:2 + x0 + w]
    out = out.reshape(h * factor, w * factor, 2)
    rays_cam = np.concatenate([out, np.ones(out.shape[:2] + (1,))], axis=2)
    return (rays_cam @ cam.R).astype(np.float32)


@dataclass(frozen=True)
class BoardTexture:
    """The printed board: ``albedo`` (h, w) float32 including the white margin, ``px_per_m`` its
    resolution, ``margin_m`` the margin (the pattern's origin is at texel (margin·px_per_m − 0.5)·(1, 1))."""

    albedo: np.ndarray
    px_per_m: float
    margin_m: float


def board_texture(spec: BoardSpec, px_per_square: int = 160) -> BoardTexture:
    """The board's printed image with a white margin of half a square, as albedo (see :class:`BoardTexture`)."""
    pattern = board_image(spec, px_per_square)
    pad = px_per_square // 2
    image = cv2.copyMakeBorder(pattern, pad, pad, pad, pad, cv2.BORDER_CONSTANT, value=255)
    albedo = (BLACK + (WHITE - BLACK) * image.astype(np.float32) / 255.0).astype(np.float32)
    return BoardTexture(albedo, px_per_square / spec.square_m, pad * spec.square_m / px_per_square)


def _roi(cam: Camera, outline_world: np.ndarray) -> tuple[int, int, int, int]:
    """Pixel box (r0, r1, c0, c1) around the projected board outline (N, 3) world m; the whole image when
    part of the outline lies far outside the field of view, where the distortion polynomial may fold back."""
    pts = cam.world_to_camera(outline_world)
    corners = np.array([[0, 0], [cam.width - 1, 0], [0, cam.height - 1], [cam.width - 1, cam.height - 1]], float)
    r_image = np.linalg.norm(cv2.undistortPoints(corners.reshape(-1, 1, 2), cam.K, cam.dist).reshape(-1, 2), axis=1)
    if np.any(np.linalg.norm(pts[:, :2] / pts[:, 2:], axis=1) > 1.3 * r_image.max()):
        return 0, cam.height, 0, cam.width
    px = cam.project(outline_world)
    c0, r0 = np.maximum(np.floor(px.min(axis=0)).astype(int) - 3, 0)
    c1, r1 = np.minimum(np.ceil(px.max(axis=0)).astype(int) + 4, [cam.width, cam.height])
    return int(r0), int(r1), int(c0), int(c1)


def render_board_view(view: CameraView, sub_rays: np.ndarray, factor: int, texture: BoardTexture, spec: BoardSpec,
                      world_from_board: np.ndarray, light_m: np.ndarray) -> np.ndarray:
    """Linear radiance (H, W, 3) float32 of one camera seeing the room and the board at ``world_from_board``.

    sub_rays: (f·H, f·W, 3) world rays of the sub-pixels (:func:`subpixel_rays`); ``light_m`` (3,) the
    point light (world m). Each pixel averages its f² sub-pixel rays' board radiance, weighted by the share of
    them that hit the board before the room.
    """
    cam = view.camera
    image = view.room_radiance.copy()
    R, origin = world_from_board[:3, :3], world_from_board[:3, 3]
    r0, r1, c0, c1 = _roi(cam, _outline(spec) @ R.T + origin)
    if c0 >= c1 or r0 >= r1:
        return image
    rays = sub_rays[r0 * factor:r1 * factor, c0 * factor:c1 * factor].astype(np.float64)
    normal = R[:, 2]
    centre = cam.center_world
    with np.errstate(divide="ignore", invalid="ignore"):
        t = ((origin - centre) @ normal) / (rays @ normal)
    hit = centre + t[..., None] * rays
    local = (hit - origin) @ R[:, :2]  # (h, w, 2) board x, y in metres
    w_m, h_m = spec.size_m
    m = texture.margin_m
    room = np.repeat(np.repeat(view.room_depth_m[r0:r1, c0:c1], factor, 0), factor, 1)
    on = (np.isfinite(t) & (t > 0) & (local[..., 0] >= -m) & (local[..., 0] <= w_m + m) & (local[..., 1] >= -m)
          & (local[..., 1] <= h_m + m) & (t <= room + 0.02))
    tex = ((local + m) * texture.px_per_m - 0.5).astype(np.float32)
    albedo = cv2.remap(texture.albedo, tex[..., 0], tex[..., 1], cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
    board_centre = R @ np.array([w_m / 2, h_m / 2, 0.0]) + origin
    to_light = light_m - board_centre
    cos = max(0.0, float(-normal @ to_light) / float(np.linalg.norm(to_light)))
    shade = 0.55 + 0.40 * cos
    h, w = r1 - r0, c1 - c0
    weight = on.astype(np.float32).reshape(h, factor, w, factor).mean(axis=(1, 3))
    board = (np.where(on, albedo, 0.0).reshape(h, factor, w, factor).mean(axis=(1, 3)) * shade).astype(np.float32)
    vignette = view.vignette[r0:r1, c0:c1]
    patch = image[r0:r1, c0:c1]
    image[r0:r1, c0:c1] = patch * (1 - weight)[..., None] + (board * vignette)[..., None]
    return image


def synthesize_boards(opts: BoardSynthOptions) -> SynthResult:
    """Render the board sequence described by ``opts`` into ``opts.output`` (module docstring)."""
    _check(opts)
    spec = parse_board(opts.board)
    if Path(opts.output).exists() and not opts.overwrite:
        raise InputError(f"{opts.output}: already exists (use --overwrite to replace it)")
    rig = board_rig(opts)
    rng = np.random.default_rng([opts.seed, 7])
    poses = []
    floor = floor_pose(rig, spec) if opts.floor else None
    if floor is not None:
        poses.append(floor)
    while len(poses) < opts.poses:
        poses.append(random_pose(rig, spec, rng, near_m=opts.near_m, far_m=opts.far_m,
                                 max_tilt_deg=opts.max_tilt_deg, min_inside=opts.min_inside))
    tmp = prepare_output(opts)
    try:
        seconds = _write(opts, tmp, rig, spec, poses, floor is not None)
        commit_output(tmp, Path(opts.output))
    except BaseException:
        import shutil

        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return SynthResult(Path(opts.output), len(poses), seconds)


def _write(opts: BoardSynthOptions, tmp: Path, rig: Rig, spec: BoardSpec, poses: list[np.ndarray],
           has_floor: bool) -> float:
    write_rig_yaml(tmp / "truth_rig.yaml", rig)
    cam0 = rig.cameras[0]
    ahead = cam0.R[2] * np.array([1.0, 1.0, 0.0])
    ahead = ahead / np.linalg.norm(ahead) if np.linalg.norm(ahead) > 1e-6 else np.array([0.0, 1.0, 0.0])
    far = cam0.center_world + (opts.far_m + 1.0) * ahead
    room = room_for(cam0, far[None], seed=opts.seed)  # the wall 2 m behind the farthest board depth + 1 m
    texture = board_texture(spec)
    start = time.perf_counter()
    with Progress("synth boards", total=len(rig.cameras) * len(poses), quiet=opts.quiet) as progress:
        for k, cam in enumerate(rig.cameras):
            (tmp / cam.name).mkdir()
            view = render_room(cam, room, 3.5)
            sub_rays = subpixel_rays(view, opts.supersample)
            for f, pose in enumerate(poses):
                radiance = render_board_view(view, sub_rays, opts.supersample, texture, spec, pose, room.light_m)
                image = expose(radiance, np.random.default_rng([opts.seed, 1, f, k]), exposure=opts.exposure,
                               noise=opts.noise)
                name = f"{f:06d}.{opts.image_format}"
                (tmp / cam.name / name).write_bytes(encode_image(image, opts.image_format, opts.jpeg_quality))
                progress.step()
    seconds = (time.perf_counter() - start) / max(len(poses), 1)
    truth = {"format": "strider-synth-board", "version": 1, "board": spec.text(), "seed": opts.seed,
             "floor_frame": 0 if has_floor else None, "cameras": list(rig.names),
             "frames": [{"frame": f, "world_from_board": np.round(p, 12).tolist()} for f, p in enumerate(poses)]}
    (tmp / "truth_boards.json").write_text(json.dumps(truth, indent=1) + "\n", encoding="utf-8")
    return seconds


def run_board(args) -> int:
    """``strider synth --board SPEC -o DIR``: the options of :mod:`app.cmd_synth` that apply to boards."""
    if args.board is None:
        raise InputError("CLIP.bvh: a mocap clip is required (or --board SPEC for a calibration-board sequence)")
    if args.clip is not None:
        raise InputError(f"{args.clip}: --board renders a board sequence, not a clip; give one or the other")
    opts = BoardSynthOptions(
        board=args.board, output=args.output, poses=args.poses, seed=args.seed, rig_yaml=args.rig_yaml, fps=args.fps,
        exposure=args.exposure, noise=args.noise, image_format=args.format, jpeg_quality=args.jpeg_quality,
        width=args.size[0], height=args.size[1], hfov_deg=args.hfov, baseline_m=args.baseline,
        camera_height_m=args.camera_height, overwrite=args.overwrite, quiet=args.quiet)
    result = synthesize_boards(opts)
    if not args.quiet:
        print(f"synth: {result.frames} board poses → {result.output} ({result.seconds_per_frame:.2f} s/pose)")
    return 0

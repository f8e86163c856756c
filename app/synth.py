"""``strider synth``: a synthetic trinocular sequence with ground truth, in the input-folder layout.

A mocap clip poses the soft-object body (:mod:`tracking.body`), or with ``body_model="capsules"`` a body
built differently on the same skeleton (:mod:`app.synth_capsule_body`: the tracker off its own model); the
motion is resampled to the camera rate, optionally blended into a second clip, and placed so that the
person crosses in front of the rig (:mod:`app.synth_motion`); three cameras of a Digiclops-like rig render
it in a textured room (:mod:`app.synth_scene`, :mod:`app.synth_texture`). Output folder (the input-folder contract)::

    DIR/rig.yaml                    fps and cameras (stereo.rig.write_rig_yaml), camera 0 the reference
    DIR/<camera>/000000.jpg …       one image per frame and camera (JPEG, quality ≥ 90, or PNG)
    DIR/background/<camera>.png     the empty room (as the mean of many frames: a quarter of the noise)
    DIR/truth/joints.csv, poses.bvh, body.json, meta.json   (see app.synth_truth)

Everything is written into a hidden temporary folder beside DIR and renamed at the end, so an interrupted
run leaves no half-written DIR. The same options give the same bytes: every random draw is seeded (sensor
noise by (seed, frame, camera), textures by the texture seed) and no file holds a time stamp.
"""

from __future__ import annotations

import hashlib
import json
import logging
import math
import os
import shutil
import tempfile
import time
from dataclasses import dataclass, replace
from pathlib import Path

import cv2
import numpy as np

from app.progress import Progress
from app.synth_blur import carried_skin, joint_frames, joint_frames_at, part_joints, shutter_instants
from app.synth_capsule_body import CapsuleBody
from app.synth_motion import Clip, SynthMotion, load_clip, place_motion, shape_path, synth_motion
from app.synth_scene import (
    CameraView,
    Room,
    body_scene,
    cast_body,
    digiclops_rig,
    expose,
    render_room,
    room_for,
    shade_body,
    shadow_mask,
    skin_albedo,
)
from app.synth_truth import joints_csv_text, write_json
from stereo.errors import InputError
from stereo.rig import Rig, read_rig_yaml, write_rig_yaml
from tracking.body import BodyModel, BodyShape
from tracking.bvh import read_bvh, write_bvh
from tracking.proportions import sole_heights
from tracking.skeleton import forward_kinematics

log = logging.getLogger(__name__)
MOTION_BLUR_SAMPLES = 8  # renders averaged over the open shutter (--motion-blur)

FORMAT_VERSION = 1
BODY_MODELS = ("soft", "capsules")


@dataclass(frozen=True)
class SynthOptions:
    """Everything that defines a synthetic sequence (lengths in metres, angles in degrees)."""

    clip: Path
    output: Path
    fps: float | None = None  # None: the rig file's, else 14
    frames: int | None = None  # None: as many as the clip(s) allow
    start_s: float = 0.0
    distance_m: float = 3.5
    heading_deg: float = -30.0
    turn_deg: float = 0.0  # the track bends into an arc turning by this much over the sequence
    treadmill: bool = False  # the person walks in place (mean horizontal velocity removed)
    seed: int = 0
    texture_seed: int | None = None  # None: the seed
    texture_contrast: float = 1.0  # the body texture's contrast (app.synth_texture.body_albedo; 0: plain)
    height_m: float | None = None  # body height (skin, rest pose); None: the clip subject's
    body_shape: Path | None = None  # JSON file of BodyShape parameters (missing ones take the defaults)
    body_model: str = "soft"  # "soft": the tracker's soft-object body; "capsules": app.synth_capsule_body
    rig_yaml: Path | None = None
    camera_height_m: float = 1.3
    baseline_m: float = 0.10
    width: int = 640
    height: int = 480
    hfov_deg: float = 60.0
    blend: Path | None = None
    blend_at: int | None = None
    blend_frames: int = 6
    exposure: float = 1.3
    noise: float = 1.0
    motion_blur: float = 0.0  # the shutter's open time, a fraction of the frame interval (app.synth_blur)
    shadows: bool = False  # the body casts its shadow on the room (app.synth_scene.shadow_mask)
    light_m: tuple[float, float, float] | None = None  # the point light (world m); None: behind the rig
    image_format: str = "jpg"
    jpeg_quality: int = 92
    voxel_m: float = 0.01
    overwrite: bool = False
    quiet: bool = False


@dataclass(frozen=True)
class SynthResult:
    """What :func:`synthesize` made: the folder, its frame count and the mean render time per frame (s)."""

    output: Path
    frames: int
    seconds_per_frame: float


def _check(opts: SynthOptions) -> None:
    """InputError naming the option for values that cannot work."""
    checks = [
        (opts.fps is None or (math.isfinite(opts.fps) and opts.fps > 0), "--fps", "a positive rate", opts.fps),
        (opts.frames is None or opts.frames >= 1, "--frames", "at least 1", opts.frames),
        (opts.seed >= 0, "--seed", "an integer ≥ 0", opts.seed),
        (opts.texture_seed is None or opts.texture_seed >= 0, "--texture-seed", "an integer ≥ 0", opts.texture_seed),
        (math.isfinite(opts.start_s) and opts.start_s >= 0, "--start", "seconds ≥ 0", opts.start_s),
        (0.5 <= opts.distance_m <= 30, "--distance", "0.5 to 30 m", opts.distance_m),
        (opts.height_m is None or 0.8 <= opts.height_m <= 2.5, "--height", "0.8 to 2.5 m", opts.height_m),
        (0.2 <= opts.camera_height_m <= 5, "--camera-height", "0.2 to 5 m", opts.camera_height_m),
        (0.01 <= opts.baseline_m <= 1.0, "--baseline", "0.01 to 1 m", opts.baseline_m),
        (16 <= opts.width <= 8192 and 16 <= opts.height <= 8192, "--size", "16 to 8192 px", (opts.width, opts.height)),
        (10 <= opts.hfov_deg <= 150, "--hfov", "10 to 150 degrees", opts.hfov_deg),
        (0 < opts.exposure <= 4, "--exposure", "a factor in (0, 4]", opts.exposure),
        (0 <= opts.motion_blur <= 1, "--motion-blur", "a fraction of the frame interval in [0, 1]", opts.motion_blur),
        (0 <= opts.texture_contrast <= 1, "--texture-contrast", "a factor in [0, 1]", opts.texture_contrast),
        (0 <= opts.noise <= 20, "--noise", "a factor in [0, 20]", opts.noise),
        (opts.image_format in ("jpg", "png"), "--format", "jpg or png", opts.image_format),
        (1 <= opts.jpeg_quality <= 100, "--jpeg-quality", "1 to 100", opts.jpeg_quality),
        (0.004 <= opts.voxel_m <= 0.05, "--voxel", "0.004 to 0.05 m", opts.voxel_m),
        (opts.blend is None or opts.blend_at is not None, "--blend-at", "a frame index with --blend", opts.blend_at),
        (opts.blend is not None or opts.blend_at is None, "--blend-at", "only with --blend", opts.blend_at),
        (opts.blend_frames >= 1, "--blend-frames", "at least 1", opts.blend_frames),
        (math.isfinite(opts.turn_deg) and abs(opts.turn_deg) <= 360, "--turn", "-360 to 360 degrees", opts.turn_deg),
        (opts.body_model in BODY_MODELS, "--body-model", " or ".join(BODY_MODELS), opts.body_model),
    ]
    for ok, name, expected, found in checks:
        if not ok:
            raise InputError(f"{name}: expected {expected}, found {found}")
    if opts.body_shape is not None and opts.body_model != "soft":
        raise InputError(f"--body-shape: sets the soft body's girths, so only with --body-model soft "
                         f"(found --body-model {opts.body_model})")


def _body_shape(path: Path | None) -> BodyShape:
    """The body's girths: the defaults, or those of a JSON file of ``BodyShape`` parameters."""
    if path is None:
        return BodyShape.default()
    try:
        data = json.loads(Path(path).read_text(encoding="utf-8"))
    except FileNotFoundError as e:
        raise InputError(f"{path}: no such body-shape file (--body-shape)") from e
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as e:
        raise InputError(f"{path}: not a readable JSON file of body-shape parameters ({e})") from e
    if isinstance(data, dict) and "shape" in data and isinstance(data["shape"], dict):
        data = data["shape"]  # a truth/body.json of another sequence
    try:
        return BodyShape.from_dict(data)
    except InputError as e:
        raise InputError(f"{path}: {e}") from e


def _file_digest(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()[:16]


def _rig(opts: SynthOptions) -> Rig:
    if opts.rig_yaml is not None:
        rig = read_rig_yaml(opts.rig_yaml)
        return Rig(rig.cameras, float(opts.fps or rig.fps))
    return digiclops_rig(fps=float(opts.fps or 14.0), width=opts.width, height=opts.height, hfov_deg=opts.hfov_deg,
                         baseline_m=opts.baseline_m, camera_height_m=opts.camera_height_m,
                         look_distance_m=opts.distance_m)


def rest_skin_height(skeleton, shape: BodyShape) -> float:
    """Height (m) of the skin in the rest pose, soles to crown."""
    model = BodyModel(skeleton, shape)
    skin = model.skin_mesh(np.zeros(6), np.zeros((skeleton.n_joints, 3)), voxel_m=0.01)
    return float(np.ptp(skin.vertices[:, 2]))


def _rest_height(skeleton, shape: BodyShape, body_model: str) -> float:
    """Rest-pose skin height (m) of the body model that is rendered."""
    if body_model == "capsules":
        return CapsuleBody(skeleton).rest_height()
    return rest_skin_height(skeleton, shape)


def _load_clips(opts: SynthOptions, shape: BodyShape) -> tuple[Clip, Clip | None, float]:
    """The clip(s), scaled to the body height asked for, and the scale factor."""
    scale = 1.0
    if opts.height_m is not None:
        natural = _rest_height(read_bvh(opts.clip).skeleton, shape, opts.body_model)
        scale = opts.height_m / natural
    a = load_clip(opts.clip, scale=scale)
    b = load_clip(opts.blend, scale=scale) if opts.blend is not None else None
    return a, b, scale


def prepare_output(opts) -> Path:
    """A temporary folder beside ``opts.output`` to write the sequence into (:func:`commit_output` renames
    it); refuses an existing output unless ``opts.overwrite``. Also used by :mod:`app.synth_board`."""
    out = Path(opts.output)
    if out.exists() and not opts.overwrite:
        raise InputError(f"{out}: already exists (use --overwrite to replace it)")
    if out.exists() and not out.is_dir():
        raise InputError(f"{out}: exists and is not a folder")
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{out.name}.partial-", dir=out.parent))
    umask = os.umask(0)
    os.umask(umask)
    os.chmod(tmp, 0o777 & ~umask)  # mkdtemp makes it private; the result should look like any folder
    return tmp


def commit_output(tmp: Path, out: Path) -> None:
    """Rename the finished temporary folder to ``out`` (replacing an old one only now)."""
    old = None
    if out.exists():
        old = Path(tempfile.mkdtemp(prefix=f".{out.name}.old-", dir=out.parent))
        os.replace(out, old / out.name)
    os.replace(tmp, out)
    if old is not None:
        shutil.rmtree(old, ignore_errors=True)


def encode_image(image_rgb: np.ndarray, fmt: str, quality: int) -> bytes:
    """An RGB uint8 image as JPEG (``quality``) or PNG bytes."""
    bgr = cv2.cvtColor(image_rgb, cv2.COLOR_RGB2BGR)
    if fmt == "jpg":
        ok, buf = cv2.imencode(".jpg", bgr, [cv2.IMWRITE_JPEG_QUALITY, int(quality)])
    else:
        ok, buf = cv2.imencode(".png", bgr, [cv2.IMWRITE_PNG_COMPRESSION, 6])
    if not ok:  # pragma: no cover - OpenCV refuses only on bugs
        raise RuntimeError(f"cv2.imencode failed for {fmt}")
    return buf.tobytes()


def render_frame(views: list[CameraView], room: Room, skin, albedo: np.ndarray, reference_m: float,
                 shadows: bool = False) -> list[np.ndarray]:
    """Linear radiance (H, W, 3) float32 of each camera for one posed skin (before the sensor); ``shadows``:
    the room keeps only its ambient light where the body hides the light (:func:`shadow_mask`)."""
    scene = body_scene(skin.vertices, skin.triangles)
    images = []
    for view in views:
        hits = cast_body(view.camera, view.rays, scene, skin.vertices, skin.triangles, skin.vertex_part,
                         view.room_depth_m)
        img = view.room_radiance.copy()
        if shadows:
            dark = shadow_mask(view, room, scene)
            img[dark] = view.room_ambient[dark]
        if hits.rows.size:
            rad = shade_body(hits, view.camera, view.rays, skin.triangles, skin.normals, albedo, room, reference_m)
            img[hits.rows, hits.cols] = (rad * view.vignette[hits.rows, hits.cols, None]).astype(np.float32)
        images.append(img)
    return images


def stand_on_floor(motion, shape: BodyShape, body_model: str = "soft"):
    """The motion raised or lowered so the body's soles touch the floor z = 0 in stance.

    Mocap heights are those of the markers' skeleton, whose ankle height differs from the soft body's feet,
    so a body posed "as captured" floats or sinks by centimetres. The shift is minus the mean sole height
    (lowest point of the foot ellipsoids, :func:`tracking.proportions.sole_heights`) over the third of the
    frames where it is lowest — the stance frames, in walking and running alike. With ``body_model
    "capsules"`` the soles are those of the capsule body's foot boxes (:meth:`CapsuleBody.sole_heights`).
    """
    if body_model == "capsules":
        soles = CapsuleBody(motion.skeleton).sole_heights(motion.global_poses(), motion.rotations)
    else:
        soles = sole_heights(BodyModel(motion.skeleton, shape), motion.global_poses(), motion.rotations)
    lowest = np.sort(soles)[: max(1, len(soles) // 3)]
    root = motion.root_positions.copy()
    root[:, 2] -= float(np.mean(lowest))
    return replace(motion, root_positions=root)


def synthesize(opts: SynthOptions) -> SynthResult:
    """Render the sequence described by ``opts`` into ``opts.output`` (module docstring)."""
    _check(opts)
    for path, name in ((opts.clip, "CLIP"), (opts.blend, "--blend")):
        if path is not None and not Path(path).is_file():
            raise InputError(f"{path}: no such BVH file ({name})")
    if Path(opts.output).exists() and not opts.overwrite:
        raise InputError(f"{opts.output}: already exists (use --overwrite to replace it)")
    texture_seed = opts.seed if opts.texture_seed is None else opts.texture_seed
    shape = _body_shape(opts.body_shape)
    rig = _rig(opts)
    a, b, scale = _load_clips(opts, shape)
    seq = synth_motion(a, fps=rig.fps, frames=opts.frames, start_s=opts.start_s, other=b, blend_at=opts.blend_at,
                       blend_frames=opts.blend_frames)
    shaped = shape_path(seq.motion, turn_deg=opts.turn_deg, treadmill=opts.treadmill)
    placed, placement = place_motion(shaped, rig.cameras[0], distance_m=opts.distance_m,
                                     heading_deg=opts.heading_deg)
    placed = stand_on_floor(placed, shape, opts.body_model)
    tmp = prepare_output(opts)
    try:
        seconds = _write_sequence(opts, tmp, rig, seq, placed, placement, shape, scale, texture_seed, a, b)
        commit_output(tmp, Path(opts.output))
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return SynthResult(Path(opts.output), placed.n_frames, seconds)


def _write_sequence(opts, tmp: Path, rig: Rig, seq: SynthMotion, placed, placement, shape: BodyShape, scale: float,
                    texture_seed: int, a: Clip, b: Clip | None) -> float:
    """Write every file of the sequence into ``tmp``; returns the mean seconds per rendered frame."""
    truth = tmp / "truth"
    truth.mkdir()
    write_bvh(truth / "poses.bvh", placed)
    motion = read_bvh(truth / "poses.bvh")  # render exactly what the truth file says (rounded to its digits)
    write_rig_yaml(tmp / "rig.yaml", rig)
    model = CapsuleBody(motion.skeleton) if opts.body_model == "capsules" else BodyModel(motion.skeleton, shape)
    room = room_for(rig.cameras[0], motion.root_positions, seed=texture_seed, light_m=opts.light_m)
    reference_m = opts.distance_m
    views = [render_room(cam, room, reference_m) for cam in rig.cameras]
    (tmp / "background").mkdir()
    for k, view in enumerate(views):
        (tmp / view.camera.name).mkdir()
        rng = np.random.default_rng([opts.seed, 0, k])
        bg = expose(view.room_radiance, rng, exposure=opts.exposure, noise=opts.noise / 4)
        (tmp / "background" / f"{view.camera.name}.png").write_bytes(encode_image(bg, "png", 0))
    poses = motion.global_poses()
    in_view = joints_in_view(motion, rig)
    if np.any(in_view < 1.0):
        log.warning("the person is partly out of view of %s in %d of %d frames (see truth/meta.json in_view)",
                    rig.cameras[0].name, int(np.sum(in_view < 1.0)), motion.n_frames)
    if opts.motion_blur > 0:
        bones, quaternions, positions = joint_frames(motion.skeleton, poses, motion.rotations)
        carriers = part_joints(motion.skeleton, model.part_names)
    start = time.perf_counter()
    with Progress("synth", total=motion.n_frames, quiet=opts.quiet) as progress:
        for f in range(motion.n_frames):
            skin = model.skin_mesh(poses[f], motion.rotations[f], voxel_m=opts.voxel_m)
            albedo = skin_albedo(skin, model.part_names, texture_seed, opts.texture_contrast)
            if opts.motion_blur > 0:  # the mean of renders over the open shutter (app.synth_blur)
                here = bones[f], positions[f]
                instants = shutter_instants(f, motion.n_frames, opts.motion_blur, MOTION_BLUR_SAMPLES)
                renders = [render_frame(views, room, carried_skin(skin, carriers, here,
                                                                  joint_frames_at(quaternions, positions, s)),
                                        albedo, reference_m, opts.shadows) for s in instants]
                radiances = [np.mean(images, axis=0, dtype=np.float32) for images in zip(*renders, strict=True)]
            else:
                radiances = render_frame(views, room, skin, albedo, reference_m, opts.shadows)
            for k, (view, radiance) in enumerate(zip(views, radiances, strict=True)):
                rng = np.random.default_rng([opts.seed, 1, f, k])
                image = expose(radiance, rng, exposure=opts.exposure, noise=opts.noise)
                name = f"{f:06d}.{opts.image_format}"
                (tmp / view.camera.name / name).write_bytes(encode_image(image, opts.image_format, opts.jpeg_quality))
            progress.step()
    seconds = (time.perf_counter() - start) / max(motion.n_frames, 1)
    (truth / "joints.csv").write_text(joints_csv_text(motion), encoding="utf-8")
    height_m = _rest_height(motion.skeleton, shape, opts.body_model)
    if opts.body_model == "capsules":  # no "shape": this skin is not a BodyModel's
        body = {"model": "app.synth_capsule_body.CapsuleBody", "body_model": "capsules", "skeleton": "poses.bvh",
                "capsules": model.to_dict()}
    else:  # unchanged from before --body-model (the same bytes)
        body = {"model": "tracking.body.BodyModel", "skeleton": "poses.bvh", "shape": shape.to_dict()}
    write_json(truth / "body.json", {
        **body, "voxel_m": opts.voxel_m, "height_m": round(height_m, 4), "skeleton_scale": round(scale, 6),
        "texture_seed": texture_seed,
    })
    write_json(truth / "meta.json", _meta(opts, rig, seq, placement, texture_seed, height_m, scale, a, b, room,
                                          in_view))
    return seconds


def joints_in_view(motion, rig: Rig, margin_px: float = 2.0) -> np.ndarray:
    """(F,) fraction of the skeleton's joints that camera 0 sees inside its image (``margin_px`` from the edge)."""
    _, positions = forward_kinematics(motion.skeleton, motion.global_poses(), motion.rotations)
    cam = rig.cameras[0]
    pts = positions.reshape(-1, 3)
    px = cam.project(pts)
    ahead = cam.world_to_camera(pts)[:, 2] > 0.1
    inside = ahead & (px[:, 0] >= margin_px) & (px[:, 0] <= cam.width - 1 - margin_px) & \
        (px[:, 1] >= margin_px) & (px[:, 1] <= cam.height - 1 - margin_px)
    return inside.reshape(positions.shape[:2]).mean(axis=1)


def _clip_info(clip: Clip) -> dict:
    return {"path": Path(clip.path).as_posix(), "sha256_16": _file_digest(Path(clip.path)), "activity": clip.activity,
            "skipped_frames": clip.skipped, "duration_s": round(clip.duration_s, 4)}


def _r(x: float, nd: int = 6) -> float | None:
    return None if x is None or not math.isfinite(x) else round(float(x), nd) + 0.0  # + 0.0: no "-0.0"


def _meta(opts: SynthOptions, rig: Rig, seq: SynthMotion, placement, texture_seed: int, height_m: float,
          scale: float, a: Clip, b: Clip | None, room: Room, in_view: np.ndarray) -> dict:
    n = seq.motion.n_frames
    # options at their defaults are left out, so earlier sequences keep their bytes
    extra = {"body_model": opts.body_model} if opts.body_model != "soft" else {}
    extra |= {"turn_deg": opts.turn_deg} if opts.turn_deg else {}
    extra |= {"treadmill": True} if opts.treadmill else {}
    return {
        "format": "strider-synth", "version": FORMAT_VERSION,
        "clip": _clip_info(a),
        "blend": None if b is None else {**_clip_info(b), "at_frame": opts.blend_at, "frames": opts.blend_frames},
        "seed": opts.seed, "texture_seed": texture_seed, "texture_contrast": opts.texture_contrast,
        "motion_blur": opts.motion_blur,
        "fps": rig.fps, "frames": n, "start_s": opts.start_s,
        "distance_m": opts.distance_m, "heading_deg": opts.heading_deg,
        "body_height_m": round(height_m, 4), "skeleton_scale": round(scale, 6),
        "placement": {"yaw_deg": _r(math.degrees(placement.yaw_rad), 4),
                      "shift_m": [_r(v) for v in placement.shift_m], "target_m": [_r(v) for v in placement.target_m]},
        "rig": "rig.yaml" if opts.rig_yaml is None else Path(opts.rig_yaml).as_posix(),
        "cameras": list(rig.names),
        "room": {"wall_point_m": [_r(v) for v in room.wall_point_m], "wall_normal": [_r(v) for v in room.wall_normal],
                 "light_m": [_r(v) for v in room.light_m], "floor_z_m": 0.0, "shadows": bool(opts.shadows)},
        "render": {"image_format": opts.image_format, "jpeg_quality": opts.jpeg_quality, "exposure": opts.exposure,
                   "noise": opts.noise, "voxel_m": opts.voxel_m},
        "time_s": [_r(i / rig.fps) for i in range(n)],
        "activity": list(seq.activity),
        "blend_weight": [_r(w, 4) for w in seq.weights],
        "phase": [_r(p, 4) for p in seq.phase],
        "clip_time_s": [[_r(t, 4) for t in row] for row in seq.clip_times_s],
        "in_view": [_r(v, 3) for v in in_view],
        **extra,
    }

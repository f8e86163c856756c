"""What a rendered video shows, gathered once: the poses, the clouds, captions and camera 0's images.

A :class:`RenderSequence` comes either from a :class:`~tracking.tracker.Track` in memory (`strider track`
renders straight after tracking, without re-reading its files) or from an output folder
(:func:`read_output_folder`, for `strider render OUT`): ``poses.bvh`` (skeleton and poses, required),
``track.json`` (fps, captions and the input folder, optional) and ``clouds/*.ply`` (optional).

Camera 0 comes from the input folder (``DIR/rig.yaml`` and ``DIR/<camera 0>/`` images, sorted by name),
read through :mod:`stereo.frames`, the one reader of that layout.
Its images are undistorted (so the renderer's pinhole camera fits them) and resized to the view:
:class:`Backdrop`. Clouds and images are read one frame at a time, so memory stays flat with length.
"""

from __future__ import annotations

import json
import logging
import os
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from stereo.errors import InputError
from stereo.rig import Camera
from tracking.skeleton import Skeleton, forward_kinematics

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class RenderSequence:
    """T frames of a tracked person, J joints.

    times_s (T,) s; global_poses (T, 6) (m, rad); joint_angles (T, J, 3) rad; joints (T, J, 3) world m;
    fps: frames per second of the sequence.
    clouds: per frame an (N, 3) world-m array or a PLY path, or None; captions: per frame lines of text;
    camera0 and images0: camera 0 of the rig and its T image paths, or None.
    """

    skeleton: Skeleton
    times_s: np.ndarray
    global_poses: np.ndarray
    joint_angles: np.ndarray
    joints: np.ndarray
    fps: float
    clouds: tuple[np.ndarray | Path, ...] | None
    captions: tuple[tuple[str, ...], ...]
    camera0: Camera | None = None
    images0: tuple[Path, ...] | None = None

    @property
    def n_frames(self) -> int:
        return len(self.times_s)

    def cloud(self, t: int) -> np.ndarray | None:
        """Frame t's cloud (N, 3) float32 world m, or None."""
        if self.clouds is None:
            return None
        item = self.clouds[t]
        if isinstance(item, Path):
            return read_cloud_ply(item)
        return np.asarray(item, dtype=np.float32).reshape(-1, 3)


def poses_sequence(skeleton: Skeleton, times_s: np.ndarray, global_poses: np.ndarray, joint_angles: np.ndarray,
                   **fields) -> RenderSequence:
    """A sequence from poses (joints by forward kinematics); ``fields``: the other fields."""
    _, joints = forward_kinematics(skeleton, global_poses, joint_angles)
    fields.setdefault("captions", tuple((f"frame {t}", f"{s:.2f} s") for t, s in enumerate(times_s)))
    fields.setdefault("clouds", None)
    if "fps" not in fields:
        fields["fps"] = float(1.0 / np.median(np.diff(times_s))) if len(times_s) > 1 else 30.0
    return RenderSequence(skeleton, np.asarray(times_s, float), np.asarray(global_poses, float),
                          np.asarray(joint_angles, float), joints,
                          **fields)


def caption(t: int, time_s: float, frame: dict) -> tuple[str, ...]:
    """Lines of text for frame t from a track.json frame record (phase, activity, residual, points, flags)."""
    lines = [f"frame {t}  {time_s:.2f} s"]
    if frame.get("activity") is not None and frame.get("phase") is not None:
        lines.append(f"{frame['activity']}  phase {frame['phase']:.2f}")
    if frame.get("residual_rms") is not None:
        lines.append(f"residual {frame['residual_rms']:.3f}")
    if "points_used" in frame:
        lines.append(f"points {frame.get('points_attached', 0)}/{frame['points_used']}")
    if frame.get("flags"):
        lines.append("flags: " + ", ".join(frame["flags"]))
    return tuple(lines)


def sequence_from_track(track, clouds: list[np.ndarray] | None = None, *,
                        input_dir: str | os.PathLike[str] | None = None, fps: float | None = None) -> RenderSequence:
    """A sequence from a :class:`~tracking.tracker.Track` (and its clouds, T × (N_t, 3) world m)."""
    if clouds is not None and len(clouds) != track.n_frames:
        raise ValueError(f"{len(clouds)} clouds for {track.n_frames} frames")
    captions = tuple(caption(t, float(track.times_s[t]), {
        "phase": float(track.phases[t]), "activity": track.activity[t],
        "residual_rms": float(track.residual_rms[t]), "points_used": int(track.points_used[t]),
        "points_attached": int(track.points_attached[t]), "flags": list(track.flags[t])})
        for t in range(track.n_frames))
    camera0, images0 = camera0_images(input_dir, track.n_frames) if input_dir is not None else (None, None)
    extra = {} if fps is None else {"fps": fps}
    return poses_sequence(track.skeleton, track.times_s, track.global_poses, track.joint_angles,
                          clouds=None if clouds is None else tuple(clouds), captions=captions,
                          camera0=camera0, images0=images0, **extra)


def read_output_folder(out_dir: str | os.PathLike[str], *,
                       input_dir: str | os.PathLike[str] | None = None) -> RenderSequence:
    """A sequence from an output folder of `strider track` (see module docstring).

    input_dir: the input folder for camera 0; by default the one recorded in track.json, if it still exists.
    Raises InputError naming the file for a missing folder or poses.bvh, a bad track.json, or clouds/ or
    image counts that do not match the poses.
    """
    from tracking.bvh import read_bvh

    out = Path(out_dir)
    if not out.is_dir():
        raise InputError(f"{out}: no such output folder")
    motion = read_bvh(out / "poses.bvh")
    n = motion.n_frames
    doc: dict = {}
    if (out / "track.json").is_file():
        try:
            doc = json.loads((out / "track.json").read_text(encoding="utf-8"))
        except (OSError, UnicodeDecodeError, json.JSONDecodeError) as e:
            raise InputError(f"{out / 'track.json'}: not a readable JSON file ({e})") from e
    fps = float(doc.get("fps") or motion.fps)
    times = np.arange(n) / fps
    frames = doc.get("frames") or []
    if frames and len(frames) != n:
        raise InputError(f"{out / 'track.json'}: {len(frames)} frames, but poses.bvh has {n}")
    captions = tuple(caption(t, times[t], frames[t] if frames else {}) for t in range(n))
    clouds = None
    if (out / "clouds").is_dir():
        clouds = tuple(sorted((out / "clouds").glob("*.ply")))
        if len(clouds) != n:
            raise InputError(f"{out / 'clouds'}: {len(clouds)} PLY files, but poses.bvh has {n} frames")
    camera0 = images0 = None
    if input_dir is not None:
        camera0, images0 = camera0_images(input_dir, n)
    elif doc.get("input"):
        recorded = Path(doc["input"])
        for candidate in (recorded, out.parent / recorded):
            if (candidate / "rig.yaml").is_file():
                camera0, images0 = camera0_images(candidate, n)
                break
        else:
            log.warning("%s: the input folder %s recorded in track.json is gone; no camera 0 view", out, recorded)
    return poses_sequence(motion.skeleton, times, motion.global_poses(), motion.rotations, fps=fps,
                          clouds=clouds, captions=captions, camera0=camera0, images0=images0)


def camera0_images(input_dir: str | os.PathLike[str], n_frames: int) -> tuple[Camera, tuple[Path, ...]]:
    """Camera 0 of an input folder (checked by :func:`stereo.frames.open_input_folder`) and its first
    ``n_frames`` images; InputError when the folder is bad or holds fewer images than the track frames."""
    from stereo.frames import open_input_folder

    folder = open_input_folder(input_dir)
    camera = folder.rig.cameras[0]
    images = folder.image_paths[camera.name]
    if len(images) < n_frames:
        raise InputError(f"{Path(input_dir) / camera.name}: {len(images)} images, but the track has {n_frames} "
                         "frames")
    return camera, images[:n_frames]


def read_cloud_ply(path: Path) -> np.ndarray:
    """Points (N, 3) float32 world m of a PLY file; InputError naming the file when unreadable."""
    import open3d as o3d

    if not path.is_file():
        raise InputError(f"{path}: no such PLY file")
    cloud = o3d.io.read_point_cloud(str(path))
    points = np.asarray(cloud.points, dtype=np.float32)
    if not len(points) and path.stat().st_size > 200:
        raise InputError(f"{path}: not a readable PLY point cloud")
    return points


def resized_camera(camera: Camera, width: int, height: int) -> Camera:
    """``camera`` with its image resampled to ``width`` × ``height`` (K scaled), no distortion."""
    sx, sy = width / camera.width, height / camera.height
    K = np.array([[camera.K[0, 0] * sx, camera.K[0, 1] * sx, (camera.K[0, 2] + 0.5) * sx - 0.5],
                  [0, camera.K[1, 1] * sy, (camera.K[1, 2] + 0.5) * sy - 0.5], [0, 0, 1.0]])
    return Camera(camera.name, width, height, K, np.zeros(5), camera.R, camera.t)


class Backdrop:
    """Camera 0's images, undistorted and resized to ``width`` × ``height``: (H, W, 3) uint8 RGB per frame
    (a plain dark grey when there are no images). :attr:`camera` is the matching distortion-free camera."""

    def __init__(self, camera: Camera, images: tuple[Path, ...] | None, width: int, height: int) -> None:
        self.images = images
        self.size = (int(width), int(height))
        K = np.asarray(camera.K, dtype=np.float64)
        self._maps = None
        if np.any(np.asarray(camera.dist) != 0):
            self._maps = cv2.initUndistortRectifyMap(K, np.asarray(camera.dist, float), None, K,
                                                     (camera.width, camera.height), cv2.CV_16SC2)
        self.source = camera
        self.camera = resized_camera(camera, width, height)

    def image(self, t: int) -> np.ndarray:
        """Frame t's image, (H, W, 3) uint8 RGB. InputError naming the file if unreadable or mis-sized."""
        if self.images is None:
            return np.full((self.size[1], self.size[0], 3), 64, np.uint8)
        from stereo.frames import read_image

        bgr = read_image(self.images[t], self.source)
        if self._maps is not None:
            bgr = cv2.remap(bgr, *self._maps, cv2.INTER_LINEAR)
        if bgr.shape[1::-1] != self.size:
            bgr = cv2.resize(bgr, self.size, interpolation=cv2.INTER_AREA)
        return cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)

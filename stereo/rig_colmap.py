"""COLMAP text models as rigs, read and written through pycolmap (dispatch in :mod:`stereo.rig_formats`).

Files: ``cameras.txt``, ``images.txt``, ``points3D.txt``, and ``rigs.txt``/``frames.txt`` (COLMAP ≥ 3.12),
through ``pycolmap.Reconstruction.read_text``/``write_text``.

- Intrinsics map to the camera models PINHOLE (no distortion), OPENCV (k3 = 0) or FULL_OPENCV (k3 ≠ 0,
  k4 = k5 = k6 = 0). COLMAP puts the centre of the top-left pixel at (0.5, 0.5) where OpenCV puts it at
  (0, 0), so ``cx_colmap = cx_opencv + 0.5`` (same for cy).
- Extrinsics are one rig (camera 0 the reference sensor) and one frame whose ``rig_from_world`` is camera
  0's pose; each image is named ``<camera name>/000000.png``, which carries the camera's name.
- COLMAP has no frame rate: we write it as a comment line ``# strider fps: F`` in ``cameras.txt`` (COLMAP
  skips comments) and read it back.
- Foreign models (several frames, no rigs) take, per camera, the image of the first frame that sees all
  cameras, else that camera's first registered image.
"""

from __future__ import annotations

import logging
import os
import shutil
import tempfile
from pathlib import Path

import numpy as np

from stereo.errors import InputError
from stereo.rig import Camera, Rig, validate_rig
from stereo.rig_easymocap import check_names

log = logging.getLogger(__name__)

FPS_COMMENT = "# strider fps:"


# model name → (K, dist) from COLMAP params (principal point still in COLMAP's pixel convention)
def _colmap_intrinsics(model: str, p: np.ndarray, where: str, cam_id: int) -> tuple[np.ndarray, np.ndarray]:
    dist = np.zeros(5)
    if model == "SIMPLE_PINHOLE":
        fx = fy = p[0]
        cx, cy = p[1], p[2]
    elif model == "PINHOLE":
        fx, fy, cx, cy = p[:4]
    elif model in ("SIMPLE_RADIAL", "RADIAL"):
        fx = fy = p[0]
        cx, cy = p[1], p[2]
        dist[0] = p[3]
        if model == "RADIAL":
            dist[1] = p[4]
    elif model in ("OPENCV", "FULL_OPENCV"):
        fx, fy, cx, cy = p[:4]
        dist[:4] = p[4:8]
        if model == "FULL_OPENCV":
            dist[4] = p[8]
            if np.any(p[9:12] != 0):
                raise InputError(f"{where}: camera {cam_id}: FULL_OPENCV with k4..k6 ≠ 0 (rational model) is "
                                 "not supported")
    else:
        raise InputError(f"{where}: camera {cam_id}: camera model {model} is not supported (use PINHOLE, "
                         "SIMPLE_RADIAL, RADIAL, OPENCV or FULL_OPENCV)")
    K = np.array([[fx, 0.0, cx - 0.5], [0.0, fy, cy - 0.5], [0.0, 0.0, 1.0]])
    return K, dist


def _read_reconstruction(folder: Path):
    import pycolmap

    for fname in ("cameras.txt", "images.txt"):
        if not (folder / fname).is_file():
            raise InputError(f"{folder / fname}: no such file (a COLMAP text model needs cameras.txt and "
                             "images.txt)")
    rec = pycolmap.Reconstruction()
    with tempfile.TemporaryDirectory(prefix="strider-colmap-") as tmp:
        src = folder
        if not (folder / "points3D.txt").is_file():  # pycolmap insists on it; we need no points
            src = Path(tmp)
            for fname in ("cameras.txt", "images.txt", "rigs.txt", "frames.txt"):
                if (folder / fname).is_file():
                    shutil.copy(folder / fname, src / fname)
            (src / "points3D.txt").write_text("", encoding="utf-8")
        try:
            rec.read_text(str(src))
        except (ValueError, RuntimeError, IndexError) as e:
            msg = str(e).strip().splitlines()[-1] if str(e).strip() else type(e).__name__
            raise InputError(f"{folder}: not a readable COLMAP text model ({msg})") from e
    return rec


def _stored_fps(cameras_txt: Path) -> float | None:
    for line in cameras_txt.read_text(encoding="utf-8", errors="replace").splitlines():
        if line.startswith(FPS_COMMENT):
            try:
                return float(line[len(FPS_COMMENT):])
            except ValueError as e:
                raise InputError(f"{cameras_txt}: fps comment '{line}' is not a number") from e
    return None


def read_colmap(folder: str | os.PathLike[str], *, fps: float | None = None) -> Rig:
    """Read a COLMAP text model folder as a rig; cameras in COLMAP camera-id order (see module doc)."""
    folder = Path(folder)
    where = str(folder)
    rec = _read_reconstruction(folder)
    if fps is None:
        fps = _stored_fps(folder / "cameras.txt")
        if fps is None:
            raise InputError(f"{folder / 'cameras.txt'}: missing field 'fps' (COLMAP stores no frame rate; "
                             "pass --fps)")
    cam_ids = sorted(rec.cameras.keys())
    if not cam_ids:
        raise InputError(f"{folder / 'cameras.txt'}: cameras: no camera")
    posed = [im for im in rec.images.values() if im.has_pose]
    chosen = {}
    for frame_id in sorted(rec.frames.keys()):  # the first frame that sees every camera
        ims = [im for im in posed if im.frame_id == frame_id]
        if {im.camera_id for im in ims} == set(cam_ids):
            chosen = {im.camera_id: im for im in ims}
            break
    if not chosen:
        for im in sorted(posed, key=lambda im: im.image_id):
            chosen.setdefault(im.camera_id, im)
    cameras = []
    for i, cam_id in enumerate(cam_ids):
        cam = rec.cameras[cam_id]
        if cam_id not in chosen:
            raise InputError(f"{folder / 'images.txt'}: camera {cam_id} has no registered image (no pose)")
        image = chosen[cam_id]
        K, dist = _colmap_intrinsics(cam.model.name, np.asarray(cam.params, dtype=float), where, cam_id)
        pose = image.cam_from_world()
        try:
            image_name = image.name
        except UnicodeDecodeError as e:
            raise InputError(f"{folder / 'images.txt'}: image {image.image_id}: name is not UTF-8") from e
        name = image_name.split("/")[0] if "/" in image_name else f"cam{i}"
        cameras.append(Camera(name=name, width=int(cam.width), height=int(cam.height), K=K, dist=dist,
                              R=np.asarray(pose.rotation.matrix(), dtype=float),
                              t=np.asarray(pose.translation, dtype=float)))
    rig = Rig(tuple(cameras), float(fps), source=where)
    validate_rig(rig, where)
    return rig


def _colmap_camera(cam: Camera, cam_id: int, where: Path):
    import pycolmap

    K = np.asarray(cam.K, dtype=float)
    if K[0, 1] != 0:
        raise InputError(f"{where}: camera {cam.name}: K has skew {K[0, 1]:g}, which COLMAP cannot store")
    fx, fy, cx, cy = K[0, 0], K[1, 1], K[0, 2] + 0.5, K[1, 2] + 0.5
    d = np.asarray(cam.dist, dtype=float)
    if not np.any(d):
        model, params = "PINHOLE", [fx, fy, cx, cy]
    elif d[4] == 0:
        model, params = "OPENCV", [fx, fy, cx, cy, *d[:4]]
    else:
        model, params = "FULL_OPENCV", [fx, fy, cx, cy, *d, 0.0, 0.0, 0.0]
    return pycolmap.Camera(camera_id=cam_id, model=model, width=int(cam.width), height=int(cam.height),
                           params=params)


def write_colmap(folder: str | os.PathLike[str], rig: Rig) -> None:
    """Write ``rig`` as a COLMAP text model in ``folder`` (created): one rig, one frame, one image per camera.

    The files are written to a temporary folder first and then renamed into ``folder`` one by one.
    """
    import pycolmap

    folder = Path(folder)
    check_names(rig, folder)
    rec = pycolmap.Reconstruction()
    cams = [_colmap_camera(cam, i + 1, folder) for i, cam in enumerate(rig.cameras)]
    for c in cams:
        rec.add_camera(c)
    ref = rig.cameras[0]
    colmap_rig = pycolmap.Rig(rig_id=1)
    colmap_rig.add_ref_sensor(cams[0].sensor_id)
    for cam, c in zip(rig.cameras[1:], cams[1:], strict=True):
        R_rel = cam.R @ ref.R.T  # sensor_from_rig = cam_from_world · world_from_ref
        t_rel = cam.t - R_rel @ ref.t
        colmap_rig.add_sensor(c.sensor_id, pycolmap.Rigid3d(pycolmap.Rotation3d(R_rel), t_rel))
    rec.add_rig(colmap_rig)
    frame = pycolmap.Frame(frame_id=1, rig_id=1)
    for i, c in enumerate(cams):
        frame.add_data_id(pycolmap.data_t(c.sensor_id, i + 1))
    frame.rig_from_world = pycolmap.Rigid3d(pycolmap.Rotation3d(np.asarray(ref.R, dtype=float)),
                                            np.asarray(ref.t, dtype=float))
    rec.add_frame(frame)
    for i, cam in enumerate(rig.cameras):
        image = pycolmap.Image(name=f"{cam.name}/000000.png", camera_id=i + 1, image_id=i + 1)
        image.frame_id = 1
        rec.add_image(image)
    rec.register_frame(1)
    folder.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(prefix=".strider-colmap-", dir=folder) as tmp:
        rec.write_text(tmp)
        cameras_txt = Path(tmp) / "cameras.txt"
        lines = cameras_txt.read_text(encoding="utf-8").splitlines(keepends=True)
        n_header = next((i for i, line in enumerate(lines) if not line.startswith("#")), len(lines))
        lines.insert(n_header, f"{FPS_COMMENT} {float(rig.fps)!r}\n")
        cameras_txt.write_text("".join(lines), encoding="utf-8")
        for f in sorted(Path(tmp).iterdir()):
            os.replace(f, folder / f.name)
    log.debug("wrote COLMAP model with %d cameras to %s", len(rig.cameras), folder)

"""Rig files in other tools' formats: EasyMocap (``intri.yml`` + ``extri.yml``) and COLMAP text models.

``rig.yaml`` (:mod:`stereo.rig`) is Strider's contract; this module reads and writes the two formats people
bring from elsewhere, and converts between all three (``strider rig convert``). Every reader validates the
result with :func:`stereo.rig.validate_rig`, so a bad file raises :class:`~stereo.errors.InputError`
naming the file and the field.

EasyMocap (``easymocap/mytools/camera_utils.py``)
    ``intri.yml``: ``names`` (a list), ``K_<name>`` (3×3), ``dist_<name>`` (1×5, or 1×4 meaning k3 = 0).
    ``extri.yml``: ``names``, ``R_<name>`` (3×1 Rodrigues vector), ``Rot_<name>`` (3×3), ``T_<name>``
    (3×1, metres); world→camera like ours. EasyMocap stores neither image size nor frame rate: we also
    write ``W_<name>``/``H_<name>`` and ``fps`` into ``intri.yml`` (EasyMocap ignores unknown keys) and
    read them back when present; otherwise the caller supplies ``size`` and ``fps``. ``Rot_`` is read in
    preference to ``R_`` because it is exact.

COLMAP text (``cameras.txt``, ``images.txt``, ``points3D.txt``, and ``rigs.txt``/``frames.txt`` since
COLMAP 3.12), read and written through ``pycolmap.Reconstruction.read_text``/``write_text``.
    Intrinsics map to the camera models PINHOLE (no distortion), OPENCV (k3 = 0) or FULL_OPENCV (k3 ≠ 0,
    k4 = k5 = k6 = 0); COLMAP puts the centre of the top-left pixel at (0.5, 0.5) where OpenCV puts it at
    (0, 0), so ``cx_colmap = cx_opencv + 0.5`` (same for cy). Extrinsics are one rig (camera 0 the
    reference sensor) and one frame whose ``rig_from_world`` is camera 0's pose; each image is named
    ``<camera name>/000000.png``, which carries the camera's name. COLMAP has no frame rate: we write it as
    a comment line ``# strider fps: F`` in ``cameras.txt`` (COLMAP skips comments) and read it back.
    Foreign models (several frames, no rigs) take, per camera, the image of the first frame that sees
    all cameras, else that camera's first registered image.
"""

from __future__ import annotations

import logging
import os
import re
import shutil
import tempfile
from pathlib import Path

import cv2
import numpy as np

from stereo.errors import InputError
from stereo.rig import (
    Camera,
    Rig,
    _cv_message,
    _node_matrix,
    node_name,
    node_values,
    open_storage,
    read_rig_yaml,
    validate_rig,
    write_rig_yaml,
)

log = logging.getLogger(__name__)

FORMATS = ("yaml", "easymocap", "colmap")
_FPS_COMMENT = "# strider fps:"
_NAME_OK = re.compile(r"^[A-Za-z0-9_\-]+$")


# ----------------------------------------------------------------------------------------------- detection
def detect_format(path: str | os.PathLike[str]) -> str:
    """The format of an existing rig file or folder: ``"yaml"``, ``"easymocap"`` or ``"colmap"``.

    A folder holding ``rig.yaml`` (an input folder) is ``yaml``; one holding ``cameras.txt`` is COLMAP;
    one holding ``intri.yml`` is EasyMocap. A file named ``intri.yml``/``extri.yml`` is EasyMocap,
    ``cameras.txt``/``images.txt`` COLMAP, any other ``.yaml``/``.yml`` file ``rig.yaml``.
    """
    p = Path(path)
    if p.is_dir():
        if (p / "rig.yaml").is_file():
            return "yaml"
        if (p / "cameras.txt").is_file():
            return "colmap"
        if (p / "intri.yml").is_file() or (p / "extri.yml").is_file():
            return "easymocap"
        raise InputError(f"{p}: no rig.yaml, cameras.txt (COLMAP) or intri.yml/extri.yml (EasyMocap) in folder")
    if not p.exists():
        raise InputError(f"{p}: no such rig file or folder")
    return _format_from_name(p) or _fail_format(p)


def _format_from_name(p: Path) -> str | None:
    if p.name in ("intri.yml", "extri.yml"):
        return "easymocap"
    if p.name in ("cameras.txt", "images.txt"):
        return "colmap"
    if p.suffix.lower() in (".yaml", ".yml"):
        return "yaml"
    return None


def _fail_format(p: Path) -> str:
    raise InputError(f"{p}: cannot tell the rig format from the name (expected a .yaml file, intri.yml/"
                     "extri.yml or a folder)")


def output_format(path: str | os.PathLike[str], to: str | None = None) -> str:
    """The format to write at ``path``: ``to`` if given, else from the name (a new folder needs ``to``)."""
    if to is not None:
        if to not in FORMATS:
            raise InputError(f"--to: expected one of {', '.join(FORMATS)}, found '{to}'")
        return to
    p = Path(path)
    fmt = _format_from_name(p)
    if fmt is None and p.is_dir():
        try:
            fmt = detect_format(p)
        except InputError:
            fmt = None
    if fmt is None:
        raise InputError(f"{p}: cannot tell the output rig format from the name; pass --to "
                         f"{'|'.join(FORMATS)}")
    return fmt


def read_rig(path: str | os.PathLike[str], *, fps: float | None = None,
             size: tuple[int, int] | None = None) -> Rig:
    """Read a rig in any supported format (see :func:`detect_format`).

    ``fps`` and ``size`` (width, height in pixels) fill in values a format may lack (EasyMocap, COLMAP);
    ``fps`` also overrides the file's frame rate.
    """
    p = Path(path)
    fmt = detect_format(p)
    if fmt == "yaml":
        rig = read_rig_yaml(p / "rig.yaml" if p.is_dir() else p)
        if fps is not None:
            rig = Rig(rig.cameras, float(fps), source=rig.source)
        return rig
    if fmt == "easymocap":
        return read_easymocap(p, fps=fps, size=size)
    return read_colmap(p if p.is_dir() else p.parent, fps=fps)


def write_rig(path: str | os.PathLike[str], rig: Rig, fmt: str) -> None:
    """Write ``rig`` at ``path`` in ``fmt`` (a file for ``yaml``, a folder for the others)."""
    p = Path(path)
    if fmt == "yaml":
        write_rig_yaml(p, rig)
    elif fmt == "easymocap":
        write_easymocap(p.parent if p.name in ("intri.yml", "extri.yml") else p, rig)
    elif fmt == "colmap":
        write_colmap(p.parent if p.name in ("cameras.txt", "images.txt") else p, rig)
    else:
        raise InputError(f"unknown rig format '{fmt}' (expected one of {', '.join(FORMATS)})")


def convert_rig(src: str | os.PathLike[str], dst: str | os.PathLike[str], *, to: str | None = None,
                fps: float | None = None, size: tuple[int, int] | None = None) -> Rig:
    """Read ``src`` (any format), write it at ``dst`` (format ``to`` or from the name); return the rig."""
    rig = read_rig(src, fps=fps, size=size)
    write_rig(dst, rig, output_format(dst, to))
    return rig


# ----------------------------------------------------------------------------------------------- EasyMocap
def _easymocap_paths(path: Path) -> tuple[Path, Path]:
    folder = path.parent if path.name in ("intri.yml", "extri.yml") else path
    intri, extri = folder / "intri.yml", folder / "extri.yml"
    for f in (intri, extri):
        if not f.is_file():
            raise InputError(f"{f}: no such file (EasyMocap needs intri.yml and extri.yml side by side)")
    return intri, extri


def _names(fs: cv2.FileStorage, where: Path) -> list[str]:
    node = fs.getNode("names")
    if node.empty() or node.isNone() or not node.isSeq():
        raise InputError(f"{where}: missing field 'names' (a list of camera names)")
    names = []
    for i in range(node.size()):
        item = node.at(i)
        names.append(node_name(item, f"{where}: names: entry {i}"))
    return names


def _optional_int(fs: cv2.FileStorage, key: str, where: Path) -> int | None:
    node = fs.getNode(key)
    if node.empty() or node.isNone():
        return None
    if not (node.isInt() or node.isReal()) or not np.isfinite(node.real()):
        raise InputError(f"{where}: field '{key}' must be a number")
    return int(round(node.real()))


def read_easymocap(path: str | os.PathLike[str], *, fps: float | None = None,
                   size: tuple[int, int] | None = None) -> Rig:
    """Read EasyMocap's ``intri.yml`` + ``extri.yml`` (``path``: their folder or either file).

    Cameras come in the order of ``intri.yml``'s ``names``. ``fps``/``size`` fill in the frame rate and
    image size (width, height) when the files lack them; ``fps`` overrides a stored one.
    """
    intri_path, extri_path = _easymocap_paths(Path(path))
    intri, extri = open_storage(intri_path), open_storage(extri_path)
    try:
        cameras, fps = _parse_easymocap(intri, extri, intri_path, extri_path, fps, size)
    except (cv2.error, SystemError, UnicodeDecodeError) as e:
        raise InputError(f"{intri_path.parent}: not readable EasyMocap files ({_cv_message(e)})") from e
    finally:
        intri.release()
        extri.release()
    rig = Rig(tuple(cameras), float(fps), source=str(intri_path.parent))
    validate_rig(rig, str(intri_path.parent))
    return rig


def _parse_easymocap(intri: cv2.FileStorage, extri: cv2.FileStorage, intri_path: Path, extri_path: Path,
                     fps: float | None, size: tuple[int, int] | None) -> tuple[list[Camera], float]:
    """Parse the two opened EasyMocap files into cameras (see :func:`read_easymocap`)."""
    names = _names(intri, intri_path)
    extri_names = set(_names(extri, extri_path))
    stored_fps = intri.getNode("fps")
    if fps is None:
        if stored_fps.empty() or stored_fps.isNone():
            raise InputError(f"{intri_path}: missing field 'fps' (EasyMocap stores no frame rate; pass --fps)")
        fps = float(stored_fps.real())
    cameras = []
    for name in names:
        if name not in extri_names:
            raise InputError(f"{extri_path}: names: camera {name} of intri.yml is missing")
        root_i, root_e = intri.root(), extri.root()
        K = _node_matrix(root_i, f"K_{name}", (3, 3), str(intri_path), name)
        dist = node_values(root_i, f"dist_{name}", str(intri_path), name)
        if dist.size not in (4, 5):
            raise InputError(f"{intri_path}: camera {name}: field 'dist_{name}' must have 4 or 5 values, "
                             f"found {dist.size}")
        dist = np.concatenate([dist, [0.0]]) if dist.size == 4 else dist
        rot = extri.getNode(f"Rot_{name}")
        if not rot.empty() and not rot.isNone():
            R = _node_matrix(root_e, f"Rot_{name}", (3, 3), str(extri_path), name)
        else:
            rvec = _node_matrix(root_e, f"R_{name}", (3,), str(extri_path), name)
            R = cv2.Rodrigues(rvec.reshape(3, 1))[0]
        t = _node_matrix(root_e, f"T_{name}", (3,), str(extri_path), name)
        w, h = _optional_int(intri, f"W_{name}", intri_path), _optional_int(intri, f"H_{name}", intri_path)
        if w is None or h is None:
            if size is None:
                raise InputError(f"{intri_path}: camera {name}: missing field 'W_{name}'/'H_{name}' "
                                 "(EasyMocap stores no image size; pass --size WxH)")
            w, h = size
        cameras.append(Camera(name=name, width=int(w), height=int(h), K=K, dist=dist, R=R, t=t))
    return cameras, float(fps)


def _check_names(rig: Rig, where: Path) -> None:
    for cam in rig.cameras:
        if not _NAME_OK.match(cam.name):
            raise InputError(f"{where}: camera name '{cam.name}' cannot be written (use letters, digits, _ or -)")


def write_easymocap(folder: str | os.PathLike[str], rig: Rig) -> None:
    """Write ``folder/intri.yml`` and ``folder/extri.yml`` (each atomically; the folder is created)."""
    folder = Path(folder)
    _check_names(rig, folder)
    folder.mkdir(parents=True, exist_ok=True)
    for fname in ("intri.yml", "extri.yml"):
        tmp = folder / f".{fname}.partial.yml"
        fs = cv2.FileStorage(str(tmp), cv2.FILE_STORAGE_WRITE)
        try:
            fs.startWriteStruct("names", cv2.FILE_NODE_SEQ)
            for cam in rig.cameras:
                fs.write("", cam.name)
            fs.endWriteStruct()
            if fname == "intri.yml":
                fs.write("fps", float(rig.fps))
            for cam in rig.cameras:
                if fname == "intri.yml":
                    fs.write(f"K_{cam.name}", np.asarray(cam.K, dtype=np.float64))
                    fs.write(f"dist_{cam.name}", np.asarray(cam.dist, dtype=np.float64).reshape(1, 5))
                    fs.write(f"W_{cam.name}", int(cam.width))
                    fs.write(f"H_{cam.name}", int(cam.height))
                else:
                    R = np.asarray(cam.R, dtype=np.float64)
                    fs.write(f"R_{cam.name}", cv2.Rodrigues(R)[0])
                    fs.write(f"Rot_{cam.name}", R)
                    fs.write(f"T_{cam.name}", np.asarray(cam.t, dtype=np.float64).reshape(3, 1))
        finally:
            fs.release()
        os.replace(tmp, folder / fname)


# ----------------------------------------------------------------------------------------------- COLMAP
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
        if line.startswith(_FPS_COMMENT):
            try:
                return float(line[len(_FPS_COMMENT):])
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
    _check_names(rig, folder)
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
        lines.insert(n_header, f"{_FPS_COMMENT} {float(rig.fps)!r}\n")
        cameras_txt.write_text("".join(lines), encoding="utf-8")
        for f in sorted(Path(tmp).iterdir()):
            os.replace(f, folder / f.name)
    log.debug("wrote COLMAP model with %d cameras to %s", len(rig.cameras), folder)

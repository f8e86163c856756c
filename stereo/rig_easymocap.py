"""EasyMocap rig files, ``intri.yml`` + ``extri.yml`` (dispatch in :mod:`stereo.rig_formats`).

As ``easymocap/mytools/camera_utils.py`` writes them:

- ``intri.yml``: ``names`` (a list), ``K_<name>`` (3×3), ``dist_<name>`` (1×5, or 1×4 meaning k3 = 0);
- ``extri.yml``: ``names``, ``R_<name>`` (3×1 Rodrigues vector), ``Rot_<name>`` (3×3), ``T_<name>``
  (3×1, metres), world→camera like ours. ``Rot_`` is read in preference to ``R_`` because it is exact.

EasyMocap stores neither image size nor frame rate: we also write ``W_<name>``/``H_<name>`` and ``fps``
into ``intri.yml`` (EasyMocap ignores unknown keys) and read them back when present; otherwise the caller
supplies ``size`` and ``fps``.
"""

from __future__ import annotations

import os
import re
from pathlib import Path

import cv2
import numpy as np

from stereo.errors import InputError
from stereo.rig import Camera, Rig, _cv_message, _node_matrix, node_name, node_values, open_storage, validate_rig

NAME_OK = re.compile(r"^[A-Za-z0-9_\-]+$")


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


def check_names(rig: Rig, where: Path) -> None:
    for cam in rig.cameras:
        if not NAME_OK.match(cam.name):
            raise InputError(f"{where}: camera name '{cam.name}' cannot be written (use letters, digits, _ or -)")


def write_easymocap(folder: str | os.PathLike[str], rig: Rig) -> None:
    """Write ``folder/intri.yml`` and ``folder/extri.yml`` (each atomically; the folder is created)."""
    folder = Path(folder)
    check_names(rig, folder)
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

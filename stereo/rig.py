"""Cameras and trinocular rigs: the ``rig.yaml`` contract (OpenCV FileStorage YAML).

A camera is an OpenCV pinhole camera (x right, y down, z forward) with intrinsics ``K`` (3×3, pixels),
distortion ``dist`` (5,: k1 k2 p1 p2 k3), image size, and the world→camera transform
``x_cam = R · x_world + t`` (R 3×3, t metres). The world frame is Z up, metres. Camera 0 is the
reference of the rig; camera 1 is beside it (horizontal baseline), camera 2 above or below it.

File layout (``rig.yaml``)::

    %YAML:1.0
    ---
    fps: 14.
    cameras:
       - { name: cam0, width: 640, height: 480, K: !!opencv-matrix ..., dist: ..., R: ..., t: ... }
"""

from __future__ import annotations

import os
import threading
from dataclasses import dataclass, field, replace
from pathlib import Path

import cv2
import numpy as np

from stereo.errors import InputError


@dataclass(frozen=True)
class Camera:
    """One pinhole camera. K: (3, 3) px; dist: (5,); R: (3, 3) world→camera; t: (3,) metres."""

    name: str
    width: int
    height: int
    K: np.ndarray
    dist: np.ndarray
    R: np.ndarray
    t: np.ndarray

    @property
    def center_world(self) -> np.ndarray:
        """The optical centre in the world frame (3,), metres: ``−Rᵀ t``."""
        return -self.R.T @ self.t

    def world_to_camera(self, points_world: np.ndarray) -> np.ndarray:
        """(N, 3) world points → (N, 3) camera-frame points (metres)."""
        return points_world @ self.R.T + self.t

    def project(self, points_world: np.ndarray, *, distort: bool = True) -> np.ndarray:
        """(N, 3) world points → (N, 2) pixel coordinates (with lens distortion unless ``distort=False``)."""
        pts = np.asarray(points_world, dtype=np.float64).reshape(-1, 3)
        dist = self.dist if distort else np.zeros(5)
        rvec, _ = cv2.Rodrigues(self.R)
        px, _ = cv2.projectPoints(pts, rvec, self.t.astype(np.float64), self.K, dist)
        return px.reshape(-1, 2)

    def pixel_rays(self, pixels: np.ndarray) -> np.ndarray:
        """(N, 2) pixel coordinates (u, v, distorted image) → (N, 3) unit world directions of their rays from
        :attr:`center_world` (the inverse of :meth:`project` up to the range)."""
        px = np.asarray(pixels, dtype=np.float64).reshape(-1, 1, 2)
        if len(px) == 0:
            return np.zeros((0, 3))
        criteria = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 50, 1e-10)
        norm = cv2.undistortPoints(px, self.K, self.dist, None, None, None, criteria).reshape(-1, 2)
        rays = np.concatenate([norm, np.ones((len(norm), 1))], axis=1) @ self.R  # Rᵀ (x_n, y_n, 1)
        return rays / np.linalg.norm(rays, axis=1, keepdims=True)


@dataclass(frozen=True)
class Rig:
    """A synchronised multi-camera rig; ``cameras[0]`` is the reference camera. fps: frames per second."""

    cameras: tuple[Camera, ...]
    fps: float
    source: str = field(default="", compare=False)

    def camera(self, name: str) -> Camera:
        for cam in self.cameras:
            if cam.name == name:
                return cam
        raise KeyError(name)

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(c.name for c in self.cameras)


def validate_camera(cam: Camera, where: str) -> None:
    """Raise InputError (naming ``where`` and the field) unless ``cam`` is a usable pinhole camera."""
    if cam.width <= 0 or cam.height <= 0:
        raise InputError(f"{where}: camera {cam.name}: width/height must be positive, found "
                         f"{cam.width}×{cam.height}")
    K = np.asarray(cam.K)
    if K.shape != (3, 3) or not np.all(np.isfinite(K)):
        raise InputError(f"{where}: camera {cam.name}: K must be a finite 3×3 matrix")
    if K[0, 0] <= 0 or K[1, 1] <= 0:
        raise InputError(f"{where}: camera {cam.name}: K: focal length must be positive, found "
                         f"fx={K[0, 0]:g} fy={K[1, 1]:g}")
    if abs(K[2, 2] - 1) > 1e-9 or abs(K[2, 0]) > 1e-9 or abs(K[2, 1]) > 1e-9:
        raise InputError(f"{where}: camera {cam.name}: K: last row must be [0 0 1]")
    if np.asarray(cam.dist).shape != (5,) or not np.all(np.isfinite(cam.dist)):
        raise InputError(f"{where}: camera {cam.name}: dist must hold 5 finite values (k1 k2 p1 p2 k3)")
    R = np.asarray(cam.R)
    if R.shape != (3, 3) or not np.all(np.isfinite(R)):
        raise InputError(f"{where}: camera {cam.name}: R must be a finite 3×3 matrix")
    if np.max(np.abs(R @ R.T - np.eye(3))) > 1e-4 or np.linalg.det(R) < 0:
        raise InputError(f"{where}: camera {cam.name}: R is not a rotation (RRᵀ ≠ I or det < 0)")
    if np.asarray(cam.t).shape != (3,) or not np.all(np.isfinite(cam.t)):
        raise InputError(f"{where}: camera {cam.name}: t must hold 3 finite values")


def resized_camera(camera: Camera, width: int, height: int) -> Camera:
    """The camera whose images are ``camera``'s resized to ``width`` × ``height`` (cv2.resize, which maps pixel
    centres (u + ½)·s − ½): K scaled per axis, the lens distortion (in normalised coordinates) and the pose
    unchanged."""
    sx, sy = width / camera.width, height / camera.height
    k = camera.K.astype(float).copy()
    k[0, 0], k[0, 1], k[0, 2] = k[0, 0] * sx, k[0, 1] * sx, (k[0, 2] + 0.5) * sx - 0.5
    k[1, 1], k[1, 2] = k[1, 1] * sy, (k[1, 2] + 0.5) * sy - 0.5
    return replace(camera, width=int(width), height=int(height), K=k)


def upright_deviation_deg(rig: Rig) -> float:
    """The angle (degrees) between the world's +Z and the cameras' mean image-up direction in world coordinates:
    −y of each camera, or ±x for cameras turned a quarter on their axis (portrait images), whichever is nearest
    +Z. A few to 30 degrees for a rig standing upright in a Z-up world (cameras tilted down at the person, in
    landscape or portrait), about 90 for a Y-up world, 90 or more for a Z-down one (an OpenCV board frame on
    the floor)."""
    candidates = (-np.mean([cam.R[1] for cam in rig.cameras], axis=0),
                  np.mean([cam.R[0] for cam in rig.cameras], axis=0),
                  -np.mean([cam.R[0] for cam in rig.cameras], axis=0))
    return float(min(np.degrees(np.arccos(np.clip(up[2] / max(np.linalg.norm(up), 1e-12), -1.0, 1.0)))
                     for up in candidates))


def validate_rig(rig: Rig, where: str) -> None:
    """Raise InputError unless the rig has ≥ 2 uniquely named valid cameras and a positive fps."""
    if len(rig.cameras) < 2:
        raise InputError(f"{where}: cameras: a stereo rig needs at least 2 cameras, found {len(rig.cameras)}")
    names = [c.name for c in rig.cameras]
    if len(set(names)) != len(names):
        raise InputError(f"{where}: cameras: camera names must be unique, found {names}")
    if not (np.isfinite(rig.fps) and rig.fps > 0):
        raise InputError(f"{where}: fps must be positive, found {rig.fps}")
    for cam in rig.cameras:
        validate_camera(cam, where)


def _numbers(seq: cv2.FileNode, where: str, name: str, key: str) -> np.ndarray:
    items = [seq.at(i) for i in range(seq.size())]
    if not all(item.isReal() or item.isInt() for item in items):
        raise InputError(f"{where}: camera {name}: field '{key}' must hold numbers")
    return np.array([item.real() for item in items], dtype=float)


def node_values(node: cv2.FileNode, key: str, where: str, name: str) -> np.ndarray:
    """The numbers of field ``key`` of a FileStorage map ``node`` (an opencv-matrix, a list or a number), flat.

    Raises InputError naming ``where``, camera ``name`` and the field when it is missing or malformed. An
    ``!!opencv-matrix`` is read from its ``rows``, ``cols`` and ``data`` entries here rather than with
    ``FileNode.mat()``, which corrupts memory on inconsistent matrices (found by fuzzing).
    """
    sub = node.getNode(key)
    if sub.empty() or sub.isNone():
        raise InputError(f"{where}: camera {name}: missing field '{key}'")
    if sub.isSeq():
        return _numbers(sub, where, name, key)
    if sub.isReal() or sub.isInt():
        return np.array([sub.real()], dtype=float)
    if not sub.isMap():
        raise InputError(f"{where}: camera {name}: field '{key}' is not a matrix")
    rows, cols, data = sub.getNode("rows"), sub.getNode("cols"), sub.getNode("data")
    if not (rows.isInt() and cols.isInt() and data.isSeq()):
        raise InputError(f"{where}: camera {name}: field '{key}' is not a matrix (rows, cols, data)")
    values = _numbers(data, where, name, key)
    if values.size != int(rows.real()) * int(cols.real()):
        raise InputError(f"{where}: camera {name}: field '{key}' says {int(rows.real())}×{int(cols.real())} but "
                         f"holds {values.size} values")
    return values


def node_name(node: cv2.FileNode, what: str) -> str:
    """A camera name stored as a string or an integer; InputError starting with ``what`` otherwise."""
    if node.isString():
        return node.string()
    value = node.real() if (node.isInt() or node.isReal()) else float("nan")
    if not (np.isfinite(value) and value == int(value)):
        raise InputError(f"{what} must be a string or an integer")
    return str(int(value))


def _node_matrix(node: cv2.FileNode, key: str, shape: tuple[int, ...], where: str, name: str) -> np.ndarray:
    values = node_values(node, key, where, name)
    if values.size != int(np.prod(shape)):
        raise InputError(f"{where}: camera {name}: field '{key}' must have {int(np.prod(shape))} values, "
                         f"found {values.size}")
    return values.reshape(shape)


def _cv_message(e: BaseException) -> str:
    """The last line of an OpenCV error (a SystemError from the bindings carries it as its cause)."""
    inner = e.__cause__ or e.__context__ or e
    text = str(inner).strip() or type(inner).__name__
    return text.splitlines()[-1]


PARSE_TIMEOUT_S = 10.0   # a rig file parses in milliseconds; OpenCV's YAML parser can loop on malformed text


def _check_yaml_indentation(path: Path, where: str) -> None:
    """InputError for a YAML file with a line indented less than its first content line.

    Such a file is not valid YAML (nothing may sit left of the document's root), and OpenCV 5.1's parser
    loops for ever on some of them (an indented mapping followed by a dedented ``-``: found by the
    fuzz tests). XML files are left to OpenCV.
    """
    try:
        text = path.read_bytes().decode("utf-8", errors="replace")   # the structure is all that matters here
    except OSError:
        return
    if text.lstrip().startswith("<"):
        return
    root = None
    for number, line in enumerate(text.splitlines(), start=1):
        content = line.strip()
        if not content or content.startswith(("#", "%", "---", "...")):
            continue
        indent = len(line) - len(line.lstrip(" "))
        if root is None:
            root = indent
        elif indent < root:
            raise InputError(f"{where}: line {number} is indented less than the first line of the document "
                             f"({indent} < {root} spaces): not valid YAML")


def open_storage(path: str | os.PathLike[str]) -> cv2.FileStorage:
    """Open an OpenCV YAML/XML file for reading; InputError naming the file if it cannot be parsed.

    The parse runs in a daemon thread (OpenCV releases the GIL) and is abandoned after
    ``PARSE_TIMEOUT_S``: a malformed file must cost one error line, never a hung command."""
    where = str(path)
    if not Path(path).is_file():
        raise InputError(f"{where}: no such file")
    _check_yaml_indentation(Path(path), where)
    result: list = []

    def parse() -> None:
        try:
            result.append(cv2.FileStorage(where, cv2.FILE_STORAGE_READ))
        except (cv2.error, SystemError) as e:
            result.append(e)

    worker = threading.Thread(target=parse, name="opencv-yaml", daemon=True)
    worker.start()
    worker.join(PARSE_TIMEOUT_S)
    if not result:
        raise InputError(f"{where}: OpenCV's YAML parser did not finish within {PARSE_TIMEOUT_S:g} s "
                         "(a malformed file)")
    if isinstance(result[0], BaseException):
        raise InputError(f"{where}: not a readable OpenCV YAML file ({_cv_message(result[0])})") from result[0]
    fs = result[0]
    if not fs.isOpened():
        raise InputError(f"{where}: not a readable OpenCV YAML file")
    return fs


def read_rig_yaml(path: str | os.PathLike[str]) -> Rig:
    """Read and validate a ``rig.yaml`` (see module docstring). Errors name the file and the field."""
    where = str(path)
    if not Path(path).is_file():
        raise InputError(f"{where}: no such rig file")
    fs = open_storage(path)
    try:
        cameras, fps = _parse_rig(fs, where)
    except (cv2.error, SystemError, UnicodeDecodeError) as e:
        raise InputError(f"{where}: not a readable rig file ({_cv_message(e)})") from e
    finally:
        fs.release()
    rig = Rig(tuple(cameras), fps, source=where)
    validate_rig(rig, where)
    return rig


def _parse_rig(fs: cv2.FileStorage, where: str) -> tuple[list[Camera], float]:
    fps_node = fs.getNode("fps")
    if fps_node.empty() or fps_node.isNone():
        raise InputError(f"{where}: missing field 'fps'")
    if not (fps_node.isReal() or fps_node.isInt()):
        raise InputError(f"{where}: field 'fps' must be a number")
    fps = float(fps_node.real())
    cams_node = fs.getNode("cameras")
    if cams_node.empty() or cams_node.isNone() or not cams_node.isSeq():
        raise InputError(f"{where}: missing field 'cameras' (a sequence of camera maps)")
    cameras = []
    for i in range(cams_node.size()):
        node = cams_node.at(i)
        if not node.isMap():
            raise InputError(f"{where}: camera {i}: expected a map of camera fields")
        name_node = node.getNode("name")
        if name_node.empty() or name_node.isNone():
            raise InputError(f"{where}: camera {i}: missing field 'name'")
        name = node_name(name_node, f"{where}: camera {i}: field 'name'")
        if not name:
            raise InputError(f"{where}: camera {i}: field 'name' is empty")
        size = []
        for key in ("width", "height"):
            sub = node.getNode(key)
            if sub.empty() or sub.isNone():
                raise InputError(f"{where}: camera {name}: missing field '{key}'")
            if not (sub.isInt() or sub.isReal()) or not np.isfinite(sub.real()):
                raise InputError(f"{where}: camera {name}: field '{key}' must be a number")
            size.append(int(round(sub.real())))
        cameras.append(Camera(
            name=name, width=size[0], height=size[1],
            K=_node_matrix(node, "K", (3, 3), where, name),
            dist=_node_matrix(node, "dist", (5,), where, name),
            R=_node_matrix(node, "R", (3, 3), where, name),
            t=_node_matrix(node, "t", (3,), where, name),
        ))
    return cameras, fps


def write_rig_yaml(path: str | os.PathLike[str], rig: Rig) -> None:
    """Write ``rig`` as ``rig.yaml`` (atomically: a temporary name, then a rename)."""
    target = Path(path)
    tmp = target.with_name(f".{target.stem}.partial.yaml")
    fs = cv2.FileStorage(str(tmp), cv2.FILE_STORAGE_WRITE)
    try:
        fs.write("fps", float(rig.fps))
        fs.startWriteStruct("cameras", cv2.FILE_NODE_SEQ)
        for cam in rig.cameras:
            fs.startWriteStruct("", cv2.FILE_NODE_MAP)
            fs.write("name", cam.name)
            fs.write("width", int(cam.width))
            fs.write("height", int(cam.height))
            fs.write("K", np.asarray(cam.K, dtype=np.float64))
            fs.write("dist", np.asarray(cam.dist, dtype=np.float64).reshape(1, 5))
            fs.write("R", np.asarray(cam.R, dtype=np.float64))
            fs.write("t", np.asarray(cam.t, dtype=np.float64).reshape(3, 1))
            fs.endWriteStruct()
        fs.endWriteStruct()
    finally:
        fs.release()
    os.replace(tmp, target)


def look_at(center_world: np.ndarray, target_world: np.ndarray, up_world=(0.0, 0.0, 1.0)) -> tuple[np.ndarray,
                                                                                                  np.ndarray]:
    """World→camera (R, t) of a camera at ``center_world`` looking at ``target_world`` (image y down)."""
    c = np.asarray(center_world, dtype=float)
    z = np.asarray(target_world, dtype=float) - c
    z /= np.linalg.norm(z)
    x = np.cross(z, np.asarray(up_world, dtype=float))
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    R = np.stack([x, y, z])
    return R, -R @ c

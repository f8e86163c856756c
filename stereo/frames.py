"""The one reader of Strider's input-folder layout (issue 4's contract); it checks the folder and streams frames.

Layout::

    DIR/rig.yaml                     the rig (stereo.rig); camera 0 is the reference
    DIR/<camera name>/*.png|jpg|…    one image per frame, in natural order of file name (frame2 before frame10);
                                     equal counts for all cameras
    DIR/background/<camera>.png|jpg|…  optional: the empty scene seen by each camera
    DIR/truth/joints.csv             optional: ground truth (frame,time_s,joint,x,y,z), not read here

:func:`open_input_folder` validates everything that is cheap (the folders, the counts, the rig, the first
image of every camera) and raises :class:`~stereo.errors.InputError` naming the file. :func:`read_frame`
and :func:`iter_frames` then decode one frame triple at a time — nothing is cached, so memory stays flat
with sequence length — and check every image as they go (unreadable, truncated, or not the rig's size).

Images are returned as ``(H, W, 3) uint8`` BGR arrays (OpenCV order); grey images are expanded to 3 channels.
"""

from __future__ import annotations

import os
import re
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from stereo.errors import InputError
from stereo.rig import Camera, Rig, read_rig_yaml

# what OpenCV decodes (PNG and JPEG are what renderers and cameras write; the rest occur in lab pipelines)
IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff", ".webp")


@dataclass(frozen=True)
class InputFolder:
    """An input folder that passed the cheap checks.

    image_paths: per camera name (in rig order), the frame images sorted by file name, all of length
    ``n_frames``. background_paths: per camera name, its background image (only the cameras that have one),
    or None when ``DIR/background/`` holds none. truth_joints_path: ``DIR/truth/joints.csv`` or None.
    """

    root: Path
    rig: Rig
    image_paths: dict[str, tuple[Path, ...]]
    n_frames: int
    background_paths: dict[str, Path] | None
    truth_joints_path: Path | None

    def time_s(self, index: int) -> float:
        """Time of frame ``index`` in seconds from the first frame (``index / fps``)."""
        return index / self.rig.fps


def frame_order(name: str) -> tuple:
    """The sort key of an image file name: its runs of digits compared as numbers, the rest as text, so
    that unpadded frame numbers keep their order (``frame2.png`` before ``frame10.png``; zero-padded names
    sort as they would as text)."""
    return tuple((0, int(part), part) if part.isdigit() else (1, 0, part) for part in re.split(r"(\d+)", name))


def list_images(folder: Path) -> tuple[Path, ...]:
    """The image files (:data:`IMAGE_SUFFIXES`, any case) of ``folder`` in frame order (:func:`frame_order`)."""
    return tuple(sorted((p for p in folder.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES and p.is_file()),
                        key=lambda p: frame_order(p.name)))


def _background_image(folder: Path, camera: str) -> Path | None:
    """``folder/<camera>.<suffix>`` for the first image suffix that exists, or None."""
    for suffix in IMAGE_SUFFIXES:
        for path in (folder / f"{camera}{suffix}", folder / f"{camera}{suffix.upper()}"):
            if path.is_file():
                return path
    return None


def open_input_folder(path: str | os.PathLike[str]) -> InputFolder:
    """Check the layout of an input folder (see module docstring) and index its images.

    Raises InputError (one line naming the file or folder) for: a missing folder or ``rig.yaml``, a bad
    rig, a missing or empty camera folder, unequal image counts, and a first image that is unreadable,
    truncated or not the size the rig says.
    """
    root = Path(path)
    if not root.is_dir():
        raise InputError(f"{root}: no such input folder")
    rig = read_rig_yaml(root / "rig.yaml")
    image_paths: dict[str, tuple[Path, ...]] = {}
    for cam in rig.cameras:
        folder = root / cam.name
        if not folder.is_dir():
            raise InputError(f"{folder}: missing camera folder for camera '{cam.name}' of {root / 'rig.yaml'}")
        images = list_images(folder)
        if not images:
            raise InputError(f"{folder}: no images ({', '.join(IMAGE_SUFFIXES)})")
        image_paths[cam.name] = images
    counts = {name: len(paths) for name, paths in image_paths.items()}
    if len(set(counts.values())) > 1:
        found = ", ".join(f"{name}: {n}" for name, n in counts.items())
        raise InputError(f"{root}: camera folders hold different numbers of images ({found})")
    for cam in rig.cameras:
        read_image(image_paths[cam.name][0], cam)
    background = None
    bg_dir = root / "background"
    if bg_dir.is_dir():
        found = {c.name: _background_image(bg_dir, c.name) for c in rig.cameras}
        background = {name: path for name, path in found.items() if path is not None} or None
    truth = root / "truth" / "joints.csv"
    return InputFolder(root=root, rig=rig, image_paths=image_paths, n_frames=next(iter(counts.values())),
                       background_paths=background, truth_joints_path=truth if truth.is_file() else None)


def _looks_truncated(data: bytes, suffix: str) -> bool:
    """True when a PNG lacks its IEND chunk or a JPEG its end-of-image marker (decoders may not complain)."""
    if suffix == ".png":
        return b"IEND" not in data[-16:]
    if suffix in (".jpg", ".jpeg"):
        return not data.rstrip(b"\x00").endswith(b"\xff\xd9")
    return False  # other formats: the decoder's own checks


def read_image(path: Path, camera: Camera) -> np.ndarray:
    """Decode one image of ``camera``: (H, W, 3) uint8 BGR; InputError naming the file if bad or mis-sized."""
    try:
        data = path.read_bytes()
    except OSError as e:
        raise InputError(f"{path}: cannot read image ({e.strerror})") from e
    if not data or _looks_truncated(data, path.suffix.lower()):
        raise InputError(f"{path}: truncated or empty image file")
    image = cv2.imdecode(np.frombuffer(data, dtype=np.uint8), cv2.IMREAD_COLOR)
    if image is None:
        raise InputError(f"{path}: not a readable image")
    h, w = image.shape[:2]
    if (w, h) != (camera.width, camera.height):
        raise InputError(f"{path}: image is {w}×{h} but the rig says camera '{camera.name}' is "
                         f"{camera.width}×{camera.height}")
    return image


def read_frame(folder: InputFolder, index: int) -> dict[str, np.ndarray]:
    """The images of frame ``index``: camera name → (H, W, 3) uint8 BGR, in rig order."""
    if not 0 <= index < folder.n_frames:
        raise IndexError(f"frame {index} out of range 0..{folder.n_frames - 1}")
    return {cam.name: read_image(folder.image_paths[cam.name][index], cam) for cam in folder.rig.cameras}


def iter_frames(folder: InputFolder, *, start: int = 0, stop: int | None = None,
                step: int = 1) -> Iterator[tuple[int, dict[str, np.ndarray]]]:
    """Yield ``(index, images)`` for frames ``start:stop:step``, decoding one frame at a time."""
    for index in range(*slice(start, stop, step).indices(folder.n_frames)):
        yield index, read_frame(folder, index)


def read_background(folder: InputFolder) -> dict[str, np.ndarray] | None:
    """The background images (camera name → (H, W, 3) uint8 BGR) of the cameras that have one, or None."""
    if not folder.background_paths:
        return None
    return {name: read_image(path, folder.rig.camera(name)) for name, path in folder.background_paths.items()}

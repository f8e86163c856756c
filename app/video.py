"""Video files: an H.264 MP4 that browsers play, and optionally one PNG per frame.

The encoder is the ffmpeg binary bundled with imageio-ffmpeg (it has libx264; OpenCV's VideoWriter in the
headless wheel has no H.264 encoder). Frames go in as ``(H, W, 3) uint8`` RGB; the file is ``yuv420p``
(the pixel format every browser decodes), which needs even width and height, with the index at the front
(``+faststart``) so a browser can start playing before the whole file has arrived.

The MP4 is written under a temporary name beside its final name and renamed when complete
(:func:`app.atomic.atomic_path`), so an interrupted render never leaves a truncated video.
"""

from __future__ import annotations

import contextlib
import os
from collections.abc import Generator
from pathlib import Path
from types import TracebackType

import cv2
import numpy as np

from app.atomic import atomic_path
from stereo.errors import InputError


def check_frame_size(width: int, height: int, where: str = "--size") -> None:
    """Raise InputError unless ``width`` × ``height`` (pixels) is a positive, even size (yuv420p)."""
    if width < 16 or height < 16 or width % 2 or height % 2:
        raise InputError(f"{where}: video frames must be at least 16×16 with even width and height, "
                         f"found {width}×{height}")


class VideoWriter:
    """``with VideoWriter(path, fps=30, size=(640, 480)) as v: v.write(frame_rgb)`` → an H.264 MP4.

    path: the final ``.mp4`` name. fps: frames per second (> 0). size: (width, height) in pixels, even.
    png_dir: when given, every frame is also written there as ``frame_NNNNNN.png`` (created if needed).
    Frames: (H, W, 3) uint8 RGB, all of ``size``. The file appears under ``path`` only when the block
    exits without an exception.
    """

    def __init__(self, path: str | os.PathLike[str], *, fps: float, size: tuple[int, int],
                 png_dir: str | os.PathLike[str] | None = None, crf: int = 20) -> None:
        self.path = Path(path)
        if not (np.isfinite(fps) and fps > 0):
            raise InputError(f"--fps: must be positive, found {fps}")
        check_frame_size(*size)
        if self.path.suffix.lower() != ".mp4":
            raise InputError(f"{self.path}: the video must be an .mp4 file")
        if not self.path.parent.is_dir():
            raise InputError(f"{self.path.parent}: no such folder for the video")
        self.fps = float(fps)
        self.size = (int(size[0]), int(size[1]))
        self.png_dir = None if png_dir is None else Path(png_dir)
        if self.png_dir is not None:
            if self.png_dir.exists() and not self.png_dir.is_dir():
                raise InputError(f"{self.png_dir}: --png-dir exists and is not a folder")
            self.png_dir.mkdir(parents=True, exist_ok=True)
        self.crf = int(crf)
        self.frames_written = 0
        self._stack = contextlib.ExitStack()
        self._encoder: Generator[None, bytes, None] | None = None

    def __enter__(self) -> VideoWriter:
        import imageio_ffmpeg

        tmp = self._stack.enter_context(atomic_path(self.path))
        self._encoder = imageio_ffmpeg.write_frames(
            str(tmp), self.size, fps=self.fps, codec="libx264", pix_fmt_in="rgb24", pix_fmt_out="yuv420p",
            quality=None, macro_block_size=1, ffmpeg_log_level="error",
            output_params=["-crf", str(self.crf), "-preset", "veryfast", "-movflags", "+faststart"],
        )
        self._encoder.send(None)  # start ffmpeg
        return self

    def write(self, frame_rgb: np.ndarray) -> None:
        """Append one (H, W, 3) uint8 RGB frame."""
        frame = np.asarray(frame_rgb)
        w, h = self.size
        if frame.shape != (h, w, 3) or frame.dtype != np.uint8:
            raise ValueError(f"frame must be ({h}, {w}, 3) uint8, got {frame.shape} {frame.dtype}")
        if self._encoder is None:
            raise RuntimeError("VideoWriter.write outside its with-block")
        self._encoder.send(np.ascontiguousarray(frame))
        if self.png_dir is not None:
            write_png(self.png_dir / f"frame_{self.frames_written:06d}.png", frame)
        self.frames_written += 1

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        try:
            if self._encoder is not None:
                self._encoder.close()  # flushes and waits for ffmpeg
        finally:
            self._encoder = None
            self._stack.__exit__(exc_type, exc, tb)  # renames on success, deletes on error


def write_png(path: str | os.PathLike[str], image_rgb: np.ndarray) -> None:
    """Write an (H, W, 3) uint8 RGB image as a PNG, atomically."""
    with atomic_path(path) as tmp:
        if not cv2.imwrite(str(tmp), cv2.cvtColor(np.asarray(image_rgb), cv2.COLOR_RGB2BGR)):
            raise OSError(f"{path}: could not write PNG")

"""Rendering speed: frames per second of each view at 640×480, off-screen (Open3D legacy Visualizer, EGL).

Run: .venv/bin/python benchmarks/render.py [--frames N] [--size WxH] [--repeat R]

The scene: N frames of CMU clip 07_01 (walking) resampled to 30 fps, the default body's skin at the
renderer's 2 cm voxels, the skeleton, a floor grid and a 5 000-point cloud per frame (skin points with 1 cm
of noise). The cam0 view blends over a 640×480 PNG read from disk every frame (camera 0 of a synthetic
rig, with lens distortion, so undistortion is included). Per view, three figures:

- ``skin every frame``: the default — marching cubes for the skin on every frame (tracking.body);
- ``skin every 3``: ``--skin-every 3`` — the skin rebuilt every third frame, carried rigidly in between;
- ``render only``: the Open3D part alone (upload, draw, read back, composite), the meshes precomputed.

Each figure is the best of R passes over the N frames. A last line times the grid end to end as `render_video` runs it
(rendering, H.264 encoding with libx264, the file's rename).
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np

from app.render import RenderStyle, VideoFrames
from app.render_geometry import SkinSource
from app.render_input import poses_sequence
from app.video import VideoWriter
from stereo.rig import Camera, look_at
from tracking.bvh import read_bvh
from tracking.model_files import MOCAP_DIR

VIEWS = ("cam0", "side", "top", "grid")


def scene(n_frames: int, width: int, height: int, folder: Path):
    """A RenderSequence of the walk with clouds and a camera 0 whose images are one PNG on disk."""
    motion = read_bvh(MOCAP_DIR / "07" / "07_01.bvh")
    motion = motion.subset(np.arange(1, 1 + 4 * n_frames, 4))
    g, a = motion.global_poses(), motion.rotations
    rng = np.random.default_rng(0)
    skin = SkinSource(motion.skeleton, voxel_m=0.015, refresh_frames=10**9)  # one exact mesh, carried
    clouds = []
    for t in range(motion.n_frames):
        v = skin.mesh(t, g[t], a[t]).vertices
        pick = rng.choice(len(v), 5000, replace=len(v) < 5000)
        clouds.append((v[pick] + rng.normal(0, 0.01, (5000, 3))).astype(np.float32))
    centre = motion.root_positions.mean(axis=0)
    R, t = look_at(centre + np.array([3.0, -1.0, 0.6]), centre)
    K = np.array([[1.2 * height, 0, width / 2 + 7], [0, 1.2 * height, height / 2 - 5], [0, 0, 1.0]])
    cam = Camera("cam0", width, height, K, np.array([-0.15, 0.03, 0, 0, 0]), R, t)
    image = folder / "cam0.png"
    cv2.imwrite(str(image), rng.integers(0, 255, (height, width, 3), dtype=np.uint8))
    return poses_sequence(motion.skeleton, np.arange(motion.n_frames) / 30.0, g, a, fps=30.0,
                          clouds=tuple(clouds), camera0=cam, images0=(image,) * motion.n_frames)


def best_fps(frames: VideoFrames, n: int, repeat: int) -> float:
    frames.render(0)  # warm-up: first upload, shader compilation
    best = np.inf
    for _ in range(repeat):
        t0 = time.perf_counter()
        for t in range(n):
            frames.render(t)
        best = min(best, time.perf_counter() - t0)
    return n / best


class PrecomputedSkin:
    """A SkinSource stand-in returning meshes computed beforehand (to time the rendering alone)."""

    def __init__(self, sequence, voxel_m: float) -> None:
        source = SkinSource(sequence.skeleton, voxel_m=voxel_m)
        self.meshes = [source.mesh(t, sequence.global_poses[t], sequence.joint_angles[t])
                       for t in range(sequence.n_frames)]

    def mesh(self, t: int, *_: object):
        return self.meshes[t]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--frames", type=int, default=30)
    parser.add_argument("--size", default="640x480")
    parser.add_argument("--repeat", type=int, default=3)
    args = parser.parse_args()
    width, height = (int(v) for v in args.size.split("x"))
    with tempfile.TemporaryDirectory() as tmp:
        seq = scene(args.frames, width, height, Path(tmp))
        style = RenderStyle()
        precomputed = PrecomputedSkin(seq, style.voxel_m)
        for view in VIEWS:
            figures = []
            for refresh in (1, 3):
                with VideoFrames(seq, view, (width, height), RenderStyle(skin_refresh_frames=refresh)) as frames:
                    figures.append(best_fps(frames, seq.n_frames, args.repeat))
            with VideoFrames(seq, view, (width, height), style) as frames:
                frames.skin = precomputed
                figures.append(best_fps(frames, seq.n_frames, args.repeat))
            print(f"{view:5s} {width}x{height}: {figures[0]:5.1f} fps (skin every frame)  "
                  f"{figures[1]:5.1f} fps (skin every 3)  {figures[2]:5.1f} fps (render only)", flush=True)
        with VideoFrames(seq, "grid", (width, height), style) as frames:  # what render_video does
            t0 = time.perf_counter()
            with VideoWriter(Path(tmp) / "video.mp4", fps=30, size=(width, height)) as video:
                for t in range(seq.n_frames):
                    video.write(frames.render(t))
            elapsed = time.perf_counter() - t0
        print(f"grid  {width}x{height} + H.264 encode: {seq.n_frames / elapsed:5.1f} fps end to end "
              f"({seq.n_frames} frames, {(Path(tmp) / 'video.mp4').stat().st_size / 1e3:.0f} kB)")


if __name__ == "__main__":
    main()

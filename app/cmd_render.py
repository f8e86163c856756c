"""`strider render OUT -o video.mp4`: an H.264 video of a tracked output folder, rendered off-screen."""

from __future__ import annotations

import argparse
from pathlib import Path

from stereo.errors import InputError


def parse_size(text: str) -> tuple[int, int]:
    """``"640x480"`` → (640, 480); InputError naming --size otherwise."""
    try:
        w, h = (int(v) for v in text.lower().replace("×", "x").split("x"))
    except ValueError as e:
        raise InputError(f"--size: expected WIDTHxHEIGHT such as 640x480, found {text!r}") from e
    return w, h


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "render", help="render a tracked output folder to an MP4 video (off-screen, no display needed)",
        description="Draws the person's cloud (OUT/clouds/ if saved), the fitted skin, the skeleton and a floor "
        "grid with Open3D off-screen, seen from camera 0 over its images, from the side, from the top, or all "
        "three in a 2×2 grid, and writes an H.264 MP4 that browsers play.",
    )
    p.add_argument("output_dir", type=Path, metavar="OUT", help="output folder of `strider track` (poses.bvh …)")
    p.add_argument("-o", "--video", type=Path, metavar="VIDEO", help="the .mp4 to write (default OUT/video.mp4)")
    p.add_argument("--view", choices=("cam0", "side", "top", "grid"), default="grid",
                   help="what to show (default grid)")
    p.add_argument("--fps", type=float, help="frames per second of the video (default: the sequence's)")
    p.add_argument("--png-dir", type=Path, metavar="DIR", help="also write every frame as DIR/frame_NNNNNN.png")
    p.add_argument("--input", type=Path, metavar="DIR",
                   help="the input folder, for camera 0 (default: the one recorded in OUT/track.json)")
    p.add_argument("--size", default="640x480", help="video size WIDTHxHEIGHT in pixels, even (default 640x480)")
    p.add_argument("--skin-every", type=int, default=1, metavar="N",
                   help="rebuild the skin mesh every N frames and move it rigidly in between (faster; default 1)")
    p.add_argument("-q", "--quiet", action="store_true", help="no progress output")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from app.render import RenderStyle, render_video

    if args.fps is not None and not args.fps > 0:
        raise InputError(f"--fps: must be positive, found {args.fps}")
    if args.skin_every < 1:
        raise InputError(f"--skin-every: must be at least 1, found {args.skin_every}")
    video = args.video if args.video is not None else args.output_dir / "video.mp4"
    n = render_video(args.output_dir, video, input_dir=args.input, view=args.view, quiet=args.quiet,
                     fps=args.fps, png_dir=args.png_dir, size=parse_size(args.size),
                     style=RenderStyle(skin_refresh_frames=args.skin_every))
    if not args.quiet:
        print(f"rendered {n} frames → {video}")
    return 0

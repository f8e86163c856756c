"""``strider synth CLIP.bvh -o DIR``: render a synthetic trinocular sequence with ground truth (app.synth)."""

from __future__ import annotations

import argparse
from pathlib import Path

from app.synth import SynthOptions, synthesize


def _size(text: str) -> tuple[int, int]:
    try:
        w, h = (int(v) for v in text.lower().split("x"))
    except ValueError as e:
        raise argparse.ArgumentTypeError(f"expected WIDTHxHEIGHT such as 640x480, found {text!r}") from e
    return w, h


def _point(text: str) -> tuple[float, float, float]:
    try:
        x, y, z = (float(v) for v in text.split(","))
    except ValueError as e:
        raise argparse.ArgumentTypeError(f"expected X,Y,Z in metres such as 0,4,3, found {text!r}") from e
    return x, y, z


D = SynthOptions  # the defaults live on the options record (class attributes of its fields)


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "synth",
        help="render a synthetic trinocular sequence (images, rig, background, truth) from a mocap clip",
        description="Pose the soft-object body by a BVH clip resampled to the camera rate, walk it across the "
        "view of a Digiclops-like L-shaped trinocular rig (640×480, 10 cm baselines, camera 1 beside camera "
        "0, camera 2 above it) in a textured room, and write DIR in the input-folder layout: rig.yaml, "
        "<camera>/NNNNNN.jpg, background/<camera>.png and truth/ (joints.csv, poses.bvh, body.json, "
        "meta.json). The same options give the same bytes.",
    )
    p.add_argument("clip", type=Path, metavar="CLIP.bvh", nargs="?", help="the motion (CMU BVH clip); not with --board")
    g = p.add_argument_group("calibration boards (app.synth_board)")
    g.add_argument("--board", default=None, metavar="SPEC", help="render a calibration-board sequence instead "
                   "(charuco:COLSxROWS:SQUARE_M:MARKER_M[:DICT] or chessboard:COLSxROWS:SQUARE_M): --poses boards "
                   "2-5 m from camera 0, tilted up to 50°, image 0 lying on the floor; DIR/truth_rig.yaml the truth")
    g.add_argument("--poses", type=int, default=25, help="board poses with --board (%(default)s)")
    p.add_argument("-o", "--output", type=Path, required=True, metavar="DIR", help="output folder")
    g = p.add_argument_group("motion")
    g.add_argument("--fps", type=float, default=None, help="frame rate (default 14, or the --rig-yaml file's)")
    g.add_argument("--frames", type=int, default=None, help="frame count (default: as many as the clip allows)")
    g.add_argument("--start", type=float, default=0.0, metavar="S",
                   help="seconds into the clip (after its reference and empty frames) of frame 0 (default 0)")
    g.add_argument("--distance", type=float, default=D.distance_m, metavar="D",
                   help="metres from camera 0 (along its horizontal viewing direction) to the middle of the "
                   "walk (default %(default)s)")
    g.add_argument("--heading", type=float, default=D.heading_deg, metavar="DEG",
                   help="walking direction in degrees from camera 0's image-right axis: 0 crosses the view "
                   "left to right, negative comes diagonally towards the camera, positive goes away "
                   "(default %(default)s)")
    g.add_argument("--turn", type=float, default=D.turn_deg, metavar="DEG",
                   help="bend the walk into an arc that turns by DEG degrees (positive: to the left) over the "
                   "sequence (default %(default)s: straight)")
    g.add_argument("--treadmill", action="store_true",
                   help="walk in place, as on a treadmill: the body's mean horizontal velocity is removed "
                   "(sway and bounce stay); --heading is then the direction the person faces")
    g.add_argument("--height", type=float, default=None, metavar="M",
                   help="body height in metres (rest pose, soles to crown); the skeleton and its track are "
                   "scaled (default: the clip subject's own size)")
    g.add_argument("--body-shape", type=Path, default=None, metavar="JSON",
                   help="girths of the body: a JSON file holding an object of BodyShape parameters (or another "
                   "sequence's truth/body.json); missing parameters take the defaults")
    g.add_argument("--body-model", choices=("soft", "capsules"), default=D.body_model,
                   help="the person rendered: soft = the tracker's own soft-object body (in-model); capsules = "
                   "a differently built surface on the same skeleton (tapered capsule limbs, rounded-box trunk "
                   "and feet, smooth-min blends; app.synth_capsule_body), to measure model mismatch "
                   "(default %(default)s; --body-shape is for soft only)")
    g.add_argument("--blend", type=Path, default=None, metavar="OTHER.bvh",
                   help="move into this second clip (e.g. walk → run), phase-matched at the heel strikes")
    g.add_argument("--blend-at", type=int, default=None, metavar="S", help="output frame where the blend starts")
    g.add_argument("--blend-frames", type=int, default=D.blend_frames, metavar="K",
                   help="blend length in frames (%(default)s)")
    g = p.add_argument_group("cameras and look")
    g.add_argument("--rig-yaml", type=Path, default=None, help="render through the cameras of this rig.yaml "
                   "instead of the built-in Digiclops-like rig (camera 0 places the walk)")
    g.add_argument("--camera-height", type=float, default=D.camera_height_m, metavar="M",
                   help="height of camera 0 (%(default)s m)")
    g.add_argument("--baseline", type=float, default=D.baseline_m, metavar="M",
                   help="stereo baselines (%(default)s m)")
    g.add_argument("--size", type=_size, default=(D.width, D.height), metavar="WxH", help="image size (640x480)")
    g.add_argument("--hfov", type=float, default=D.hfov_deg, metavar="DEG",
                   help="horizontal field of view (%(default)s°)")
    g.add_argument("--seed", type=int, default=D.seed, help="seed of the sensor noise (and, by default, textures)")
    g.add_argument("--texture-seed", type=int, default=None, help="seed of the body's and room's textures")
    g.add_argument("--texture-contrast", type=float, default=D.texture_contrast, metavar="C",
                   help="contrast of the body's texture (%(default)s; 0: plain garments, as untextured renders)")
    g.add_argument("--exposure", type=float, default=D.exposure,
                   help="exposure factor (%(default)s: a dark image, §4.1)")
    g.add_argument("--noise", type=float, default=D.noise,
                   help="sensor noise factor (%(default)s: read + shot noise; 0: none)")
    g.add_argument("--motion-blur", type=float, default=D.motion_blur, metavar="S",
                   help="the shutter stays open for this fraction of the frame interval (%(default)s: none)")
    g.add_argument("--shadows", action="store_true",
                   help="the body casts its shadow on the floor and the wall (off: the room is lit everywhere)")
    g.add_argument("--light", type=_point, default=None, metavar="X,Y,Z",
                   help="the point light's world position in metres (default: 1.4 m above camera 0, behind it)")
    g.add_argument("--format", choices=("jpg", "png"), default=D.image_format, help="image format (%(default)s)")
    g.add_argument("--jpeg-quality", type=int, default=D.jpeg_quality, help="JPEG quality (%(default)s)")
    g.add_argument("--voxel", type=float, default=D.voxel_m, metavar="M", help="skin mesh voxel (%(default)s m)")
    p.add_argument("--overwrite", action="store_true", help="replace DIR if it exists")
    p.add_argument("--quiet", action="store_true", help="no progress on the terminal")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    if args.board is not None or args.clip is None:
        from app.synth_board import run_board

        return run_board(args)
    opts = SynthOptions(
        clip=args.clip, output=args.output, fps=args.fps, frames=args.frames, start_s=args.start,
        distance_m=args.distance, heading_deg=args.heading, turn_deg=args.turn, treadmill=args.treadmill,
        seed=args.seed, texture_seed=args.texture_seed, texture_contrast=args.texture_contrast,
        height_m=args.height, body_shape=args.body_shape, body_model=args.body_model, rig_yaml=args.rig_yaml,
        camera_height_m=args.camera_height, baseline_m=args.baseline,
        width=args.size[0], height=args.size[1], hfov_deg=args.hfov, blend=args.blend, blend_at=args.blend_at,
        blend_frames=args.blend_frames, exposure=args.exposure, noise=args.noise, shadows=args.shadows,
        motion_blur=args.motion_blur, light_m=args.light, image_format=args.format,
        jpeg_quality=args.jpeg_quality, voxel_m=args.voxel, overwrite=args.overwrite, quiet=args.quiet,
    )
    result = synthesize(opts)
    if not args.quiet:
        print(f"synth: {result.frames} frames → {result.output} ({result.seconds_per_frame * 1000:.0f} ms/frame)")
    return 0

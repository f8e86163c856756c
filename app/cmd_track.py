"""`strider track DIR -o OUT`: images → clouds → poses, with the exports and the video."""

from __future__ import annotations

import argparse
from pathlib import Path


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "track", help="track a person through an input folder (images + rig.yaml) end to end",
        description="Stereo clouds from the image triples, then the deterministic tracker of Urtasun & Fua "
        "(recursive global pose, batch fit of Eq. 7). Writes joints.csv, angles.csv, track.json, poses.bvh "
        "and video.mp4 into OUT.",
    )
    p.add_argument("input_dir", type=Path, metavar="DIR", help="input folder: rig.yaml and one folder per camera")
    p.add_argument("-o", "--output", type=Path, required=True, metavar="OUT", help="output folder")
    p.add_argument("--style", choices=("steady", "variable"), default="variable",
                   help="one α for the sequence (Eq. 8) or one per window of frames (Eq. 10; default)")
    p.add_argument("--window", type=int, default=2, help="frames per α window in the variable style (default 2)")
    p.add_argument("--no-motion-model", action="store_true",
                   help="the baseline of §4.1: each frame fitted over all joint angles separately")
    p.add_argument("--method", choices=("deterministic", "particle", "annealed"), default="deterministic",
                   help="deterministic least squares (default), CONDENSATION over (μ, α, G), or an annealed "
                   "particle filter over all joint angles")
    p.add_argument("--particles", type=int, default=500, help="particles for --method particle/annealed")
    p.add_argument("--layers", type=int, default=5, help="annealing layers for --method annealed")
    p.add_argument("--model", default="multi", help="motion model: walk, run, multi (default) or a .npz path")
    p.add_argument("--skeleton", type=Path, metavar="BVH",
                   help="use this BVH's bone lengths instead of the generic skeleton scaled to the stature")
    p.add_argument("--height", type=float, metavar="M",
                   help="the person's stature in metres (default: from the clouds)")
    p.add_argument("--init-phase", type=float, metavar="MU", help="phase μ of the first frame, in [0, 1)")
    p.add_argument("--heading", type=float, metavar="DEG",
                   help="walking direction in degrees (0 = towards −Y, 90 = towards +X); default from the clouds")
    p.add_argument("--iterations", type=int, default=15, help="maximum Levenberg–Marquardt iterations (default 15)")
    p.add_argument("--max-points", type=int, default=None,
                   help="points per frame used for fitting (default: the tracker's, 3000)")
    p.add_argument("--seed", type=int, default=0, help="seed of every random choice (default 0)")
    p.add_argument("--workers", type=int, default=None, metavar="N",
                   help="tracking worker processes besides the main one (default: the cores less one; 0: none); "
                        "the results do not depend on it")
    p.add_argument("--no-video", action="store_true", help="do not render OUT/video.mp4")
    p.add_argument("--view", choices=("cam0", "side", "top", "grid"), default="grid", help="video view (default grid)")
    p.add_argument("--save-clouds", action="store_true", help="also write OUT/clouds/NNNNNN.ply")
    p.add_argument("--overwrite", action="store_true", help="replace OUT if it exists")
    p.add_argument("-q", "--quiet", action="store_true", help="no progress output")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    import math

    from app.pipeline import TrackJob, run_track
    from stereo.errors import InputError
    from tracking.tracker import TrackerOptions

    if args.init_phase is not None and not 0 <= args.init_phase < 1:
        raise InputError(f"--init-phase: expected a phase in [0, 1), found {args.init_phase}")
    if args.height is not None and not 0.5 < args.height < 2.6:
        raise InputError(f"--height: expected a stature in metres (0.5–2.6), found {args.height}")
    for name in ("iterations", "max_points", "particles", "layers", "window"):
        if getattr(args, name) is not None and getattr(args, name) < 1:
            raise InputError(f"--{name.replace('_', '-')}: must be at least 1, found {getattr(args, name)}")
    if args.workers is not None and args.workers < 0:
        raise InputError(f"--workers: must be at least 0, found {args.workers}")
    skeleton = None
    if args.skeleton is not None:
        from tracking.bvh import read_bvh

        skeleton = read_bvh(args.skeleton).skeleton
        check_skeleton(skeleton, args.skeleton, args.model)
    options = TrackerOptions(
        style=args.style, use_motion_model=not args.no_motion_model, window_frames=args.window,
        max_iterations=args.iterations, max_points=args.max_points or TrackerOptions.max_points,
        init_phase=args.init_phase,
        heading=None if args.heading is None else math.radians(args.heading), height_m=args.height,
        skeleton=skeleton, seed=args.seed, workers=args.workers,
    )
    job = TrackJob(input_dir=args.input_dir, output_dir=args.output, model=args.model, options=options,
                   method=args.method, particles=args.particles, layers=args.layers, video=not args.no_video,
                   video_view=args.view, save_clouds=args.save_clouds, overwrite=args.overwrite, quiet=args.quiet)
    run_track(job)
    return 0


def check_skeleton(skeleton, path: Path, model_name: str) -> None:
    """InputError naming ``path`` unless the skeleton has the CMU joints the body and the motion model use."""
    from stereo.errors import InputError
    from tracking.motion_model import load_motion_model
    from tracking.skeleton import require_cmu_joints

    require_cmu_joints(skeleton, str(path))
    try:
        load_motion_model(model_name).skeleton_slots(skeleton)
    except (KeyError, ValueError) as e:
        raise InputError(f"{path}: --skeleton does not fit the motion model: {e}") from e

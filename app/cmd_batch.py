"""`strider batch CAPTURES_DIR -o RESULTS_DIR`: track every capture of a folder on a Dask cluster (app.batch)."""

from __future__ import annotations

import argparse
from pathlib import Path


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "batch", help="track every capture (subfolder with a rig.yaml) of a folder, on a local or remote Dask "
        "cluster, resumably",
        description="One `strider track` task per capture of CAPTURES_DIR (each subfolder holding a rig.yaml), "
        "run on Dask distributed: a local cluster of --workers processes on loopback, or the scheduler at "
        "--scheduler. Each capture's results appear in RESULTS_DIR/<capture>/ when complete (batch.json is "
        "the completeness marker); RESULTS_DIR/summary.csv has one row per capture. A rerun skips captures "
        "already done with the same input and settings. Exit status 1 when any capture failed.",
    )
    p.add_argument("captures_dir", type=Path, metavar="CAPTURES_DIR", help="folder of input folders")
    p.add_argument("-o", "--output", type=Path, required=True, metavar="RESULTS_DIR", help="results folder")
    g = p.add_argument_group("cluster")
    g.add_argument("--workers", type=int, metavar="N", default=2,
                   help="worker processes of the local cluster, one capture at a time each (default 2)")
    g.add_argument("--scheduler", metavar="ADDRESS",
                   help="use the Dask scheduler at ADDRESS (tcp://host:8786) instead of a local cluster")
    g.add_argument("--retries", type=int, metavar="K", default=2,
                   help="extra attempts of a capture whose task raised an unexpected error or whose worker "
                   "died (default 2; with --scheduler, worker deaths follow that scheduler's "
                   "distributed.scheduler.allowed-failures)")
    g.add_argument("--threads", type=int, metavar="T", default=1,
                   help="BLAS / OpenMP / OpenCV threads per worker (default 1)")
    g.add_argument("--connect-timeout", type=float, default=10.0, metavar="S",
                   help="seconds to wait for the --scheduler (default 10)")
    g = p.add_argument_group("tracking (as in `strider track`, the same for every capture)")
    g.add_argument("--style", choices=("steady", "variable"), default="variable",
                   help="one α for the sequence (Eq. 8) or one per window of frames (Eq. 10; default)")
    g.add_argument("--window", type=int, default=2, help="frames per α window in the variable style (default 2)")
    g.add_argument("--no-motion-model", action="store_true", help="the per-frame baseline of §4.1")
    g.add_argument("--method", choices=("deterministic", "particle", "annealed"), default="deterministic",
                   help="tracking method (default deterministic)")
    g.add_argument("--particles", type=int, default=500, help="particles for --method particle/annealed")
    g.add_argument("--layers", type=int, default=5, help="annealing layers for --method annealed")
    g.add_argument("--model", default="multi", help="motion model: walk, run, multi (default) or a .npz path")
    g.add_argument("--iterations", type=int, default=15, help="maximum Levenberg–Marquardt iterations (default 15)")
    g.add_argument("--max-points", type=int, default=None,
                   help="points per frame used for fitting (default: the tracker's, 3000)")
    g.add_argument("--seed", type=int, default=0, help="seed of every random choice (default 0)")
    g.add_argument("--video", action="store_true", help="also render RESULTS_DIR/<capture>/video.mp4 (off: "
                   "rendering costs about as much as tracking; `strider render` can make it later)")
    g.add_argument("--view", choices=("cam0", "side", "top", "grid"), default="grid", help="video view (default grid)")
    g.add_argument("--save-clouds", action="store_true", help="also write RESULTS_DIR/<capture>/clouds/NNNNNN.ply")
    p.add_argument("-q", "--quiet", action="store_true", help="no progress output")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    import logging

    from app.batch import BatchJob, run_batch
    from app.pipeline import TrackJob
    from stereo.errors import InputError
    from tracking.motion_model import load_motion_model
    from tracking.tracker import TrackerOptions

    for name in ("iterations", "max_points", "particles", "layers", "window", "workers", "threads"):
        if getattr(args, name) is not None and getattr(args, name) < 1:
            raise InputError(f"--{name.replace('_', '-')}: must be at least 1, found {getattr(args, name)}")
    if args.retries < 0:
        raise InputError(f"--retries: must be at least 0, found {args.retries}")
    if args.connect_timeout <= 0:
        raise InputError(f"--connect-timeout: must be positive, found {args.connect_timeout}")
    load_motion_model(args.model)  # a bad --model is one error here, not one failed task per capture
    options = TrackerOptions(style=args.style, use_motion_model=not args.no_motion_model, window_frames=args.window,
                             max_iterations=args.iterations,
                             max_points=args.max_points or TrackerOptions.max_points, seed=args.seed,
                             workers=args.threads - 1)  # each capture on its worker's --threads cores
    track = TrackJob(input_dir=Path(), output_dir=Path(), model=args.model, options=options, method=args.method,
                     particles=args.particles, layers=args.layers, video=args.video, video_view=args.view,
                     save_clouds=args.save_clouds, quiet=True)
    job = BatchJob(captures_dir=args.captures_dir, results_dir=args.output, track=track, workers=args.workers,
                   scheduler=args.scheduler, retries=args.retries, threads=args.threads,
                   connect_timeout_s=args.connect_timeout, quiet=args.quiet)
    import distributed  # noqa: F401  (configures its loggers on import; quieten them after that)

    if not args.verbose:  # Dask's INFO lines (cluster start, connections) would drown the progress line
        logging.getLogger("distributed").setLevel(logging.ERROR if args.quiet else logging.WARNING)
    results = run_batch(job)
    counts = {s: sum(1 for r in results if r.status == s) for s in ("done", "failed", "skipped")}
    if not args.quiet:
        for r in results:
            if r.status == "failed":
                print(f"failed: {r.capture}: {r.reason}")
        print(f"batch: {counts['done']} done, {counts['failed']} failed, {counts['skipped']} skipped "
              f"→ {args.output / 'summary.csv'}")
    return 1 if counts["failed"] else 0

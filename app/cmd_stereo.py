"""`strider stereo DIR -o CLOUDS`: the person's cloud of every frame as PLY files, plus summary.json.

CLOUDS/NNNNNN.ply holds frame NNNNNN's cloud (world frame, metres, colours from camera 0);
CLOUDS/summary.json the points per frame and the milliseconds per frame of every stage. The folder is
filled under a temporary name beside CLOUDS and renamed when complete: an interrupted run leaves no CLOUDS.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
from pathlib import Path


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "stereo", help="trinocular stereo: one person cloud (PLY) per frame of an input folder",
        description="Rectify the pairs (cam0, cam1) and (cam0, cam2), match them with semi-global block "
        "matching, fuse the two pairs' depths, cut out the person (background subtraction, depth gate, "
        "outlier removal, largest cluster) and write CLOUDS/NNNNNN.ply and CLOUDS/summary.json.",
    )
    p.add_argument("input_dir", type=Path, metavar="DIR", help="input folder: rig.yaml and one folder per camera")
    p.add_argument("-o", "--output", type=Path, required=True, metavar="CLOUDS", help="output folder")
    p.add_argument("--min-depth", type=float, default=1.5, metavar="M", help="nearest depth searched (default 1.5 m)")
    p.add_argument("--max-depth", type=float, default=None, metavar="M",
                   help="farthest depth searched (default 8 m, or where the rig's widest pair sees 8 px of disparity "
                        "if that is farther)")
    p.add_argument("--voxel", type=float, default=0.02, metavar="M", help="cloud spacing (default 0.02 m; 0 = all)")
    p.add_argument("--block", type=int, default=5, help="SGBM block size in pixels, odd (default 5)")
    p.add_argument("--mode", choices=("sgbm_3way", "sgbm", "hh", "hh4"), default="sgbm_3way",
                   help="SGBM variant (default sgbm_3way)")
    p.add_argument("--full-frame", action="store_true", help="match whole images, not only the person's box")
    p.add_argument("--frames", metavar="A:B", help="only frames A..B-1 (Python slice, e.g. 0:20)")
    p.add_argument("--overwrite", action="store_true", help="replace CLOUDS if it exists")
    p.add_argument("-q", "--quiet", action="store_true", help="no progress output")
    p.set_defaults(func=run)


def _frame_range(text: str | None, n: int) -> range:
    from stereo.errors import InputError

    if text is None:
        return range(n)
    try:
        parts = [int(s) if s.strip() else None for s in text.split(":")]
        if len(parts) not in (2, 3):
            raise ValueError
    except ValueError as e:
        raise InputError(f"--frames: expected A:B (e.g. 0:20), found '{text}'") from e
    return range(n)[slice(*parts)]


def run(args: argparse.Namespace) -> int:
    from app.atomic import OutputFolder, write_text_atomic
    from app.progress import Progress
    from stereo.errors import InputError
    from stereo.frames import open_input_folder, read_frame
    from stereo.pipeline import StereoConfig, StereoProcessor, write_cloud_ply
    from stereo.segment import CleanParams

    if args.block < 1 or args.block % 2 == 0:
        raise InputError(f"--block: expected an odd number of pixels, found {args.block}")
    if not 0 < args.min_depth or (args.max_depth is not None and not args.min_depth < args.max_depth):
        raise InputError(f"--min-depth/--max-depth: need 0 < min < max, found {args.min_depth}, {args.max_depth}")
    if args.voxel < 0:
        raise InputError(f"--voxel: expected a spacing ≥ 0 m, found {args.voxel}")
    final = Path(args.output)
    if final.exists() and not args.overwrite:
        raise InputError(f"{final}: output folder exists (use --overwrite to replace it)")
    folder = open_input_folder(args.input_dir)
    frames = _frame_range(args.frames, folder.n_frames)
    config = StereoConfig(min_depth_m=args.min_depth, max_depth_m=args.max_depth, block_size=args.block,
                          mode=args.mode, use_roi=not args.full_frame, clean=CleanParams(voxel_m=args.voxel))

    out = OutputFolder(final, overwrite=args.overwrite)
    tmp = out.tmp
    try:
        points, raw, stage_ms = [], [], {}
        with StereoProcessor.for_folder(folder, config) as proc, \
                Progress("stereo", len(frames), quiet=args.quiet) as progress:
            for index in frames:
                cloud = proc.process(read_frame(folder, index), frame=index)
                write_cloud_ply(tmp / f"{index:06d}.ply", cloud)
                points.append(len(cloud.points))
                raw.append(cloud.n_raw)
                for k, v in cloud.timings_ms.items():
                    stage_ms.setdefault(k, []).append(round(v, 3))
                progress.step(note=f"{len(cloud.points)} points")
        summary = {
            "input": str(folder.root), "frames": list(frames), "fps": folder.rig.fps,
            "points_per_frame": points, "raw_points_per_frame": raw,
            "empty_frames": [i for i, n in zip(frames, points, strict=True) if n == 0],
            "ms_per_frame": stage_ms,
            "ms_mean": {k: round(sum(v) / len(v), 3) for k, v in stage_ms.items() if v},
            "config": dataclasses.asdict(config),
        }
        write_text_atomic(tmp / "summary.json", json.dumps(summary, indent=1) + "\n")
        out.commit()
    finally:
        out.abort()
    if not args.quiet:
        mean = summary["ms_mean"].get("total", 0.0)
        print(f"wrote {len(frames)} clouds to {final} ({mean:.0f} ms per frame)")
    return 0

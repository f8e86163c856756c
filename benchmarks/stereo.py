"""Speed of the stereo stage: milliseconds per frame triple, per stage, on sample_data/walk.

Frames are decoded first (reading JPEGs is not the stage's cost); the processor (rectification maps,
matchers) is built once; every frame is processed ``--repeat`` times and each stage's figure is the best
of the repeats, averaged over the frames — the machine is shared, so the best repeat is the one least
disturbed by other jobs. Prints a table and ends with ``stereo ms/frame: X`` (the total).

    .venv/bin/python benchmarks/stereo.py [DIR] [--frames 10] [--repeat 3] [--sequential] [--full-frame]
                                          [--cluster dbscan|dbscan_full|grid]

It also prints the CPU time of all threads per frame, a figure that other jobs on a shared machine
disturb far less than wall time.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from stereo.frames import open_input_folder, read_frame  # noqa: E402
from stereo.pipeline import StereoConfig, StereoProcessor  # noqa: E402
from stereo.segment import CleanParams  # noqa: E402

ROWS = (("rectify", "rectification (4 remaps + grey)"), ("mask", "background mask + ROI"),
        ("sgbm_h", "SGBM + refinement, pair (cam0, cam1)"), ("sgbm_v", "SGBM + refinement, pair (cam0, cam2)"),
        ("sgbm", "both pairs, wall time"), ("fuse", "fusion + depth gate + points"),
        ("filter", "voxel + outliers + DBSCAN"), ("total", "total"))


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("folder", nargs="?", type=Path, default=ROOT / "sample_data" / "walk")
    ap.add_argument("--frames", type=int, default=10, help="frames spread over the sequence (default 10)")
    ap.add_argument("--repeat", type=int, default=3, help="runs per frame; the best is kept (default 3)")
    ap.add_argument("--sequential", action="store_true", help="run the two pairs one after the other")
    ap.add_argument("--full-frame", action="store_true", help="match whole images, not the person's box")
    ap.add_argument("--cluster", choices=("dbscan", "dbscan_full", "grid"), default="dbscan",
                    help="largest-cluster method (default dbscan: on 3 cm cells)")
    args = ap.parse_args()

    folder = open_input_folder(args.folder)
    idx = np.unique(np.linspace(0, folder.n_frames - 1, min(args.frames, folder.n_frames)).round().astype(int))
    frames = [read_frame(folder, int(i)) for i in idx]
    config = StereoConfig(parallel=not args.sequential, use_roi=not args.full_frame,
                          clean=CleanParams(cluster=args.cluster))
    best: dict[str, list[float]] = {}
    points, cpu = [], []
    with StereoProcessor.for_folder(folder, config) as proc:
        proc.process(frames[0])  # warm-up: Open3D and OpenCV initialise lazily
        for images in frames:
            runs, cpu_runs = [], []
            for _ in range(args.repeat):
                c0 = time.process_time()
                runs.append(proc.process(images))
                cpu_runs.append((time.process_time() - c0) * 1e3)
            for key, _ in ROWS:
                best.setdefault(key, []).append(min(r.timings_ms[key] for r in runs))
            points.append(len(runs[0].points))
            cpu.append(min(cpu_runs))
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    print(f"{folder.root}: {len(frames)} frames × {args.repeat} runs, {np.mean(points):.0f} points per cloud, "
          f"{'sequential' if args.sequential else 'two threads'}, {'full frame' if args.full_frame else 'ROI'}, "
          f"{args.cluster}, load average {load:.1f}")
    for key, label in ROWS:
        print(f"  {label:<40} {np.mean(best[key]):7.1f} ms")
    print(f"  {'CPU time of all threads (not wall)':<40} {np.mean(cpu):7.1f} ms")
    print(f"stereo ms/frame: {np.mean(best['total']):.1f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())

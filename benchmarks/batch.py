"""Batch throughput: captures per minute of `strider batch` with 1 and 2 local Dask workers, and the ratio.

Run: .venv/bin/python benchmarks/batch.py [--captures N] [--frames F] [--size WxH]

N synthetic captures (default 6) of F frames (default 10) at 640×480 are rendered first (CMU clips 07_01 and
02_01, one seed each), then the same folder is processed twice with the tracker's default settings (no
video): with ``--workers 1`` and with ``--workers 2``, each into a fresh results folder. Each figure is the
wall time of :func:`app.batch.run_batch`, as the command runs it: local cluster start, the workers' first
imports, every capture, the summary. Scaling efficiency = (captures/min with 2) / (2 × captures/min with 1).
The last lines give the mean task time per capture (its stereo + tracking + exports on its worker) and the
CPU time per capture of the whole run (the workers' CPU is counted when they exit): when the task time grows
with two workers but the CPU time does not, the cores were busy with other jobs, not the batch with itself.
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from pathlib import Path

# Python puts this script's folder first on sys.path, where benchmarks/stereo.py would shadow the stereo package.
sys.path[:] = [p for p in sys.path if Path(p or ".").resolve() != Path(__file__).resolve().parent]

from app.batch import BatchJob, run_batch  # noqa: E402
from app.pipeline import TrackJob  # noqa: E402
from app.synth import SynthOptions, synthesize  # noqa: E402
from tracking.model_files import MOCAP_DIR  # noqa: E402


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--captures", type=int, default=6)
    parser.add_argument("--frames", type=int, default=10)
    parser.add_argument("--size", default="640x480")
    args = parser.parse_args()
    width, height = (int(v) for v in args.size.split("x"))
    load_before = os.getloadavg()[0]
    clips = (MOCAP_DIR / "07" / "07_01.bvh", MOCAP_DIR / "02" / "02_01.bvh")
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp) / "captures"
        clock = time.perf_counter()
        for i in range(args.captures):
            synthesize(SynthOptions(clip=clips[i % 2], output=root / f"capture_{i:02d}", frames=args.frames,
                                    seed=i + 1, width=width, height=height, quiet=True))
        print(f"rendered {args.captures} captures of {args.frames} frames at {width}x{height} "
              f"in {time.perf_counter() - clock:.0f} s")
        track = TrackJob(input_dir=Path(), output_dir=Path(), video=False, quiet=True)
        rate, task_s, cpu = {}, {}, {}
        for workers in (1, 2):
            job = BatchJob(captures_dir=root, results_dir=Path(tmp) / f"results_{workers}", track=track,
                           workers=workers, quiet=True)
            clock, before = time.perf_counter(), os.times()
            results = run_batch(job)
            wall, after = time.perf_counter() - clock, os.times()
            cpu[workers] = sum(getattr(after, k) - getattr(before, k)
                               for k in ("user", "system", "children_user", "children_system")) / len(results)
            assert all(r.status == "done" for r in results), [r for r in results if r.status != "done"]
            rate[workers] = len(results) / wall * 60.0
            task_s[workers] = sum(r.seconds for r in results) / len(results)
            print(f"workers {workers}: {len(results)} captures in {wall:.1f} s = {rate[workers]:.2f} captures/min")
        print(f"speed-up 2 vs 1 workers: {rate[2] / rate[1]:.2f}x, scaling efficiency {rate[2] / (2 * rate[1]):.0%}")
        print(f"mean task time per capture: {task_s[1]:.1f} s with 1 worker, {task_s[2]:.1f} s with 2; "
              f"CPU time per capture (client, scheduler and workers): {cpu[1]:.1f} s and {cpu[2]:.1f} s")
        print(f"load average {load_before:.1f} before, {os.getloadavg()[0]:.1f} after, on {os.cpu_count()} cores")


if __name__ == "__main__":
    main()

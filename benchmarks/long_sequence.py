"""Long sequences: a 1 000-frame walk runs to the end and peak memory stays flat with length (issue 9).

    .venv/bin/python benchmarks/long_sequence.py [--frames 1000] [--base 100] [--part tracker|stereo|all]

Two halves, each run at ``--base`` and ``--frames`` frames in a fresh child process (so one run's peak does
not hide the other's), with tracemalloc on from the start (the input counts) and the child's peak RSS:

- **tracker**: :func:`tracking.tracker.track_sequence` (default options) on clouds sampled from a posed body —
  the generic skeleton scaled to 1.75 m walking a straight line at 1.3 m/s by the walking model's mean style
  (one gait cycle every 16 frames at 14 Hz), points on the side of the skin facing a camera that travels with
  the walker, 1 cm noise, cut to the tracker's 1 500 points as `strider track` keeps them. Nothing is
  cached: every frame's cloud is drawn afresh, then handed to the tracker as `strider track` does
  (app.pipeline.tracker_input). Prints lower-body MPJPE over the first and the last 100 frames
  (a third of the sequence when shorter): drift.
- **stereo**: :func:`app.pipeline.compute_clouds` over an input folder whose frames are symlinks into
  ``sample_data/walk`` played back and forth (0…27, 26…1, 0…), i.e. the image side of `strider track`
  (clouds cut as they are produced to the tracker's 1 500 points, as `strider track` does).

Prints one line per run and the ratio of the long run's peaks to the base run's (the issue asks ≤ 1.5×).
"""

from __future__ import annotations

import argparse
import json
import resource
import shutil
import subprocess
import sys
import tempfile
import time
import tracemalloc
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

SAMPLE = ROOT / "sample_data" / "walk"
FPS = 14.0
PERIOD = 16  # frames per gait cycle
SPEED_MPS = 1.3


class WalkingClouds:
    """Clouds (float32 (N, 3), world m) and true joints of a straight walk of any length, drawn frame by frame.

    The body is posed once per phase of the cycle (``PERIOD`` poses, skin sampled on the side facing a camera
    that moves with the walker); frame t is pose t mod PERIOD moved t·v/fps along +X, with fresh noise.
    """

    def __init__(self, *, points: int = 2000, noise_m: float = 0.01, seed: int = 0) -> None:
        from tracking.body import BodyModel
        from tracking.motion_model import load_motion_model
        from tracking.skeleton import forward_kinematics, generic_skeleton

        model = load_motion_model("walk")
        self.skeleton = generic_skeleton(1.75)
        body = BodyModel(self.skeleton)
        walk = np.array([a == "walk" for a in model.cycle_activity])
        alpha = model.cycle_coefficients[walk].mean(axis=0)
        self.angles = model.joint_angles(model.theta(np.arange(PERIOD) / PERIOD, alpha), self.skeleton)
        self.g0 = np.zeros((PERIOD, 6))
        self.g0[:, 5] = np.pi / 2  # heading: walking towards +X
        self.rng = np.random.default_rng(seed)
        self.noise_m = noise_m
        view = np.array([0.0, -3.5, 1.2])
        self.local = []
        for k in range(PERIOD):
            pts, part = body.sample_skin(self.g0[k], self.angles[k], 2 * points, self.rng)
            _, grad = body.field_and_gradient(self.g0[k], self.angles[k], pts, part)
            normals = -grad / np.linalg.norm(grad, axis=1, keepdims=True)
            self.local.append(pts[np.sum(normals * (view - pts), axis=1) > 0][:points])
        self.lift = -min(float(c[:, 2].min()) for c in self.local)  # soles on the floor
        _, self._joints = forward_kinematics(self.skeleton, self.g0, self.angles)

    def shift(self, t: int) -> np.ndarray:
        return np.array([SPEED_MPS * t / FPS, 0.0, self.lift])

    def cloud(self, t: int) -> np.ndarray:
        c = self.local[t % PERIOD]
        return (c + self.shift(t) + self.rng.normal(scale=self.noise_m, size=c.shape)).astype(np.float32)

    def truth(self, n_frames: int) -> np.ndarray:
        """(T, J, 3) true joint positions, world m."""
        t = np.arange(n_frames)
        return self._joints[t % PERIOD] + np.stack([self.shift(int(k)) for k in t])[:, None, :]


def looped_input_folder(root: Path, n_frames: int) -> Path:
    """An input folder of ``n_frames`` frames: symlinks into sample_data/walk played back and forth."""
    n = len(list((SAMPLE / "cam0").iterdir()))
    order = list(range(n)) + list(range(n - 2, 0, -1))
    root.mkdir(parents=True)
    shutil.copy(SAMPLE / "rig.yaml", root / "rig.yaml")
    shutil.copytree(SAMPLE / "background", root / "background")
    for cam in ("cam0", "cam1", "cam2"):
        (root / cam).mkdir()
        images = sorted((SAMPLE / cam).iterdir())
        for t in range(n_frames):
            (root / cam / f"{t:06d}.jpg").symlink_to(images[order[t % len(order)]])
    return root


def _usage(start_cpu: float, start_wall: float) -> dict:
    _, peak = tracemalloc.get_traced_memory()
    return {"traced_peak_mb": peak / 1e6, "max_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1e3,
            "cpu_s": time.process_time() - start_cpu, "wall_s": time.perf_counter() - start_wall}


def run_tracker(n_frames: int, options: dict | None = None) -> dict:
    """The tracker half in this process: clouds drawn, tracked; peaks, times, flags and drift.

    options: TrackerOptions fields. The clouds hold ``max_points`` points (default 1 500), as `strider track`
    keeps them (app.pipeline.compute_clouds cuts each cloud as it is produced).
    """
    from app.pipeline import tracker_input
    from tracking.metrics import evaluate
    from tracking.motion_model import load_motion_model
    from tracking.tracker import TrackerOptions, track_sequence

    options = TrackerOptions(**(options or {}))
    model = load_motion_model("multi")
    walk = WalkingClouds(points=options.max_points)
    tracemalloc.start()
    cpu, wall = time.process_time(), time.perf_counter()
    clouds = [walk.cloud(t) for t in range(n_frames)]  # float32, as app.pipeline.compute_clouds keeps them
    input_mb = sum(c.nbytes for c in clouds) / 1e6
    track = track_sequence(tracker_input(clouds), FPS, model, options)  # handed over as `strider track` does
    out = _usage(cpu, wall)
    tracemalloc.stop()
    truth = walk.truth(n_frames)
    window = max(1, min(100, n_frames // 3))  # first and last third, at most 100 frames each
    for name, frames in (("first", np.arange(window)), ("last", np.arange(n_frames - window, n_frames))):
        ev = evaluate(track.joint_positions, track.skeleton.names, truth, walk.skeleton.names, frames=frames)
        out[f"mpjpe_lower_{name}_mm"] = ev.mpjpe_lower * 1000
        out[f"swaps_{name}"] = int(ev.swaps)
    out.update(frames=track.n_frames, flagged=sum(1 for f in track.flags if f),
               input_mb=input_mb)
    return out


def run_stereo(n_frames: int) -> dict:
    """The stereo half in this process: compute_clouds over a looped input folder."""
    from app.pipeline import compute_clouds
    from tracking.tracker import TrackerOptions

    with tempfile.TemporaryDirectory(prefix="strider-long-") as tmp:
        folder = looped_input_folder(Path(tmp) / "in", n_frames)
        tracemalloc.start()
        cpu, wall = time.process_time(), time.perf_counter()
        clouds, _, summary = compute_clouds(folder, quiet=True, max_points=TrackerOptions().max_points)
        out = _usage(cpu, wall)
        tracemalloc.stop()
    out.update(frames=len(clouds), kept_mb=sum(c.nbytes for c in clouds) / 1e6,
               points_mean=float(np.mean(summary["points_per_frame"])))
    return out


def child(part: str, n_frames: int, options: dict | None = None) -> dict:
    """Run one half in a fresh process and return its JSON record (options: the tracker's, as a dict)."""
    proc = subprocess.run([sys.executable, __file__, "--child", part, str(n_frames), json.dumps(options or {})],
                          cwd=ROOT, check=True, capture_output=True, text=True)
    return json.loads(proc.stdout.strip().splitlines()[-1])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=1000)
    parser.add_argument("--base", type=int, default=100)
    parser.add_argument("--part", choices=("tracker", "stereo", "all"), default="all")
    parser.add_argument("--child", nargs=3, metavar=("PART", "FRAMES", "OPTIONS"), help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.child:
        part, n, options = args.child[0], int(args.child[1]), json.loads(args.child[2])
        print(json.dumps(run_tracker(n, options) if part == "tracker" else run_stereo(n)))
        return
    parts = ("tracker", "stereo") if args.part == "all" else (args.part,)
    for part in parts:
        runs = {}
        for n in (args.base, args.frames):
            r = runs[n] = child(part, n)
            extra = (f"MPJPE-lower first/last {min(100, n // 3)} frames {r['mpjpe_lower_first_mm']:.1f}/"
                     f"{r['mpjpe_lower_last_mm']:.1f} mm, "
                     f"swaps {r['swaps_first']}/{r['swaps_last']}, flagged {r['flagged']}, "
                     f"input clouds {r['input_mb']:.1f} MB" if part == "tracker" else
                     f"clouds kept {r['kept_mb']:.1f} MB ({r['points_mean']:.0f} points/frame)")
            print(f"{part:7s} {n:5d} frames: traced peak {r['traced_peak_mb']:7.1f} MB  max RSS "
                  f"{r['max_rss_mb']:7.1f} MB  CPU {r['cpu_s']:7.1f} s ({1000 * r['cpu_s'] / n:.0f} ms/frame)  "
                  f"wall {r['wall_s']:7.1f} s  {extra}", flush=True)
        a, b = runs[args.base], runs[args.frames]
        print(f"{part:7s} ratio {args.frames}/{args.base}: traced peak {b['traced_peak_mb'] / a['traced_peak_mb']:.2f}×"
              f"  max RSS {b['max_rss_mb'] / a['max_rss_mb']:.2f}×", flush=True)


if __name__ == "__main__":
    main()

"""Tracking accuracy and speed: steady, variable and no-model side by side on synthetic stereo sequences.

    .venv/bin/python benchmarks/tracking.py [--quick] [--no-readme]

Sequences: sample_data/walk, run, walk_to_run, and six more rendered here with `strider synth` from other
shipped clips, another texture seed, heading and distance: two of them with the capsule body, a walk in
place (treadmill) and a run → walk transition (cached under benchmarks/.cache/). Methods: steady,
variable, variable in one process (``workers=0``: no worker processes; the same poses), no motion
model, and "unseen-subject": variable style with a multi model learnt from the shipped clips of every
other CMU subject (cached there too). Stereo runs once per sequence; each
method then tracks the same clouds, the frames where stereo found the person at the image edge weighted
a tenth as `strider track` weighs them (``app.pipeline.weigh_partial_views``). Prints one line per (sequence, method):
lower-body MPJPE (mm), knee-flexion RMSE (deg), leg swaps, the largest LM iteration count of any stage,
tracking ms per frame, wall and CPU (amortised over the sequence, stereo excluded; CPU time, of this
process and of the tracker's worker processes, is less sensitive to other work on a shared machine), and
for transitions the frame
where the activity switches against the truth's. Writes the table into benchmarks/README.md between the
markers ``<!-- tracking-table -->``.
"""

from __future__ import annotations

import argparse
import json
import resource
import subprocess
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from app.export import read_joints_csv  # noqa: E402
from app.pipeline import compute_clouds, with_stereo_findings  # noqa: E402
from benchmarks.readme_table import write_table  # noqa: E402
from tracking.cycles import all_cycles, cycles_from_clips  # noqa: E402
from tracking.metrics import evaluate  # noqa: E402
from tracking.model_files import shipped_clips  # noqa: E402
from tracking.motion_model import build_motion_model, load_motion_model, save_motion_model  # noqa: E402
from tracking.tracker import TrackerOptions, track_sequence  # noqa: E402

CACHE = ROOT / "benchmarks" / ".cache"
EXTRA = {
    "synth-08_02-walk": ["tracking/data/mocap/08/08_02.bvh", "--frames", "24", "--seed", "21", "--heading", "20",
                         "--distance", "3.2", "--texture-seed", "5"],
    "synth-09_05-run": ["tracking/data/mocap/09/09_05.bvh", "--seed", "22", "--heading", "-50", "--distance", "4",
                        "--texture-seed", "6", "--camera-height", "1.2"],
    # another body than the tracker's (app.synth_capsule_body): the model-mismatch error
    "synth-08_02-walk-capsules": ["tracking/data/mocap/08/08_02.bvh", "--body-model", "capsules", "--frames", "24",
                                  "--seed", "31", "--heading", "15", "--distance", "3.4", "--texture-seed", "7"],
    "synth-09_05-run-capsules": ["tracking/data/mocap/09/09_05.bvh", "--body-model", "capsules", "--seed", "32",
                                 "--heading", "-40", "--distance", "4", "--texture-seed", "8"],
    # walking in place (a treadmill): the heading cannot come from the track
    "synth-07_03-treadmill": ["tracking/data/mocap/07/07_03.bvh", "--frames", "28", "--seed", "41", "--texture-seed",
                              "9", "--distance", "3.6", "--treadmill", "--heading", "-60"],
    # run → walk, another subject pair than the sample's walk → run
    "synth-09_02-to-08_05": ["tracking/data/mocap/09/09_02.bvh", "--blend", "tracking/data/mocap/08/08_05.bvh",
                             "--blend-at", "8", "--blend-frames", "5", "--frames", "26", "--seed", "44",
                             "--texture-seed", "12", "--heading", "20", "--distance", "3.8"],
}
METHODS = {
    "steady": TrackerOptions(style="steady"),
    "variable": TrackerOptions(style="variable"),
    # the same in this process alone (no worker processes, tracking.parallel): the same poses, the time of one core
    "variable-1proc": TrackerOptions(style="variable", workers=0),
    "no-model": TrackerOptions(use_motion_model=False),
    # variable style with a multi model learnt without the clip's subject: the person's motion is unseen
    "unseen-subject": TrackerOptions(style="variable"),
}


def subject_of(meta: dict) -> str:
    """The CMU subject (folder of the clip, e.g. "09") of a ``strider synth`` sequence."""
    return Path(meta["clip"]["path"]).parent.name


def model_without(subject: str, sigma: float):
    """The multi-activity motion model learnt from every shipped clip except ``subject``'s, at ``sigma`` (Eq. 5;
    the shipped multi model's; cached)."""
    path = CACHE / f"multi-without-{subject}-sigma{sigma:g}.npz"
    if not path.exists():
        clips = [(clip, activity) for clip, activity in shipped_clips() if clip.parent.name != subject]
        model = build_motion_model(all_cycles(cycles_from_clips(clips)), sigma=sigma)
        CACHE.mkdir(parents=True, exist_ok=True)
        save_motion_model(path, model)
    return load_motion_model(str(path))


def sequences(quick: bool) -> dict[str, Path]:
    out = {"walk": ROOT / "sample_data/walk", "run": ROOT / "sample_data/run",
           "walk_to_run": ROOT / "sample_data/walk_to_run"}
    if quick:
        return {"walk": out["walk"]}
    CACHE.mkdir(parents=True, exist_ok=True)
    for name, args in EXTRA.items():
        target = CACHE / name
        if not (target / "rig.yaml").exists():
            subprocess.run([str(ROOT / ".venv/bin/strider"), "synth", *args, "-o", str(target), "--overwrite",
                            "--quiet"], check=True, cwd=ROOT)
        out[name] = target
    return out


def cpu_seconds() -> float:
    """CPU seconds of this process and of its finished children (the tracker's worker processes, joined when
    ``track_sequence`` returns)."""
    own, children = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)
    return own.ru_utime + own.ru_stime + children.ru_utime + children.ru_stime


def switch_frame(labels) -> int | None:
    """First frame whose activity differs from the frame before (None if the labels never change)."""
    for t in range(1, len(labels)):
        if labels[t] != labels[t - 1]:
            return t
    return None


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="only the sample walk")
    parser.add_argument("--no-readme", action="store_true", help="do not rewrite benchmarks/README.md")
    args = parser.parse_args()
    model = load_motion_model("multi")
    rows = []
    for name, folder in sequences(args.quick).items():
        clouds, rig, report = compute_clouds(folder, quiet=True)
        truth_names, _, truth = read_joints_csv(folder / "truth/joints.csv")
        meta = json.loads((folder / "truth/meta.json").read_text())
        true_switch = switch_frame(meta.get("activity", []))
        viewpoint = tuple(rig.cameras[0].center_world)
        for method, options in METHODS.items():
            used = model_without(subject_of(meta), model.sigma) if method == "unseen-subject" else model
            clock, cpu = time.perf_counter(), cpu_seconds()
            # as in `strider track`: frames where stereo found the person at the image edge weigh a tenth, and
            # the field follows the range noise
            options = with_stereo_findings(replace(options, viewpoint=viewpoint), len(clouds), report)
            track = track_sequence(clouds, rig.fps, used, options)
            ms = (time.perf_counter() - clock) * 1000 / len(clouds)
            cpu_ms = (cpu_seconds() - cpu) * 1000 / len(clouds)
            ev = evaluate(track.joint_positions, track.skeleton.names, truth, truth_names)
            found = switch_frame(track.activity)
            switch = "" if true_switch is None else f"{found} (truth {true_switch})"
            row = (name, method, ev.mpjpe_lower * 1000, np.rad2deg(ev.knee_rmse), ev.swaps,
                   max(track.iterations.values()), ms, cpu_ms, switch)
            rows.append(row)
            print(f"{name:18s} {method:9s} MPJPE-lower {row[2]:6.1f} mm  knee-RMSE {row[3]:5.2f} deg  "
                  f"swaps {row[4]:2d}  iterations {row[5]:3d}  {row[6]:7.1f} ms/frame wall  {row[7]:7.1f} CPU  "
                  f"{switch}", flush=True)
    table = ["| sequence | method | MPJPE-lower (mm) | knee RMSE (°) | swaps | LM iterations (max) | ms/frame wall | "
             "ms/frame CPU | activity switch |", "|---|---|---:|---:|---:|---:|---:|---:|---|"]
    table += [f"| {r[0]} | {r[1]} | {r[2]:.1f} | {r[3]:.2f} | {r[4]} | {r[5]} | {r[6]:.0f} | {r[7]:.0f} | {r[8]} |"
              for r in rows]
    text = "\n".join(table)
    print(text)
    if not args.no_readme and not args.quick:
        write_table("<!-- tracking-table -->", text, "## Tracking\n\n`.venv/bin/python -P benchmarks/tracking.py`")
    return 0


if __name__ == "__main__":
    sys.exit(main())

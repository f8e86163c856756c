"""`strider eval OUT TRUTH`: a track's joints against ground-truth joints."""

from __future__ import annotations

import argparse
from pathlib import Path


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "eval", help="compare a track (OUT/joints.csv) with ground truth (DIR/truth/joints.csv)",
        description="Prints the mean per-joint position error of the lower body (hips, knees, ankles) and of "
        "all main joints, the RMSE of knee and hip flexion, and the frames whose legs are swapped; the last "
        "line reads 'MPJPE-lower X mm  knee-RMSE Y deg  swaps Z'.",
    )
    p.add_argument("track_dir", type=Path, metavar="OUT", help="output folder of `strider track` (or its joints.csv)")
    p.add_argument("truth", type=Path, metavar="TRUTH", help="DIR/truth folder (or a joints.csv)")
    p.set_defaults(func=run)


def evaluate_folders(track_dir: Path, truth: Path):
    """Read both joints files and compare them frame by frame (see tracking.metrics.evaluate)."""
    from app.export import read_joints_csv
    from stereo.errors import InputError
    from tracking.metrics import evaluate

    pred_path = track_dir / "joints.csv" if track_dir.is_dir() else track_dir
    truth_path = truth / "joints.csv" if truth.is_dir() else truth
    pred_names, _, pred = read_joints_csv(pred_path)
    truth_names, _, true = read_joints_csv(truth_path)
    if len(pred) != len(true):
        raise InputError(f"{pred_path}: {len(pred)} frames, but {truth_path} has {len(true)}")
    missing = [n for n in ("LeftUpLeg", "LeftLeg", "LeftFoot", "RightUpLeg", "RightLeg", "RightFoot", "Hips",
                           "Spine") if n not in pred_names or n not in truth_names]
    if missing:
        raise InputError(f"{pred_path} / {truth_path}: joints missing: {', '.join(missing)}")
    return evaluate(pred, pred_names, true, truth_names)


def run(args: argparse.Namespace) -> int:
    import numpy as np

    ev = evaluate_folders(args.track_dir, args.truth)
    print(f"frames {ev.frames}")
    print(f"MPJPE lower body (hips, knees, ankles): {ev.mpjpe_lower * 1000:.1f} mm")
    print(f"MPJPE all main joints: {ev.mpjpe_all * 1000:.1f} mm")
    print(f"knee flexion RMSE: {np.rad2deg(ev.knee_rmse):.2f} deg")
    print(f"hip flexion RMSE: {np.rad2deg(ev.hip_rmse):.2f} deg")
    print(f"frames with legs swapped: {ev.swaps}")
    print(ev.summary_line())
    return 0

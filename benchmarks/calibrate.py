"""Calibration against truth, and what it does to tracking: sample_data/walk with a calibrated rig.

1. ``strider synth --board`` renders a board sequence through sample_data/walk's rig (``--rig-yaml``);
   image 0 shows the board lying on the floor at a known place.
2. ``strider calibrate --floor 0`` calibrates it; the script prints, per camera, the RMS reprojection
   error, the focal-length and principal-point errors, and, per camera pair, the baseline and rotation errors.
3. The calibrated rig is put into the true world frame two ways: (a) through camera 0's *true* pose
   (camera c = calibrated camera_c_from_camera0 · true camera0_from_world: intrinsics and the rig's inner
   geometry are the calibrated ones, the world frame exact), and (b) through the floor board (the calibrated
   world is the floor board's; its true pose maps it onto the true world: everything calibrated).
4. sample_data/walk is copied with each rig.yaml and tracked (``strider track --no-video``) beside the
   original; ``evaluate_folders`` gives each lower-body MPJPE.

    .venv/bin/python benchmarks/calibrate.py [--poses 25] [--seed 0] [--board SPEC] [--keep DIR]

Ends with ``calibrate: MPJPE-lower true X mm, calibrated (cam0) Y mm, calibrated (floor) Z mm``. It tracks
three times: a few minutes on a shared machine.
"""

from __future__ import annotations

import argparse
import contextlib
import io
import json
import shutil
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from app.cli import main as strider  # noqa: E402
from app.cmd_eval import evaluate_folders  # noqa: E402
from stereo.calibrate import BOARD_FROM_WORLD  # noqa: E402
from stereo.rig import Camera, Rig, read_rig_yaml, write_rig_yaml  # noqa: E402


def _pose(cam: Camera) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = cam.R, cam.t
    return T


def _with_poses(rig: Rig, poses: list[np.ndarray]) -> Rig:
    cams = tuple(Camera(c.name, c.width, c.height, c.K, c.dist, P[:3, :3], P[:3, 3]) for c, P in
                 zip(rig.cameras, poses, strict=True))
    return Rig(cams, rig.fps)


def _angle_deg(Ra: np.ndarray, Rb: np.ndarray) -> float:
    return float(np.degrees(np.arccos(np.clip((np.trace(Ra @ Rb.T) - 1) / 2, -1, 1))))


def _run(argv: list[str]) -> str:
    out = io.StringIO()
    with contextlib.redirect_stdout(out):
        code = strider(argv)
    if code:
        raise SystemExit(f"strider {' '.join(argv)} failed with status {code}")
    return out.getvalue()


def compare(est: Rig, true: Rig) -> None:
    """Print the calibrated rig's errors against the truth (intrinsics; baselines and rotations vs camera 0)."""
    for e, t in zip(est.cameras, true.cameras, strict=True):
        df = (np.diag(e.K)[:2] / np.diag(t.K)[:2] - 1) * 100
        dc = e.K[:2, 2] - t.K[:2, 2]
        print(f"  {e.name}: focal error ({df[0]:+.3f}, {df[1]:+.3f}) %   principal point error ({dc[0]:+.2f}, "
              f"{dc[1]:+.2f}) px   k1 {e.dist[0]:+.4f} (true {t.dist[0]:+.4f})")
    e0, t0 = est.cameras[0], true.cameras[0]
    for e, t in zip(est.cameras[1:], true.cameras[1:], strict=True):
        base_e = np.linalg.norm(e.center_world - e0.center_world)
        base_t = np.linalg.norm(t.center_world - t0.center_world)
        rot = _angle_deg(e.R @ e0.R.T, t.R @ t0.R.T)
        print(f"  {e0.name}–{e.name}: baseline {base_e * 1000:.2f} mm (true {base_t * 1000:.2f}, error "
              f"{(base_e - base_t) * 1000:+.3f} mm)   rotation error {rot:.4f}°")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--walk", type=Path, default=ROOT / "sample_data" / "walk")
    ap.add_argument("--board", default="charuco:7x5:0.16:0.12")
    ap.add_argument("--poses", type=int, default=25)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--keep", type=Path, default=None, help="work in this folder and keep it")
    args = ap.parse_args()
    work = args.keep or Path(tempfile.mkdtemp(prefix="strider-calib-"))
    work.mkdir(parents=True, exist_ok=True)
    try:
        boards = work / "boards"
        clock = time.perf_counter()
        _run(["synth", "--board", args.board, "-o", str(boards), "--poses", str(args.poses), "--seed",
              str(args.seed), "--rig-yaml", str(args.walk / "rig.yaml"), "--quiet", "--overwrite"])
        print(f"rendered {args.poses} board poses in {time.perf_counter() - clock:.1f} s")
        clock = time.perf_counter()
        report = _run(["calibrate", str(boards), "-o", str(work / "calibrated.yaml"), "--board", args.board,
                       "--floor", "0", "--quiet", "--overwrite"])
        print(f"calibrated in {time.perf_counter() - clock:.1f} s (detection included)")
        print(report.rstrip())
        true = read_rig_yaml(args.walk / "rig.yaml")
        est = read_rig_yaml(work / "calibrated.yaml")
        print("against the truth:")
        compare(est, true)
        # (a) camera 0's true pose: camera_c_from_world = calibrated camera_c_from_camera0 · true camera0_from_world
        P0_est, P0_true = _pose(est.cameras[0]), _pose(true.cameras[0])
        via_cam0 = _with_poses(est, [_pose(c) @ np.linalg.inv(P0_est) @ P0_true for c in est.cameras])
        # (b) the floor board: true_world_from_calibrated_world = true world_from_board(0) · board_from_calibrated
        floor = np.array(json.loads((boards / "truth_boards.json").read_text())["frames"][0]["world_from_board"])
        true_from_est = floor @ BOARD_FROM_WORLD
        via_floor = _with_poses(est, [_pose(c) @ np.linalg.inv(true_from_est) for c in est.cameras])
        for e, t in zip(via_floor.cameras, true.cameras, strict=True):
            print(f"  {e.name} through the floor board: centre error "
                  f"{np.linalg.norm(e.center_world - t.center_world) * 1000:.1f} mm, rotation error "
                  f"{_angle_deg(e.R, t.R):.3f}°")
        mpjpe = {}
        for label, rig in (("true", None), ("calibrated (cam0)", via_cam0), ("calibrated (floor)", via_floor)):
            folder = args.walk
            if rig is not None:
                folder = work / f"walk_{label.split('(')[1][:-1]}"
                if folder.exists():
                    shutil.rmtree(folder)
                shutil.copytree(args.walk, folder)
                write_rig_yaml(folder / "rig.yaml", rig)
            out = work / f"track_{label.replace(' ', '_').replace('(', '').replace(')', '')}"
            clock = time.perf_counter()
            _run(["track", str(folder), "-o", str(out), "--no-video", "--quiet", "--overwrite"])
            ev = evaluate_folders(out, args.walk / "truth")
            mpjpe[label] = ev.mpjpe_lower * 1000
            print(f"track with the {label} rig: MPJPE-lower {mpjpe[label]:.1f} mm, all joints "
                  f"{ev.mpjpe_all * 1000:.1f} mm, knee RMSE {np.degrees(ev.knee_rmse):.2f}° "
                  f"({time.perf_counter() - clock:.0f} s)")
        print(f"calibrate: MPJPE-lower true {mpjpe['true']:.1f} mm, calibrated (cam0) "
              f"{mpjpe['calibrated (cam0)']:.1f} mm, calibrated (floor) {mpjpe['calibrated (floor)']:.1f} mm")
    finally:
        if args.keep is None:
            shutil.rmtree(work, ignore_errors=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""`strider track` end to end on a rendered synthetic trinocular sequence (stereo → tracker → files)."""

import json

import numpy as np
import pytest

from app.cli import main
from app.cmd_eval import evaluate_folders
from app.export import read_joints_csv
from tracking.bvh import read_bvh
from tracking.model_files import MOCAP_DIR
from tracking.skeleton import forward_kinematics


@pytest.fixture(scope="module")
def tracked(tmp_path_factory):
    root = tmp_path_factory.mktemp("pipeline")
    capture, out = root / "capture", root / "out"
    # a subject and texture the sample data does not use, walking the other way, nearer the rig
    assert main(["synth", str(MOCAP_DIR / "08" / "08_03.bvh"), "-o", str(capture), "--frames", "12",
                 "--seed", "5", "--texture-seed", "9", "--heading", "25", "--distance", "3.2", "--quiet"]) == 0
    assert main(["track", str(capture), "-o", str(out), "--quiet", "--save-clouds"]) == 0
    return capture, out


def test_lower_body_within_tolerance(tracked, capsys):
    capture, out = tracked
    ev = evaluate_folders(out, capture / "truth")
    # 16.8 mm and 2.5° when written (session 2); the bounds leave room for other platforms' numerics
    assert ev.mpjpe_lower < 0.035, ev.summary_line()
    assert np.rad2deg(ev.knee_rmse) < 5.0, ev.summary_line()
    assert ev.swaps == 0
    assert main(["eval", str(out), str(capture / "truth")]) == 0
    last = capsys.readouterr().out.strip().splitlines()[-1]
    assert last.startswith("MPJPE-lower ") and " mm  knee-RMSE " in last and last.endswith(f"swaps {ev.swaps}")


def test_output_files_agree(tracked):
    _, out = tracked
    names, times, joints = read_joints_csv(out / "joints.csv")
    motion = read_bvh(out / "poses.bvh")
    assert motion.n_frames == len(joints) == 12
    assert abs(motion.frame_time_s - 1 / 14) < 1e-6
    _, fk = forward_kinematics(motion.skeleton, motion.global_poses(), motion.rotations)
    order = [motion.skeleton.names.index(n) for n in names]
    np.testing.assert_allclose(fk[:, order], joints, atol=1e-4)   # the BVH reproduces joints.csv
    doc = json.loads((out / "track.json").read_text())
    assert doc["n_frames"] == 12 and len(doc["frames"]) == 12
    frame = doc["frames"][3]
    assert set(frame) >= {"global_pose", "phase", "coefficients", "activity", "residual_rms", "points_used",
                          "points_attached", "flags"}
    assert frame["activity"] == "walk" and 0 < frame["residual_rms"] < 0.05
    assert set(doc["timings_s"]) >= {"initialise", "recursive_global_pose", "batch"}
    angles = (out / "angles.csv").read_text().splitlines()
    assert angles[0] == "frame,time_s,joint,dof,degrees"
    knee = [float(r.split(",")[4]) for r in angles[1:] if ",LeftLeg,flexion," in r]
    assert len(knee) == 12 and 0 <= min(knee) and max(knee) < 120
    assert len(list((out / "clouds").glob("*.ply"))) == 12
    assert (out / "video.mp4").stat().st_size > 10_000
    assert not list(out.parent.glob(".*partial*"))


def test_another_rig_and_another_body(tmp_path, capsys):
    """A folder unlike the sample data: 25 cm baselines, 800×600 cameras 2.2 m up looking down, 4.5 m away,
    and a person whose surface is not the tracker's soft-object model (``--body-model capsules``)."""
    capture, out = tmp_path / "capture", tmp_path / "out"
    assert main(["synth", str(MOCAP_DIR / "07" / "07_08.bvh"), "-o", str(capture), "--body-model", "capsules",
                 "--frames", "12", "--seed", "6", "--texture-seed", "12", "--heading", "-20", "--distance", "4.5",
                 "--baseline", "0.25", "--size", "800x600", "--hfov", "55", "--camera-height", "2.2", "--quiet"]) == 0
    capsys.readouterr()
    assert main(["track", str(capture), "-o", str(out), "--no-video"]) == 0
    shown = capsys.readouterr().err
    for stage in ("initialisation 1/1", "global pose 12/12", "batch steady 12/12", "batch variable 12/12",
                  "refinement 12/12"):
        assert f"track {stage} in " in shown, shown   # each stage of the tracker shows its progress
    ev = evaluate_folders(out, capture / "truth")
    # 23.4 mm and 3.8° when written (session 2)
    assert ev.mpjpe_lower < 0.045, ev.summary_line()
    assert np.rad2deg(ev.knee_rmse) < 7.0, ev.summary_line()
    assert ev.swaps == 0


def test_a_walk_that_turns_a_quarter_circle(tmp_path):
    """The course bends by 90° over the sequence: each frame's heading comes from its local direction of
    travel. With one straight-line heading for the whole course (45° off at both ends) the phase search
    swapped the legs in 18 of these 24 frames (205 mm; ``benchmarks/robustness.py`` row turn-90)."""
    capture, out = tmp_path / "capture", tmp_path / "out"
    assert main(["synth", str(MOCAP_DIR / "07" / "07_03.bvh"), "-o", str(capture), "--frames", "24", "--seed", "41",
                 "--turn", "90", "--quiet"]) == 0
    assert main(["track", str(capture), "-o", str(out), "--no-video", "--quiet"]) == 0
    ev = evaluate_folders(out, capture / "truth")
    # 17.4 mm when written (session 3)
    assert ev.mpjpe_lower < 0.03 and ev.swaps == 0, ev.summary_line()

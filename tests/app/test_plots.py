"""Plots (app.plots) and `strider plot` (app.cmd_plot), on a CMU walk standing in for a track."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest

from app.cli import main
from app.plots import flexion_degrees, plot_flexion, plot_parameters
from stereo.errors import InputError
from tracking.bvh import read_bvh
from tracking.skeleton import forward_kinematics

CLIP = Path(__file__).resolve().parents[2] / "tracking" / "data" / "mocap" / "07" / "07_01.bvh"


@pytest.fixture(scope="module")
def walk():
    """(names, times (T,), joints (T, J, 3)) of 2 s of a CMU walk at 30 fps."""
    motion = read_bvh(CLIP).subset(np.arange(1, 241, 4))
    _, joints = forward_kinematics(motion.skeleton, motion.global_poses(), motion.rotations)
    return motion.skeleton.names, np.arange(motion.n_frames) / 30.0, joints


def write_joints_csv(path: Path, names, times, joints) -> None:
    rows = ["frame,time_s,joint,x,y,z"]
    rows += [f"{t},{times[t]:.6f},{n},{x:.6f},{y:.6f},{z:.6f}"
             for t in range(len(times)) for n, (x, y, z) in zip(names, joints[t], strict=True)]
    path.write_text("\n".join(rows) + "\n")


def assert_nonempty_png(path: Path, min_size=(600, 400)) -> np.ndarray:
    image = cv2.imread(str(path))
    assert image is not None, f"{path} is not a PNG"
    assert image.shape[1] >= min_size[0] and image.shape[0] >= min_size[1]
    assert (image < 128).mean() > 0.005  # lines and text drawn, not a blank canvas
    return image


def test_flexion_of_a_walk_swings_like_gait(walk):
    names, _, joints = walk
    curves = flexion_degrees(joints, names)
    for side in ("Left", "Right"):
        knee, hip = curves[side, "knee"], curves[side, "hip"]
        assert knee.min() >= 0 and 40 < knee.max() < 80  # straight at heel strike, ~60° in swing
        assert hip.max() > 15 and hip.min() < 0           # forward swing, extension behind


def test_plot_flexion_with_and_without_truth(walk, tmp_path):
    names, times, joints = walk
    assert_nonempty_png(plot_flexion(tmp_path / "a.png", times, joints, names))
    noisy = joints + np.random.default_rng(0).normal(0, 0.01, joints.shape)
    path = plot_flexion(tmp_path / "b.png", times, noisy, names, truth=(times[::2], joints[::2], names))
    assert_nonempty_png(path)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.png", "b.png"]  # no temporaries left


def test_plot_parameters(tmp_path):
    n = 45
    times = np.arange(n) / 30.0
    flagged = np.zeros(n, bool)
    flagged[10] = True
    path = plot_parameters(tmp_path / "p.png", times, 0.2 + 1.1 * times, np.random.default_rng(1).normal(size=(n, 4)),
                           ["walk"] * 20 + ["run"] * 25, flagged=flagged)
    assert_nonempty_png(path)


def test_strider_plot_writes_both_pngs(walk, tmp_path, capsys):
    names, times, joints = walk
    out = tmp_path / "out"
    out.mkdir()
    write_joints_csv(out / "joints.csv", names, times, joints)
    frames = [{"time_s": float(t), "phase": 0.1 + 1.05 * float(t), "coefficients": [0.1, -0.2, None],
               "activity": "walk", "flags": ["lost"] if k == 3 else []} for k, t in enumerate(times)]
    (out / "track.json").write_text(json.dumps({"frames": frames}))
    truth = tmp_path / "truth"
    truth.mkdir()
    write_joints_csv(truth / "joints.csv", names, times, joints)
    assert main(["plot", str(out), "--truth", str(truth)]) == 0
    assert_nonempty_png(out / "plots" / "flexion.png")
    assert_nonempty_png(out / "plots" / "parameters.png")
    assert str(out / "plots" / "flexion.png") in capsys.readouterr().out
    assert main(["plot", str(out), "-o", str(tmp_path / "elsewhere")]) == 0
    assert (tmp_path / "elsewhere" / "flexion.png").is_file()


def test_strider_plot_errors_are_one_line(tmp_path, capsys):
    assert main(["plot", str(tmp_path / "missing")]) == 2
    assert "no such output folder" in capsys.readouterr().err
    (tmp_path / "joints.csv").write_text("frame,time_s,joint,x,y,z\n0,0,Hips,0,0,1\n")
    assert main(["plot", str(tmp_path)]) == 2
    assert "missing joint" in capsys.readouterr().err


def test_bad_track_json_is_an_input_error(tmp_path):
    from app.cmd_plot import read_track_parameters

    (tmp_path / "track.json").write_text('{"frames": [{"time_s": 0}]}')
    with pytest.raises(InputError, match="track.json"):
        read_track_parameters(tmp_path / "track.json")

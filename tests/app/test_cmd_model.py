"""`strider model build / info / plot / score / loso` end to end on a few shipped clips."""

import re

import pytest

from app.cli import main
from tracking.model_files import MOCAP_DIR
from tracking.motion_model import load_motion_model

WALKS = [str(MOCAP_DIR / "07" / "07_01.bvh"), str(MOCAP_DIR / "08" / "08_01.bvh")]
RUNS = [str(MOCAP_DIR / "09" / "09_01.bvh"), str(MOCAP_DIR / "09" / "09_11.bvh")]


def test_build_info_plot_score(tmp_path, capsys):
    model_path = tmp_path / "small.npz"
    assert main(["model", "build", *WALKS, "--run", *RUNS, "-o", str(model_path), "--samples", "32"]) == 0
    out = capsys.readouterr().out
    assert "07_01" in out and "m/s" in out and f"wrote {model_path}" in out
    model = load_motion_model(str(model_path))
    assert model.samples == 32 and model.activities == ("walk", "run")
    assert set(model.cycle_clip) == {"07_01", "08_01", "09_01", "09_11"}

    assert main(["model", "info", str(model_path)]) == 0
    out = capsys.readouterr().out
    assert "components" in out and "subject 09" in out and "<- kept" in out

    assert main(["model", "plot", str(model_path), "-o", str(tmp_path / "fig")]) == 0
    assert capsys.readouterr().out.count("wrote") == 3
    for name in ("fig1b", "fig1c", "fig4"):
        assert (tmp_path / "fig" / f"model_small_{name}.png").stat().st_size > 10_000

    # activity from the shipped label file: 09_* are runs
    assert main(["model", "score", *WALKS, *RUNS, "--model", str(model_path)]) == 0
    lines = capsys.readouterr().out.strip().splitlines()
    assert re.fullmatch(r"cycles \d+  activity-accuracy 1\.000  rms \d+\.\d\d deg", lines[-1])
    assert all(re.fullmatch(r"\d\d_\d\d  [LR]\d  (walk|run)  \d+\.\d\d deg", ln) for ln in lines[:-1])
    assert int(lines[-1].split()[1]) == len(lines) - 1


def test_score_with_a_shipped_model_name(capsys):
    assert main(["model", "score", RUNS[0], "--model", "run"]) == 0
    assert capsys.readouterr().out.strip().splitlines()[-1].startswith("cycles 1  activity-accuracy 1.000")


def test_user_mistakes_exit_2(tmp_path, capsys):
    assert main(["model", "info", str(tmp_path / "nope.npz")]) == 2
    assert "nope.npz" in capsys.readouterr().err
    assert main(["model", "build", str(tmp_path / "missing.bvh"), "-o", str(tmp_path / "m.npz")]) == 2
    assert "missing.bvh" in capsys.readouterr().err
    assert main(["model", "build", *WALKS, "-o", str(tmp_path / "m.npz"), "--sigma", "1.5"]) == 2
    assert "--sigma" in capsys.readouterr().err


def test_help_says_how_activity_is_given(capsys):
    with pytest.raises(SystemExit):
        main(["model", "build", "--help"])
    out = capsys.readouterr().out
    assert "--walk" in out and "--labels" in out and "labels.txt" in out

"""`strider stereo` and `strider rig`: outputs, summary, refusal to overwrite, bad input as one line + exit 2."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from app.cli import main
from stereo.cloud import read_cloud_ply
from stereo.rig import read_rig_yaml

ROOT = Path(__file__).resolve().parents[2]
SAMPLE = ROOT / "sample_data" / "walk"
pytestmark = pytest.mark.skipif(not (SAMPLE / "rig.yaml").is_file(), reason="sample_data/walk not present")


@pytest.fixture(scope="module")
def three_frames(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("stereo-cli") / "walk3"
    root.mkdir()
    shutil.copy(SAMPLE / "rig.yaml", root / "rig.yaml")
    shutil.copytree(SAMPLE / "background", root / "background")
    for cam in ("cam0", "cam1", "cam2"):
        (root / cam).mkdir()
        for p in sorted((SAMPLE / cam).iterdir())[10:13]:
            shutil.copy(p, root / cam / p.name)
    return root


def one_error_line(capfd, *mentions: str) -> None:
    _, err = capfd.readouterr()
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("strider: error: "), err
    for m in mentions:
        assert m in lines[0], (m, lines[0])


def test_stereo_writes_clouds_and_summary(three_frames: Path, tmp_path: Path, capfd) -> None:
    out = tmp_path / "clouds"
    assert main(["stereo", str(three_frames), "-o", str(out), "-q"]) == 0
    assert sorted(p.name for p in out.iterdir()) == ["000000.ply", "000001.ply", "000002.ply", "summary.json"]
    summary = json.loads((out / "summary.json").read_text())
    assert summary["frames"] == [0, 1, 2] and summary["fps"] == 14.0
    assert all(n > 1000 for n in summary["points_per_frame"])
    assert {"rectify", "sgbm_h", "sgbm_v", "fuse", "filter", "total"} <= set(summary["ms_mean"])
    assert len(summary["ms_per_frame"]["total"]) == 3
    cloud = read_cloud_ply(out / "000001.ply")
    assert len(cloud.points) == summary["points_per_frame"][1] and cloud.colors is not None
    assert 0 < float(np.median(cloud.points[:, 2])) < 2.0  # a person standing on the floor (Z up)
    assert not list(tmp_path.glob(".*"))  # no partial folder left


def test_stereo_refuses_existing_output_and_overwrites_on_request(three_frames: Path, tmp_path: Path, capfd) -> None:
    out = tmp_path / "clouds"
    out.mkdir()
    (out / "old.txt").write_text("x")
    assert main(["stereo", str(three_frames), "-o", str(out), "-q"]) == 2
    one_error_line(capfd, str(out), "--overwrite")
    assert (out / "old.txt").is_file()
    assert main(["stereo", str(three_frames), "-o", str(out), "-q", "--overwrite", "--frames", "1:2"]) == 0
    assert sorted(p.name for p in out.iterdir()) == ["000001.ply", "summary.json"]


def test_stereo_bad_input_is_one_line(three_frames: Path, tmp_path: Path, capfd) -> None:
    bad = tmp_path / "in"
    shutil.copytree(three_frames, bad)
    shutil.rmtree(bad / "cam2")
    out = tmp_path / "clouds"
    assert main(["stereo", str(bad), "-o", str(out), "-q"]) == 2
    one_error_line(capfd, str(bad / "cam2"), "missing camera folder")
    assert not out.exists() and not list(tmp_path.glob(".clouds*"))
    assert main(["stereo", str(three_frames), "-o", str(out), "--block", "4"]) == 2
    one_error_line(capfd, "--block")
    assert main(["stereo", str(three_frames), "-o", str(out), "--frames", "x"]) == 2
    one_error_line(capfd, "--frames")


@pytest.mark.parametrize("fmt", ["easymocap", "colmap"])
def test_rig_convert_round_trip(tmp_path: Path, capfd, fmt: str) -> None:
    mid, back = tmp_path / fmt, tmp_path / "back.yaml"
    assert main(["rig", "convert", str(SAMPLE / "rig.yaml"), str(mid), "--to", fmt]) == 0
    assert main(["rig", "convert", str(mid), str(back)]) == 0
    a, b = read_rig_yaml(SAMPLE / "rig.yaml"), read_rig_yaml(back)
    assert a.names == b.names and a.fps == b.fps
    for ca, cb in zip(a.cameras, b.cameras, strict=True):
        for field in ("K", "dist", "R", "t"):
            np.testing.assert_allclose(getattr(ca, field), getattr(cb, field), rtol=1e-14, atol=1e-14)
    assert main(["rig", "show", str(mid)]) == 0
    out, _ = capfd.readouterr()
    assert "cam2" in out and "baseline" in out
    # an existing output is refused
    assert main(["rig", "convert", str(SAMPLE / "rig.yaml"), str(mid), "--to", fmt]) == 2
    one_error_line(capfd, "--overwrite")


def test_rig_convert_bad_input(tmp_path: Path, capfd) -> None:
    assert main(["rig", "convert", str(tmp_path / "nope.yaml"), str(tmp_path / "out.yaml")]) == 2
    one_error_line(capfd, "nope.yaml")
    assert main(["rig", "convert", str(SAMPLE / "rig.yaml"), str(tmp_path / "newdir")]) == 2
    one_error_line(capfd, "--to")
    assert main(["rig", "convert", str(SAMPLE / "rig.yaml"), str(tmp_path / "o.yaml"), "--size", "640by480"]) == 2
    one_error_line(capfd, "--size")
    assert not (tmp_path / "o.yaml").exists()

"""`strider synth --board` + `strider calibrate` end to end: a rendered board sequence calibrated against its truth.

One board sequence (22 poses through the synth's Digiclops-like rig, seed 1) is rendered per module; the
accuracy test asserts the issue-10 figures (RMS ≤ 0.3 px per camera, focal within 0.5 %, baselines within
1 mm, rotations between cameras within 0.1°). The error tests run on a 6-image copy so they stay fast.
The tracking comparison (sample walk, calibrated vs true rig) is benchmarks/calibrate.py: it tracks twice.
"""

from __future__ import annotations

import contextlib
import io
import json
import re
import shutil
from pathlib import Path

import cv2
import numpy as np
import pytest

from app.cli import main
from stereo.board import CornerDetector, parse_board
from stereo.calibrate import BOARD_FROM_WORLD
from stereo.rig import read_rig_yaml
from stereo.rig_formats import read_rig

SPEC = "charuco:7x5:0.16:0.12"


def _run(argv: list[str]) -> tuple[int, str, str]:
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        code = main(argv)
    return code, out.getvalue(), err.getvalue()


@pytest.fixture(scope="module")
def boards(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("boards") / "seq"
    code, _, err = _run(["synth", "--board", SPEC, "-o", str(out), "--poses", "22", "--seed", "1", "--quiet"])
    assert code == 0, err
    return out


@pytest.fixture(scope="module")
def calibrated(boards, tmp_path_factory) -> tuple[Path, str]:
    out = tmp_path_factory.mktemp("calibrated")
    code, text, err = _run(["calibrate", str(boards), "-o", str(out / "rig.yaml"), "--board", SPEC, "--floor", "0",
                            "--easymocap", str(out / "easymocap"), "--colmap", str(out / "colmap"), "-q"])
    assert code == 0, err
    return out, text


@pytest.fixture(scope="module")
def small(boards, tmp_path_factory) -> Path:
    """The first 6 images of each camera (fast error tests)."""
    out = tmp_path_factory.mktemp("small") / "seq"
    for cam in ("cam0", "cam1", "cam2"):
        (out / cam).mkdir(parents=True)
        for path in sorted((boards / cam).iterdir())[:6]:
            shutil.copy(path, out / cam / path.name)
    return out


def _angle_deg(Ra: np.ndarray, Rb: np.ndarray) -> float:
    return float(np.degrees(np.arccos(np.clip((np.trace(Ra @ Rb.T) - 1) / 2, -1, 1))))


# ----------------------------------------------------------------------------------------------- synth --board
def test_synth_board_layout_and_truth(boards):
    truth = json.loads((boards / "truth_boards.json").read_text())
    assert truth["floor_frame"] == 0 and truth["board"] == parse_board(SPEC).text() and len(truth["frames"]) == 22
    rig = read_rig_yaml(boards / "truth_rig.yaml")
    assert rig.names == ("cam0", "cam1", "cam2")
    for cam in rig.names:
        assert len(list((boards / cam).glob("*.jpg"))) == 22
    floor = np.array(truth["frames"][0]["world_from_board"])
    np.testing.assert_allclose(floor[:3, 2], [0, 0, -1], atol=1e-12)  # face up: board z points down
    assert abs(floor[2, 3]) < 1e-12


def test_synth_board_is_deterministic(boards, tmp_path):
    out = tmp_path / "two"
    assert _run(["synth", "--board", SPEC, "-o", str(out), "--poses", "2", "--seed", "1", "--quiet"])[0] == 0
    for cam in ("cam0", "cam2"):
        for name in ("000000.jpg", "000001.jpg"):
            assert (out / cam / name).read_bytes() == (boards / cam / name).read_bytes()


def test_rendered_corners_sit_where_the_truth_projects_them(boards):
    """The board texture is exact: detected corners match the true projections to a fraction of a pixel."""
    rig = read_rig_yaml(boards / "truth_rig.yaml")
    truth = json.loads((boards / "truth_boards.json").read_text())
    spec = parse_board(SPEC)
    detector = CornerDetector(spec)
    errors = []
    for frame in truth["frames"][1:8]:
        T = np.array(frame["world_from_board"])
        for cam in rig.cameras:
            det = detector.detect(cv2.imread(str(boards / cam.name / f"{frame['frame']:06d}.jpg")))
            true_px = cam.project(spec.corner_points() @ T[:3, :3].T + T[:3, 3])[det.ids]
            errors.append(np.linalg.norm(det.pixels - true_px, axis=1))
    errors = np.concatenate(errors)
    assert len(errors) > 200
    assert np.sqrt(np.mean(errors**2)) < 0.2 and abs(np.median(errors)) < 0.15


# ----------------------------------------------------------------------------------------------- calibrate
def test_calibration_matches_the_truth(boards, calibrated):
    out, text = calibrated
    est, true = read_rig_yaml(out / "rig.yaml"), read_rig_yaml(boards / "truth_rig.yaml")
    rms = {m.group(1): float(m.group(2)) for m in re.finditer(r"^\s+(cam\d): \d+ views, RMS ([\d.]+) px", text, re.M)}
    assert set(rms) == {"cam0", "cam1", "cam2"} and max(rms.values()) <= 0.3
    for e, t in zip(est.cameras, true.cameras, strict=True):
        assert np.max(np.abs(np.diag(e.K)[:2] / np.diag(t.K)[:2] - 1)) < 0.005  # focal within 0.5 %
        assert np.max(np.abs(e.K[:2, 2] - t.K[:2, 2])) < 3.0
    for c in (1, 2):
        base = np.linalg.norm(est.cameras[c].center_world - est.cameras[0].center_world)
        true_base = np.linalg.norm(true.cameras[c].center_world - true.cameras[0].center_world)
        assert abs(base - true_base) < 0.001  # baselines within 1 mm
        rel_est = est.cameras[c].R @ est.cameras[0].R.T
        rel_true = true.cameras[c].R @ true.cameras[0].R.T
        assert _angle_deg(rel_est, rel_true) < 0.1  # rotations between cameras within 0.1°
    # --floor 0: the calibrated world is the floor board's; mapped by its true pose it is the true world
    floor = np.array(json.loads((boards / "truth_boards.json").read_text())["frames"][0]["world_from_board"])
    true_from_est = floor @ BOARD_FROM_WORLD
    for e, t in zip(est.cameras, true.cameras, strict=True):
        centre = true_from_est[:3, :3] @ e.center_world + true_from_est[:3, 3]
        assert np.linalg.norm(centre - t.center_world) < 0.01
        assert _angle_deg(e.R @ true_from_est[:3, :3].T, t.R) < 0.3
    assert est.fps == 14.0


def test_report_gives_views_rms_worst_views_and_baselines(calibrated):
    _, text = calibrated
    assert re.search(r"cam1: 2\d views, RMS 0\.\d+ px \(calibrateCamera alone 0\.\d+\); worst views \d+ \(", text)
    assert re.search(r"baselines: cam0–cam1 0\.1\d* m, cam0–cam2 0\.\d+ m", text)
    assert "the board on the floor in image 0 (Z = 0, Z up" in text
    assert "wrote" in text and "(easymocap)" in text and "(colmap)" in text


def test_easymocap_and_colmap_outputs_hold_the_same_rig(calibrated):
    out, _ = calibrated
    rig = read_rig_yaml(out / "rig.yaml")
    for other in (read_rig(out / "easymocap"), read_rig(out / "colmap")):
        assert other.names == rig.names and other.fps == rig.fps
        for a, b in zip(rig.cameras, other.cameras, strict=True):
            np.testing.assert_allclose(a.K, b.K, atol=1e-9)
            np.testing.assert_allclose(a.dist, b.dist, atol=1e-12)
            np.testing.assert_allclose(a.R, b.R, atol=1e-9)
            np.testing.assert_allclose(a.t, b.t, atol=1e-9)


def test_without_floor_camera_0_is_upright(small, tmp_path):
    code, _, err = _run(["calibrate", str(small), "-o", str(tmp_path / "rig.yaml"), "--board", SPEC, "--fps", "25",
                         "--min-views", "4", "-q"])
    assert code == 0, err
    rig = read_rig_yaml(tmp_path / "rig.yaml")
    np.testing.assert_allclose(rig.cameras[0].R, [[1, 0, 0], [0, 0, -1], [0, 1, 0]], atol=1e-12)
    assert rig.fps == 25.0


# ----------------------------------------------------------------------------------------------- errors
def _error(argv: list[str]) -> str:
    code, _, err = _run([*argv, "-q"] if argv[0] == "calibrate" else argv)
    assert code == 2, err
    assert err.count("\n") == 1 and err.startswith("strider: error: ")
    return err


def test_bad_board_syntax(small, tmp_path):
    err = _error(["calibrate", str(small), "-o", str(tmp_path / "r.yaml"), "--board", "charuco:7x5:0.16"])
    assert "--board: expected charuco:COLSxROWS:SQUARE_M:MARKER_M[:DICT]" in err


def test_wrong_dictionary(small, tmp_path):
    err = _error(["calibrate", str(small), "-o", str(tmp_path / "r.yaml"), "--board", SPEC + ":DICT_5X5_100"])
    assert "camera cam0: the board was found in 0 of 6 images" in err
    assert "no DICT_5X5_100 markers in any image: is the dictionary" in err


def test_wrong_board_size(small, tmp_path):
    err = _error(["calibrate", str(small), "-o", str(tmp_path / "r.yaml"), "--board", "charuco:5x4:0.16:0.12"])
    assert "markers in 6 images but no board corners: do the size (5x4 squares)" in err


def test_chessboard_spec_on_charuco_images(small, tmp_path):
    err = _error(["calibrate", str(small), "-o", str(tmp_path / "r.yaml"), "--board", "chessboard:8x5:0.16"])
    assert "no 8x5-square chessboard in any image" in err


def test_too_few_views_names_the_camera_and_count(small, tmp_path):
    seq = tmp_path / "seq"
    shutil.copytree(small, seq)
    blank = cv2.imencode(".png", np.full((480, 640), 90, np.uint8))[1].tobytes()
    for path in sorted((seq / "cam1").iterdir())[3:]:
        path.write_bytes(blank)
    err = _error(["calibrate", str(seq), "-o", str(tmp_path / "r.yaml"), "--board", SPEC])
    assert "camera cam1: the board was found in 3 of 6 images (need at least 5)" in err


def test_folder_errors(small, tmp_path):
    out = ["-o", str(tmp_path / "r.yaml"), "--board", SPEC]
    assert "no such folder of board images" in _error(["calibrate", str(tmp_path / "nowhere"), *out])
    uneven = tmp_path / "uneven"
    shutil.copytree(small, uneven)
    sorted((uneven / "cam2").iterdir())[0].unlink()
    assert "the same number of images (synchronised), found cam0: 6, cam1: 6, cam2: 5" in _error(
        ["calibrate", str(uneven), *out])
    lonely = tmp_path / "lonely"
    shutil.copytree(small / "cam0", lonely / "cam0")
    assert "expected at least 2 camera folders of images, found 1" in _error(["calibrate", str(lonely), *out])
    assert "--cameras: no folder" in _error(["calibrate", str(small), *out, "--cameras", "cam0,camX"])


def test_option_errors(small, tmp_path):
    out = ["-o", str(tmp_path / "r.yaml"), "--board", SPEC]
    assert "--floor: image index 6 out of range 0..5" in _error(["calibrate", str(small), *out, "--floor", "6",
                                                                 "--min-views", "4"])
    assert "--fps: expected a positive frame rate" in _error(["calibrate", str(small), *out, "--fps", "0"])
    (tmp_path / "r.yaml").write_text("x")
    assert "exists (use --overwrite" in _error(["calibrate", str(small), *out])


def test_synth_board_argument_errors(tmp_path):
    assert "a mocap clip is required (or --board SPEC" in _error(["synth", "-o", str(tmp_path / "x")])
    assert "--board renders a board sequence, not a clip" in _error(
        ["synth", "clip.bvh", "--board", SPEC, "-o", str(tmp_path / "x")])
    assert "--board: the size must be COLSxROWS" in _error(["synth", "--board", "charuco:7:0.1:0.05",
                                                            "-o", str(tmp_path / "x")])

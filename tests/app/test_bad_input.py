"""Every user mistake on the command line: exit status 2, exactly one line on stderr (``strider: error: …``)
naming the file or argument, and no output left behind (neither under the final name nor a hidden partial).

The commands run in-process through :func:`app.cli.main`; ``capfd`` captures the file descriptors, so C-level
writes (OpenCV, Open3D) would count as extra lines too. The inputs are 4-frame copies of ``sample_data/walk``.
"""

from __future__ import annotations

import dataclasses
import re
import shutil
from pathlib import Path

import cv2
import numpy as np
import pytest
from sample_input import cut_sample

from app.cli import main
from tracking.model_files import MOCAP_DIR, generic_skeleton_path
from tracking.motion_model import load_motion_model, save_motion_model

CLIP = MOCAP_DIR / "07" / "07_01.bvh"
FRAMES = 4


@pytest.fixture(scope="module")
def small_input(tmp_path_factory) -> Path:
    """A 4-frame input folder (rig, background, cam0–cam2, truth) cut from sample_data/walk."""
    root = tmp_path_factory.mktemp("bad-input") / "walk4"
    return cut_sample(root, FRAMES)


@pytest.fixture
def work(tmp_path: Path, small_input: Path) -> Path:
    """A fresh copy of the small input folder at ``tmp_path/in``; outputs go beside it."""
    shutil.copytree(small_input, tmp_path / "in")
    return tmp_path


def listing(folder: Path) -> set[str]:
    return {str(p.relative_to(folder)) for p in folder.rglob("*")}


def fails_cleanly(argv: list[str], capfd, where: Path, *mentions: str) -> str:
    """Run ``strider argv``; check exit 2, one stderr line naming ``mentions``, and ``where`` unchanged."""
    before = listing(where)
    code = main(argv)
    out, err = capfd.readouterr()
    lines = err.splitlines()
    assert code == 2, (argv, out, err)
    assert len(lines) == 1, err
    assert lines[0].startswith("strider: error: "), err
    for m in mentions:
        assert m in lines[0], (m, lines[0])
    print(f"\n{' '.join(argv[:1])}: {lines[0]}")  # shown with pytest -s
    after = listing(where)
    assert after == before, f"left behind: {sorted(after - before)}; removed: {sorted(before - after)}"
    return lines[0]


def track(work: Path, *extra: str) -> list[str]:
    return ["track", str(work / "in"), "-o", str(work / "out"), "--no-video", "-q", *extra]


# ------------------------------------------------------------------------------------------ input folder
def test_missing_input_folder(work, capfd):
    fails_cleanly(["track", str(work / "nope"), "-o", str(work / "out"), "-q"], capfd, work,
                  str(work / "nope"), "no such input folder")


def test_missing_camera_folder(work, capfd):
    shutil.rmtree(work / "in" / "cam2")
    fails_cleanly(track(work), capfd, work, str(work / "in" / "cam2"), "missing camera folder")


def test_empty_camera_folder(work, capfd):
    for p in (work / "in" / "cam1").iterdir():
        p.unlink()
    fails_cleanly(track(work), capfd, work, str(work / "in" / "cam1"), "no images (")


def test_unequal_image_counts(work, capfd):
    (work / "in" / "cam1" / "000003.jpg").unlink()
    fails_cleanly(track(work), capfd, work, str(work / "in"), "cam0: 4", "cam1: 3")


def test_missing_rig_file(work, capfd):
    (work / "in" / "rig.yaml").unlink()
    fails_cleanly(track(work), capfd, work, str(work / "in" / "rig.yaml"), "no such rig file")


@pytest.mark.parametrize("frame", [0, 2])  # 0: caught when the folder is opened; 2: while streaming
def test_unreadable_image(work, capfd, frame):
    bad = work / "in" / "cam1" / f"{frame:06d}.jpg"
    bad.write_bytes(b"\xff\xd8 this is not a JPEG at all \xff\xd9")
    fails_cleanly(track(work), capfd, work, str(bad), "not a readable image")


@pytest.mark.parametrize("frame", [0, 2])
def test_truncated_image(work, capfd, frame):
    bad = work / "in" / "cam0" / f"{frame:06d}.jpg"
    data = bad.read_bytes()
    bad.write_bytes(data[: len(data) // 2])
    fails_cleanly(track(work), capfd, work, str(bad), "truncated")


def test_empty_image_file(work, capfd):
    bad = work / "in" / "cam2" / "000001.jpg"
    bad.write_bytes(b"")
    fails_cleanly(track(work), capfd, work, str(bad), "truncated or empty")


def test_unreadable_image_file(work, capfd):
    bad = work / "in" / "cam2" / "000001.jpg"
    bad.unlink()
    bad.mkdir()  # a folder named like an image is skipped: the counts then differ
    fails_cleanly(track(work), capfd, work, "different numbers of images")


@pytest.mark.parametrize("frame", [0, 3])
def test_image_size_not_the_rigs(work, capfd, frame):
    bad = work / "in" / "cam2" / f"{frame:06d}.jpg"
    image = cv2.imread(str(bad))
    cv2.imwrite(str(bad), cv2.resize(image, (320, 240)))
    fails_cleanly(track(work), capfd, work, str(bad), "320×240", "640×480", "cam2")


# ------------------------------------------------------------------------------------------------- rig
def edit_rig(work: Path, pattern: str, replacement: str, count: int = 1) -> Path:
    path = work / "in" / "rig.yaml"
    text = path.read_text()
    new, n = re.subn(pattern, replacement, text, count=count, flags=re.S)
    assert n == count, pattern
    path.write_text(new)
    return path


def test_rig_missing_fps(work, capfd):
    rig = edit_rig(work, r"fps: 14\.\n", "")
    fails_cleanly(track(work), capfd, work, str(rig), "missing field 'fps'")


def test_rig_camera_missing_field(work, capfd):
    # delete camera 1's K matrix (the second "K: !!opencv-matrix" block)
    path = work / "in" / "rig.yaml"
    text = path.read_text()
    first = text.index("K: !!opencv-matrix")
    second = text.index("K: !!opencv-matrix", first + 1)
    end = text.index("dist:", second)
    path.write_text(text[:second] + text[end:])
    fails_cleanly(track(work), capfd, work, str(path), "camera cam1", "missing field 'K'")


def test_rig_non_rotation_r(work, capfd):
    # camera 0's R: its first entry 1. → 2. (R Rᵀ ≠ I)
    rig = edit_rig(work, r"(R: !!opencv-matrix.*?data: \[ )1\.", r"\g<1>2.")
    fails_cleanly(track(work), capfd, work, str(rig), "camera cam0", "R is not a rotation")


def test_rig_reflection_r(work, capfd):
    # det R = −1: negate camera 0's first row
    rig = edit_rig(work, r"(R: !!opencv-matrix.*?data: \[ )1\., 0\., 0\.,", r"\g<1>-1., 0., 0.,")
    fails_cleanly(track(work), capfd, work, str(rig), "camera cam0", "R is not a rotation")


@pytest.mark.parametrize("focal", ["0.", "-554.25625842204079"])
def test_rig_non_positive_focal_length(work, capfd, focal):
    rig = edit_rig(work, r"(K: !!opencv-matrix.*?data: \[ )554\.25625842204079", rf"\g<1>{focal}")
    fails_cleanly(track(work), capfd, work, str(rig), "camera cam0", "focal length must be positive")


def test_rig_not_yaml(work, capfd):
    rig = work / "in" / "rig.yaml"
    rig.write_bytes(b"%YAML:1.0\n---\ncameras: [ {\n")
    fails_cleanly(track(work), capfd, work, str(rig))


# ------------------------------------------------------------------------------------------------- BVH
@pytest.fixture(scope="module")
def bad_bvhs(tmp_path_factory) -> dict[str, Path]:
    """Three broken copies of a CMU clip: no MOTION, a wrong channel count, a NaN value."""
    root = tmp_path_factory.mktemp("bvh")
    text = CLIP.read_text()
    head, motion = text.split("MOTION", 1)
    lines = motion.splitlines()  # ['', 'Frames: N', 'Frame Time: T', data…]
    out = {"no-motion": head}
    out["channels"] = head.replace("CHANNELS 3 Zrotation Yrotation Xrotation", "CHANNELS 2 Zrotation Yrotation",
                                   1) + "MOTION" + motion
    nan_row = lines[5].split()
    nan_row[7] = "nan"
    out["nan"] = "MOTION".join([head, "\n".join(lines[:5] + [" ".join(nan_row)] + lines[6:]) + "\n"])
    paths = {}
    for name, body in out.items():
        paths[name] = root / f"{name}.bvh"
        paths[name].write_text(body)
    return paths


BVH_ERRORS = {"no-motion": "no MOTION section", "channels": "values, the hierarchy has",
              "nan": "NaN or infinite value"}


@pytest.mark.parametrize("case", sorted(BVH_ERRORS))
def test_bad_bvh_for_synth(work, capfd, bad_bvhs, case):
    fails_cleanly(["synth", str(bad_bvhs[case]), "-o", str(work / "synth"), "--frames", "3", "--quiet"],
                  capfd, work, str(bad_bvhs[case]), BVH_ERRORS[case])


@pytest.mark.parametrize("case", sorted(BVH_ERRORS))
def test_bad_bvh_for_model_build(work, capfd, bad_bvhs, case):
    fails_cleanly(["model", "build", str(bad_bvhs[case]), str(CLIP), "-o", str(work / "m.npz"), "-q"],
                  capfd, work, str(bad_bvhs[case]), BVH_ERRORS[case])


@pytest.mark.parametrize("case", sorted(BVH_ERRORS))
def test_bad_bvh_for_track_skeleton(work, capfd, bad_bvhs, case):
    fails_cleanly(track(work, "--skeleton", str(bad_bvhs[case])), capfd, work, str(bad_bvhs[case]),
                  BVH_ERRORS[case])


def test_missing_bvh(work, capfd):
    fails_cleanly(["synth", str(work / "nope.bvh"), "-o", str(work / "synth"), "--quiet"], capfd, work,
                  str(work / "nope.bvh"), "no such BVH file")


TINY_BVH = ("HIERARCHY\nROOT Hips\n{\n OFFSET 0 0 0\n CHANNELS 6 Xposition Yposition Zposition Zrotation "
            "Yrotation Xrotation\n JOINT Leg\n {\n  OFFSET 0 -10 0\n  CHANNELS 3 Zrotation Yrotation Xrotation\n"
            "  End Site\n  {\n   OFFSET 0 -10 0\n  }\n }\n}\nMOTION\nFrames: 3\nFrame Time: 0.01\n"
            + "".join(f"{t} 0 0 0 0 0 0 0 0\n" for t in range(3)))


@pytest.mark.parametrize("command", ["track", "synth", "model"])
def test_bvh_that_is_not_a_cmu_skeleton(work, capfd, command):
    """A well-formed BVH whose hierarchy is not CMU's: the body model and the motion model cannot use it."""
    bvh = work / "tiny.bvh"
    bvh.write_text(TINY_BVH)
    argv = {"track": track(work, "--skeleton", str(bvh)),
            "synth": ["synth", str(bvh), "-o", str(work / "synth"), "--quiet"],
            "model": ["model", "build", str(bvh), "-o", str(work / "m.npz"), "-q"]}[command]
    fails_cleanly(argv, capfd, work, str(bvh), "not a CMU skeleton", "LeftUpLeg")


# ---------------------------------------------------------------------------------------------- models
def test_model_of_another_format_version(work, capfd):
    model = load_motion_model("walk")
    path = work / "future.npz"
    save_motion_model(path, dataclasses.replace(model, format_version=model.format_version + 1))
    fails_cleanly(track(work, "--model", str(path)), capfd, work, str(path),
                  f"format version {model.format_version + 1}")


def test_model_that_is_not_a_model(work, capfd):
    path = work / "junk.npz"
    path.write_bytes(b"PK\x03\x04 not really a zip")
    fails_cleanly(track(work, "--model", str(path)), capfd, work, str(path), "not a Strider motion model")


def test_missing_model(work, capfd):
    fails_cleanly(track(work, "--model", str(work / "nope.npz")), capfd, work, str(work / "nope.npz"),
                  "no such motion model file")


def test_model_info_of_another_format_version(work, capfd):
    model = load_motion_model("walk")
    path = work / "old.npz"
    save_motion_model(path, dataclasses.replace(model, format_version=0))
    fails_cleanly(["model", "info", str(path)], capfd, work, str(path), "format version 0")


# ---------------------------------------------------------------------------------------------- outputs
def test_existing_output_folder_is_refused_and_kept(work, capfd):
    out = work / "out"
    out.mkdir()
    (out / "joints.csv").write_text("precious\n")
    fails_cleanly(track(work), capfd, work, str(out), "output folder exists", "--overwrite")
    assert (out / "joints.csv").read_text() == "precious\n"


def test_output_path_that_is_a_file(work, capfd):
    out = work / "out"
    out.write_text("a file\n")
    fails_cleanly(track(work, "--overwrite"), capfd, work, str(out), "not a folder")
    assert out.read_text() == "a file\n"


def test_existing_synth_folder_is_refused(work, capfd):
    (work / "synth").mkdir()
    fails_cleanly(["synth", str(CLIP), "-o", str(work / "synth"), "--frames", "3", "--quiet"], capfd, work,
                  str(work / "synth"), "--overwrite")


def test_bad_numeric_argument(work, capfd):
    fails_cleanly(track(work, "--iterations", "0"), capfd, work, "--iterations")


# ------------------------------------------------------------------------------------------------- eval
def write_joints(path: Path, frames: int, joints=("Hips", "Spine", "LeftUpLeg", "LeftLeg", "LeftFoot",
                                                  "RightUpLeg", "RightLeg", "RightFoot")) -> Path:
    rng = np.random.default_rng(frames)
    rows = ["frame,time_s,joint,x,y,z"]
    for t in range(frames):
        for j in joints:
            x, y, z = rng.normal(size=3)
            rows.append(f"{t},{t / 14:.6f},{j},{x:.6f},{y:.6f},{z:.6f}")
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text("\n".join(rows) + "\n")
    return path


def test_eval_mismatched_frame_counts(work, capfd):
    pred = write_joints(work / "out" / "joints.csv", 5)
    truth = write_joints(work / "truth" / "joints.csv", 7)
    fails_cleanly(["eval", str(work / "out"), str(work / "truth")], capfd, work, str(pred), str(truth),
                  "5 frames", "7")


def test_eval_missing_joints_file(work, capfd):
    write_joints(work / "truth" / "joints.csv", 7)
    (work / "out").mkdir()
    fails_cleanly(["eval", str(work / "out"), str(work / "truth")], capfd, work,
                  str(work / "out" / "joints.csv"), "no such joints file")


def test_eval_bad_joints_file(work, capfd):
    pred = work / "out" / "joints.csv"
    pred.parent.mkdir()
    pred.write_text("frame,time_s,joint,x,y,z\n0,0.0,Hips,1.0,oops,2.0\n")
    write_joints(work / "truth" / "joints.csv", 1)
    fails_cleanly(["eval", str(work / "out"), str(work / "truth")], capfd, work, f"{pred}:2", "non-numeric")


def test_generic_skeleton_is_a_valid_skeleton():
    """Sanity of the fixture data the BVH cases start from."""
    from tracking.bvh import read_bvh

    assert read_bvh(generic_skeleton_path()).skeleton.n_joints == read_bvh(CLIP).skeleton.n_joints

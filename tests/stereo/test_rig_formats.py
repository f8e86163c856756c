"""Rig files: rig.yaml, EasyMocap and COLMAP round trips keep every value; each bad rig is one InputError."""

from __future__ import annotations

import re
from pathlib import Path

import cv2
import numpy as np
import pytest

from stereo.errors import InputError
from stereo.rig import Camera, Rig, read_rig_yaml, write_rig_yaml
from stereo.rig_formats import (
    convert_rig,
    detect_format,
    output_format,
    read_colmap,
    read_easymocap,
    read_rig,
    write_colmap,
    write_easymocap,
)


def random_rig(seed: int = 0, *, k3: float = 0.002, n: int = 3) -> Rig:
    """A rig with every value random (non-round), distortion and rotations included."""
    rng = np.random.default_rng(seed)
    cams = []
    for i in range(n):
        rvec = rng.normal(scale=0.4, size=3)
        K = np.array([[rng.uniform(400, 700), 0, rng.uniform(300, 340)],
                      [0, rng.uniform(400, 700), rng.uniform(220, 260)], [0, 0, 1]])
        dist = np.array([*rng.normal(scale=0.05, size=4), k3 if i != 1 else 0.0])
        cams.append(Camera(name=f"cam{i}", width=640, height=480, K=K, dist=dist, R=cv2.Rodrigues(rvec)[0],
                           t=rng.normal(size=3)))
    return Rig(tuple(cams), fps=14.285714285714286)


def assert_same_rig(a: Rig, b: Rig, *, rtol: float = 1e-13, atol: float = 1e-13) -> None:
    assert a.names == b.names
    assert a.fps == pytest.approx(b.fps, rel=1e-15)
    for ca, cb in zip(a.cameras, b.cameras, strict=True):
        assert (ca.width, ca.height) == (cb.width, cb.height)
        for field in ("K", "dist", "R", "t"):
            np.testing.assert_allclose(getattr(ca, field), getattr(cb, field), rtol=rtol, atol=atol, err_msg=field)


# ------------------------------------------------------------------------------------------------ round trips
def test_rig_yaml_round_trip(tmp_path: Path) -> None:
    rig = random_rig()
    write_rig_yaml(tmp_path / "rig.yaml", rig)
    assert_same_rig(read_rig_yaml(tmp_path / "rig.yaml"), rig, rtol=0, atol=0)


def test_easymocap_round_trip(tmp_path: Path) -> None:
    rig = random_rig(1)
    write_easymocap(tmp_path / "em", rig)
    assert (tmp_path / "em" / "intri.yml").is_file() and (tmp_path / "em" / "extri.yml").is_file()
    back = read_easymocap(tmp_path / "em")
    assert_same_rig(back, rig, rtol=0, atol=0)
    assert_same_rig(read_easymocap(tmp_path / "em" / "extri.yml"), rig, rtol=0, atol=0)


def test_colmap_round_trip(tmp_path: Path) -> None:
    rig = random_rig(2)  # cam1 has k3 = 0 (OPENCV model), the others FULL_OPENCV
    write_colmap(tmp_path / "colmap", rig)
    names = {p.name for p in (tmp_path / "colmap").iterdir()}
    assert {"cameras.txt", "images.txt", "points3D.txt", "rigs.txt", "frames.txt"} <= names
    text = (tmp_path / "colmap" / "cameras.txt").read_text()
    assert "FULL_OPENCV" in text and re.search(r"^2 OPENCV ", text, re.M)
    assert_same_rig(read_colmap(tmp_path / "colmap"), rig, rtol=1e-14, atol=1e-14)


def test_colmap_pinhole_and_principal_point_convention(tmp_path: Path) -> None:
    rig = random_rig(3, k3=0.0)
    cams = tuple(Camera(c.name, c.width, c.height, c.K, np.zeros(5), c.R, c.t) for c in rig.cameras)
    rig = Rig(cams, 14.0)
    write_colmap(tmp_path, rig)
    line = next(ln for ln in (tmp_path / "cameras.txt").read_text().splitlines() if ln.startswith("1 "))
    model, *params = line.split()[1:2] + line.split()[4:]
    assert model == "PINHOLE"
    # COLMAP's top-left pixel centre is (0.5, 0.5), OpenCV's (0, 0)
    assert float(params[2]) == pytest.approx(rig.cameras[0].K[0, 2] + 0.5, abs=1e-12)
    assert_same_rig(read_colmap(tmp_path), rig, rtol=1e-14, atol=1e-14)


@pytest.mark.parametrize("via", ["easymocap", "colmap", "yaml"])
def test_convert_chain_keeps_every_value(tmp_path: Path, via: str) -> None:
    rig = random_rig(4)
    write_rig_yaml(tmp_path / "rig.yaml", rig)
    mid = tmp_path / ("mid.yaml" if via == "yaml" else "mid")
    convert_rig(tmp_path / "rig.yaml", mid, to=via)
    convert_rig(mid, tmp_path / "back.yaml")
    assert_same_rig(read_rig_yaml(tmp_path / "back.yaml"), rig, rtol=1e-14, atol=1e-14)


def test_colmap_without_points3d_and_rigs_reads(tmp_path: Path) -> None:
    rig = random_rig(5)
    write_colmap(tmp_path, rig)
    for name in ("points3D.txt", "rigs.txt", "frames.txt"):
        (tmp_path / name).unlink()
    back = read_colmap(tmp_path, fps=20.0)
    assert back.fps == 20.0
    assert_same_rig(back, Rig(rig.cameras, 20.0), rtol=1e-14, atol=1e-14)


def test_easymocap_foreign_files_need_size_and_fps(tmp_path: Path) -> None:
    """Files as EasyMocap writes them: no W_/H_/fps, dist 1×4, only the Rodrigues R_ in extri.yml."""
    rig = random_rig(6, k3=0.0)
    intri = cv2.FileStorage(str(tmp_path / "intri.yml"), cv2.FILE_STORAGE_WRITE)
    extri = cv2.FileStorage(str(tmp_path / "extri.yml"), cv2.FILE_STORAGE_WRITE)
    for fs in (intri, extri):
        fs.startWriteStruct("names", cv2.FILE_NODE_SEQ)
        for c in rig.cameras:
            fs.write("", c.name)
        fs.endWriteStruct()
    for c in rig.cameras:
        intri.write(f"K_{c.name}", c.K)
        intri.write(f"dist_{c.name}", c.dist[:4].reshape(1, 4))
        extri.write(f"R_{c.name}", cv2.Rodrigues(c.R)[0])
        extri.write(f"T_{c.name}", c.t.reshape(3, 1))
    intri.release()
    extri.release()
    with pytest.raises(InputError, match=r"intri\.yml: missing field 'fps'"):
        read_easymocap(tmp_path)
    with pytest.raises(InputError, match=r"intri\.yml: camera cam0: missing field 'W_cam0'"):
        read_easymocap(tmp_path, fps=14.0)
    back = read_easymocap(tmp_path, fps=14.0, size=(640, 480))
    assert_same_rig(back, Rig(rig.cameras, 14.0), rtol=1e-12, atol=1e-12)


def test_detect_and_output_format(tmp_path: Path) -> None:
    rig = random_rig(7)
    write_rig_yaml(tmp_path / "rig.yaml", rig)
    write_easymocap(tmp_path / "em", rig)
    write_colmap(tmp_path / "cm", rig)
    assert detect_format(tmp_path) == "yaml"  # an input folder
    assert detect_format(tmp_path / "rig.yaml") == "yaml"
    assert detect_format(tmp_path / "em") == "easymocap"
    assert detect_format(tmp_path / "em" / "intri.yml") == "easymocap"
    assert detect_format(tmp_path / "cm") == "colmap"
    assert detect_format(tmp_path / "cm" / "images.txt") == "colmap"
    assert_same_rig(read_rig(tmp_path / "cm" / "cameras.txt"), rig, rtol=1e-14, atol=1e-14)
    assert output_format(tmp_path / "x.yml") == "yaml"
    assert output_format(tmp_path / "new" / "intri.yml") == "easymocap"
    assert output_format(tmp_path / "cm") == "colmap"
    with pytest.raises(InputError, match="pass --to"):
        output_format(tmp_path / "brand_new_folder")
    with pytest.raises(InputError, match="no rig.yaml, cameras.txt"):
        detect_format(_empty(tmp_path / "empty"))


def _empty(p: Path) -> Path:
    p.mkdir()
    return p


# ------------------------------------------------------------------------------------------------ bad rigs
def _write_yaml(tmp_path: Path, rig: Rig) -> Path:
    write_rig_yaml(tmp_path / "rig.yaml", rig)
    return tmp_path / "rig.yaml"


def _edit(path: Path, pattern: str, repl: str) -> None:
    text = path.read_text()
    new, n = re.subn(pattern, repl, text, count=1, flags=re.S)
    assert n == 1, pattern
    path.write_text(new)


def test_bad_yaml_missing_field(tmp_path: Path) -> None:
    path = _write_yaml(tmp_path, random_rig())
    _edit(path, r"\n\s+K: !!opencv-matrix.*?data: \[[^\]]*\]", "")
    with pytest.raises(InputError, match=r"rig\.yaml: camera cam0: missing field 'K'"):
        read_rig_yaml(path)


def test_bad_yaml_missing_fps(tmp_path: Path) -> None:
    path = _write_yaml(tmp_path, random_rig())
    _edit(path, r"fps: [^\n]*\n", "")
    with pytest.raises(InputError, match=r"rig\.yaml: missing field 'fps'"):
        read_rig_yaml(path)


def test_bad_yaml_r_not_rotation(tmp_path: Path) -> None:
    rig = random_rig()
    c = rig.cameras[1]
    bad = Camera(c.name, c.width, c.height, c.K, c.dist, c.R * 1.1, c.t)
    path = _write_yaml(tmp_path, Rig((rig.cameras[0], bad, rig.cameras[2]), rig.fps))
    with pytest.raises(InputError, match=r"rig\.yaml: camera cam1: R is not a rotation"):
        read_rig_yaml(path)


def test_bad_yaml_reflection_is_not_rotation(tmp_path: Path) -> None:
    rig = random_rig()
    c = rig.cameras[0]
    bad = Camera(c.name, c.width, c.height, c.K, c.dist, -c.R, c.t)
    with pytest.raises(InputError, match="R is not a rotation"):
        read_rig_yaml(_write_yaml(tmp_path, Rig((bad, *rig.cameras[1:]), rig.fps)))


@pytest.mark.parametrize("fx", [0.0, -500.0])
def test_bad_yaml_non_positive_focal(tmp_path: Path, fx: float) -> None:
    rig = random_rig()
    c = rig.cameras[2]
    K = c.K.copy()
    K[0, 0] = fx
    bad = Camera(c.name, c.width, c.height, K, c.dist, c.R, c.t)
    with pytest.raises(InputError, match=r"rig\.yaml: camera cam2: K: focal length must be positive"):
        read_rig_yaml(_write_yaml(tmp_path, Rig((*rig.cameras[:2], bad), rig.fps)))


def test_bad_yaml_wrong_value_count(tmp_path: Path) -> None:
    path = _write_yaml(tmp_path, random_rig())
    _edit(path, r"(dist: !!opencv-matrix\s+rows: 1\s+cols: )5(\s+dt: d\s+data: \[)([^,]*,)", r"\g<1>4\2")
    with pytest.raises(InputError, match=r"rig\.yaml: camera cam0: field 'dist'"):
        read_rig_yaml(path)


def test_bad_yaml_not_yaml_and_missing(tmp_path: Path) -> None:
    (tmp_path / "rig.yaml").write_text("this is: [not, a rig\n")
    with pytest.raises(InputError, match=r"rig\.yaml"):
        read_rig_yaml(tmp_path / "rig.yaml")
    with pytest.raises(InputError, match="no such rig file"):
        read_rig_yaml(tmp_path / "nope.yaml")


def test_bad_yaml_one_camera_and_duplicate_names(tmp_path: Path) -> None:
    rig = random_rig()
    with pytest.raises(InputError, match="at least 2 cameras"):
        read_rig_yaml(_write_yaml(tmp_path, Rig(rig.cameras[:1], rig.fps)))
    c = rig.cameras[1]
    dup = Camera("cam0", c.width, c.height, c.K, c.dist, c.R, c.t)
    with pytest.raises(InputError, match="names must be unique"):
        read_rig_yaml(_write_yaml(tmp_path, Rig((rig.cameras[0], dup), rig.fps)))


def test_bad_easymocap_fields(tmp_path: Path) -> None:
    rig = random_rig()
    write_easymocap(tmp_path, rig)
    intri = tmp_path / "intri.yml"
    good = intri.read_text()
    _edit(intri, r"K_cam1: !!opencv-matrix.*?data: \[[^\]]*\]\n", "")
    with pytest.raises(InputError, match=r"intri\.yml: camera cam1: missing field 'K_cam1'"):
        read_easymocap(tmp_path)
    intri.write_text(good)
    extri = tmp_path / "extri.yml"
    _edit(extri, r"T_cam2: !!opencv-matrix.*?data: \[[^\]]*\]\n", "")
    with pytest.raises(InputError, match=r"extri\.yml: camera cam2: missing field 'T_cam2'"):
        read_easymocap(tmp_path)
    (tmp_path / "extri.yml").unlink()
    with pytest.raises(InputError, match=r"extri\.yml: no such file"):
        read_easymocap(tmp_path)


def test_bad_easymocap_rotation_and_focal(tmp_path: Path) -> None:
    rig = random_rig()
    c = rig.cameras[0]
    K = c.K.copy()
    K[1, 1] = -1.0
    write_easymocap(tmp_path, Rig((Camera(c.name, c.width, c.height, K, c.dist, c.R, c.t), *rig.cameras[1:]), 14))
    with pytest.raises(InputError, match="camera cam0: K: focal length must be positive"):
        read_easymocap(tmp_path)
    write_easymocap(tmp_path, Rig((Camera(c.name, c.width, c.height, c.K, c.dist, 2 * c.R, c.t),
                                   *rig.cameras[1:]), 14))
    with pytest.raises(InputError, match="camera cam0: R is not a rotation"):
        read_easymocap(tmp_path)


def test_bad_colmap_files(tmp_path: Path) -> None:
    rig = random_rig()
    write_colmap(tmp_path, rig)
    cameras = tmp_path / "cameras.txt"
    good = cameras.read_text()
    cameras.write_text(re.sub(r"^1 FULL_OPENCV 640 480 [^\n]*", "1 FULL_OPENCV 640 480 500 abc", good, flags=re.M))
    with pytest.raises(InputError, match=r"not a readable COLMAP text model"):
        read_colmap(tmp_path)
    cameras.write_text(re.sub(r"^1 FULL_OPENCV 640 480 \S+", "1 FULL_OPENCV 640 480 -500", good, flags=re.M))
    with pytest.raises(InputError):
        read_colmap(tmp_path)
    cameras.write_text(re.sub(r"^1 FULL_OPENCV", "1 FISHEYE_SOMETHING", good, flags=re.M))
    with pytest.raises(InputError):
        read_colmap(tmp_path)
    cameras.write_text(good.replace("# strider fps:", "# other comment:"))
    with pytest.raises(InputError, match=r"cameras\.txt: missing field 'fps'"):
        read_colmap(tmp_path)
    (tmp_path / "images.txt").unlink()
    with pytest.raises(InputError, match=r"images\.txt: no such file"):
        read_colmap(tmp_path)


def test_colmap_cannot_store_skew(tmp_path: Path) -> None:
    rig = random_rig()
    c = rig.cameras[0]
    K = c.K.copy()
    K[0, 1] = 0.5
    with pytest.raises(InputError, match="skew"):
        write_colmap(tmp_path, Rig((Camera(c.name, c.width, c.height, K, c.dist, c.R, c.t), *rig.cameras[1:]), 14))


# A rig.yaml mutated by the fuzz tests (header lines dropped, so the mapping starts indented, then a dedented
# "-"): OpenCV 5.1's YAML parser loops for ever on it. Minimised to these lines.
HANGS_OPENCV = ("      K: !!opencv-matrix\n"
                "         data: [ 408.6, 0., 305.9, 0.,\n             678.4, 222.8, 0., 0., 1. ]\n"
                "         data: [ -0.0028, 0.0373,\n             -0.0923, 0.0783, 0.002 ]\n"
                "         data: [ 0.7438, -0.4437,\n             0.8584 ]\n"
                "         data: [ -0.0964, 0.6803,\n             -0.1365 ]\n"
                "   -\n")


def test_yaml_indented_less_than_its_root_is_an_input_error(tmp_path: Path) -> None:
    path = tmp_path / "rig.yaml"
    path.write_text(HANGS_OPENCV)
    with pytest.raises(InputError, match=r"rig\.yaml: line 10 is indented less than the first line"):
        read_rig_yaml(path)


def test_a_parser_that_does_not_finish_is_abandoned(tmp_path: Path) -> None:
    """The safety net behind the indentation check: in a child process (the abandoned parser thread spins
    until its process ends), with the check off and a 1 s limit, the hang becomes one InputError line."""
    import subprocess
    import sys

    path = tmp_path / "rig.yaml"
    path.write_text(HANGS_OPENCV)
    code = ("import sys, stereo.rig as r\n"
            "r._check_yaml_indentation = lambda *a: None\nr.PARSE_TIMEOUT_S = 1.0\n"
            "from stereo.errors import InputError\n"
            f"try:\n    r.read_rig_yaml({str(path)!r})\nexcept InputError as e:\n    print(e)\n    sys.exit(2)\n")
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60,
                          cwd=Path(__file__).resolve().parents[2])
    assert done.returncode == 2, done.stderr
    assert "YAML parser did not finish within 1 s" in done.stdout


def test_upright_deviation_tells_a_z_up_world_from_a_y_up_one() -> None:
    from dataclasses import replace

    from stereo_scenes import trinocular_rig

    from stereo.rig import upright_deviation_deg

    rig = trinocular_rig()
    assert upright_deviation_deg(rig) < 5.0  # cameras upright, looking slightly down
    # the same rig in a world whose Y is up (world' = Q · world, Q turning +Z onto +Y): R' = R Qᵀ
    q = np.array([[1.0, 0, 0], [0, 0, 1], [0, -1, 0]])
    y_up = Rig(tuple(replace(c, R=c.R @ q.T, t=c.t) for c in rig.cameras), rig.fps)
    assert 85.0 < upright_deviation_deg(y_up) < 95.0
    z_down = Rig(tuple(replace(c, R=c.R @ np.diag([1.0, -1.0, -1.0]), t=c.t) for c in rig.cameras), rig.fps)
    assert upright_deviation_deg(z_down) > 85.0
    # cameras turned a quarter on their axes (portrait images) in a Z-up world are upright
    quarter = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
    portrait = Rig(tuple(replace(c, R=quarter @ c.R, t=quarter @ c.t) for c in rig.cameras), rig.fps)
    assert upright_deviation_deg(portrait) < 5.0

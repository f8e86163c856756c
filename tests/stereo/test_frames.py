"""The input-folder reader: the layout's checks (one InputError line naming the file) and frame streaming."""

from __future__ import annotations

import types
from pathlib import Path

import cv2
import numpy as np
import pytest
from stereo_scenes import trinocular_rig

from stereo.errors import InputError
from stereo.frames import frame_order, iter_frames, open_input_folder, read_background, read_frame
from stereo.rig import write_rig_yaml

W, H = 64, 48


def make_folder(root: Path, n: int = 4, *, ext: str = ".png", background: bool = True, truth: bool = True) -> Path:
    rig = trinocular_rig(f=60.0, size=(W, H))
    write_rig_yaml(root / "rig.yaml", rig)
    rng = np.random.default_rng(0)
    for cam in rig.cameras:
        (root / cam.name).mkdir()
        for i in range(n):
            cv2.imwrite(str(root / cam.name / f"{i:06d}{ext}"), rng.integers(0, 255, (H, W, 3), dtype=np.uint8))
    if background:
        (root / "background").mkdir()
        for cam in rig.cameras:
            cv2.imwrite(str(root / "background" / f"{cam.name}.png"), np.full((H, W, 3), 7, np.uint8))
    if truth:
        (root / "truth").mkdir()
        (root / "truth" / "joints.csv").write_text("frame,time_s,joint,x,y,z\n")
    return root


def test_open_and_stream(tmp_path: Path) -> None:
    folder = open_input_folder(make_folder(tmp_path, n=5))
    assert folder.n_frames == 5 and folder.rig.names == ("cam0", "cam1", "cam2")
    assert [p.name for p in folder.image_paths["cam1"]] == [f"{i:06d}.png" for i in range(5)]
    assert set(folder.background_paths) == {"cam0", "cam1", "cam2"}
    assert folder.truth_joints_path == tmp_path / "truth" / "joints.csv"
    assert folder.time_s(7) == pytest.approx(0.5)
    frame = read_frame(folder, 3)
    assert list(frame) == ["cam0", "cam1", "cam2"]
    assert all(img.shape == (H, W, 3) and img.dtype == np.uint8 for img in frame.values())
    np.testing.assert_array_equal(frame["cam2"], cv2.imread(str(tmp_path / "cam2" / "000003.png")))
    frames = iter_frames(folder, start=1, step=2)
    assert isinstance(frames, types.GeneratorType)
    assert [i for i, _ in frames] == [1, 3]
    bg = read_background(folder)
    assert bg is not None and int(bg["cam0"][0, 0, 0]) == 7
    with pytest.raises(IndexError):
        read_frame(folder, 5)


def test_optional_parts_absent_and_jpeg_and_grey(tmp_path: Path) -> None:
    root = make_folder(tmp_path, n=2, ext=".jpg", background=False, truth=False)
    cv2.imwrite(str(root / "cam0" / "000001.jpg"), np.zeros((H, W), np.uint8), [cv2.IMWRITE_JPEG_QUALITY, 95])
    folder = open_input_folder(root)
    assert folder.background_paths is None and folder.truth_joints_path is None
    assert read_background(folder) is None
    assert read_frame(folder, 1)["cam0"].shape == (H, W, 3)


def test_streaming_checks_each_frame_when_read(tmp_path: Path) -> None:
    """Only the first images are decoded on open; a later bad image fails when its frame is read."""
    root = make_folder(tmp_path, n=3)
    (root / "cam1" / "000002.png").write_bytes(b"garbage")
    folder = open_input_folder(root)
    seen = []
    with pytest.raises(InputError, match=r"cam1/000002\.png: truncated or empty image file"):
        for i, _ in iter_frames(folder):
            seen.append(i)
    assert seen == [0, 1]


def test_missing_folder(tmp_path: Path) -> None:
    with pytest.raises(InputError, match="no such input folder"):
        open_input_folder(tmp_path / "nope")


def test_missing_rig(tmp_path: Path) -> None:
    root = make_folder(tmp_path)
    (root / "rig.yaml").unlink()
    with pytest.raises(InputError, match=r"rig\.yaml: no such rig file"):
        open_input_folder(root)


def test_missing_camera_folder(tmp_path: Path) -> None:
    root = make_folder(tmp_path)
    for p in (root / "cam2").iterdir():
        p.unlink()
    (root / "cam2").rmdir()
    with pytest.raises(InputError, match=r"cam2: missing camera folder for camera 'cam2'"):
        open_input_folder(root)


def test_empty_camera_folder(tmp_path: Path) -> None:
    root = make_folder(tmp_path)
    for p in (root / "cam0").iterdir():
        p.unlink()
    with pytest.raises(InputError, match=r"cam0: no images \("):
        open_input_folder(root)


def test_unequal_counts(tmp_path: Path) -> None:
    root = make_folder(tmp_path, n=4)
    (root / "cam1" / "000003.png").unlink()
    with pytest.raises(InputError, match=r"different numbers of images \(cam0: 4, cam1: 3, cam2: 4\)"):
        open_input_folder(root)


def test_unreadable_image(tmp_path: Path) -> None:
    root = make_folder(tmp_path)
    data = (root / "cam0" / "000000.png").read_bytes()
    (root / "cam0" / "000000.png").write_bytes(data[:40] + bytes(200) + data[-12:])  # IEND kept, body broken
    with pytest.raises(InputError, match=r"cam0/000000\.png: not a readable image"):
        open_input_folder(root)


@pytest.mark.parametrize("ext", [".png", ".jpg"])
def test_truncated_image(tmp_path: Path, ext: str) -> None:
    root = make_folder(tmp_path, n=2, ext=ext)
    path = root / "cam2" / f"000001{ext}"
    data = path.read_bytes()
    path.write_bytes(data[: len(data) * 2 // 3])
    folder = open_input_folder(root)
    with pytest.raises(InputError, match=rf"cam2/000001\{ext}: truncated or empty image file"):
        read_frame(folder, 1)


def test_image_size_not_the_rigs(tmp_path: Path) -> None:
    root = make_folder(tmp_path, n=2)
    cv2.imwrite(str(root / "cam1" / "000000.png"), np.zeros((H, W + 2, 3), np.uint8))
    with pytest.raises(InputError, match=r"cam1/000000\.png: image is 66×48 but the rig says camera 'cam1' is 64×48"):
        open_input_folder(root)


def test_bad_background_image_size(tmp_path: Path) -> None:
    root = make_folder(tmp_path, n=1)
    cv2.imwrite(str(root / "background" / "cam0.png"), np.zeros((10, 10, 3), np.uint8))
    with pytest.raises(InputError, match=r"background/cam0\.png: image is 10×10"):
        read_background(open_input_folder(root))


def test_unpadded_frame_numbers_keep_their_order_and_other_formats_read(tmp_path: Path) -> None:
    """Renderers that write frame1.bmp … frame12.bmp: read in frame order (text order would put frame10–12
    between frame1 and frame2), and a JPEG background is found."""
    rig = trinocular_rig(f=60.0, size=(W, H))
    write_rig_yaml(tmp_path / "rig.yaml", rig)
    (tmp_path / "background").mkdir()
    for cam in rig.cameras:
        (tmp_path / cam.name).mkdir()
        for i in range(1, 13):  # each image's value is its frame number
            cv2.imwrite(str(tmp_path / cam.name / f"frame{i}.bmp"), np.full((H, W, 3), 10 * i, np.uint8))
        cv2.imwrite(str(tmp_path / "background" / f"{cam.name}.jpg"), np.full((H, W, 3), 7, np.uint8))
    folder = open_input_folder(tmp_path)
    assert [p.name for p in folder.image_paths["cam0"]] == [f"frame{i}.bmp" for i in range(1, 13)]
    assert [int(images["cam2"][0, 0, 0]) for _, images in iter_frames(folder)] == [10 * i for i in range(1, 13)]
    assert folder.background_paths == {c.name: tmp_path / "background" / f"{c.name}.jpg" for c in rig.cameras}


def test_frame_order_matches_text_order_on_padded_names() -> None:
    names = [f"{i:06d}.png" for i in range(0, 1200, 7)] + ["a.png", "b10.png", "b9.png"]
    assert sorted(names[:-3], key=frame_order) == sorted(names[:-3])
    assert sorted(names[-3:], key=frame_order) == ["a.png", "b9.png", "b10.png"]

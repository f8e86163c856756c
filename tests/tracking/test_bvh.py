"""BVH reading and writing: round trips and bad files."""

from pathlib import Path

import numpy as np
import pytest

from stereo.errors import InputError
from tracking.bvh import read_bvh, write_bvh
from tracking.model_files import MOCAP_DIR
from tracking.skeleton import forward_kinematics

CLIP = MOCAP_DIR / "02" / "02_01.bvh"


def test_round_trip_reproduces_every_channel(tmp_path):
    m = read_bvh(CLIP)
    out = tmp_path / "copy.bvh"
    write_bvh(out, m)
    m2 = read_bvh(out)
    assert m2.skeleton.names == m.skeleton.names
    assert m2.channels == m.channels
    assert np.max(np.abs(np.rad2deg(m2.rotations - m.rotations))) < 1e-4
    assert np.max(np.abs(m2.root_positions - m.root_positions)) < 1e-6
    np.testing.assert_allclose(m2.skeleton.offsets, m.skeleton.offsets, atol=1e-6)


def test_channel_values_match_the_file():
    m = read_bvh(CLIP)
    lines = CLIP.read_text().splitlines()
    start = next(i for i, ln in enumerate(lines) if ln.startswith("MOTION")) + 3
    row = np.array([float(x) for x in lines[start + 10].split()])
    # root position in CMU units (x, y, z) Y-up → metres Z-up (x, -z, y)
    np.testing.assert_allclose(m.root_positions[10], np.array([row[0], -row[2], row[1]]) * 0.056444, rtol=1e-4)
    # LeftUpLeg is the 3rd joint: channels 9..11 are Z Y X rotations in degrees → world order YZX, -Z
    j = m.skeleton.names.index("LeftUpLeg")
    assert m.skeleton.orders[j] == "YZX"
    np.testing.assert_allclose(np.rad2deg(m.rotations[10, j]), [-row[9], row[10], row[11]], atol=1e-9)


def test_upright_and_metres():
    m = read_bvh(CLIP)
    _, pos = forward_kinematics(m.skeleton, m.global_poses()[1:], m.rotations[1:])
    head = pos[:, m.skeleton.index("Head"), 2]
    feet = pos[:, m.skeleton.index("LeftFoot"), 2]
    assert np.all(head - feet > 1.0) and np.all(head < 2.0)


def test_any_channel_order(tmp_path):
    text = """HIERARCHY
ROOT Hips
{
  OFFSET 0 0 0
  CHANNELS 6 Xposition Yposition Zposition Xrotation Yrotation Zrotation
  JOINT Leg
  {
    OFFSET 0 -10 0
    CHANNELS 2 Yrotation Xrotation
    End Site
    {
      OFFSET 0 -5 0
    }
  }
}
MOTION
Frames: 2
Frame Time: 0.1
1 2 3 10 20 30 40 50
4 5 6 -10 -20 -30 -40 -50
"""
    path = tmp_path / "a.bvh"
    path.write_text(text)
    m = read_bvh(path, unit_m=1.0)
    assert m.skeleton.orders == ("XZY", "ZXY")
    np.testing.assert_allclose(m.root_positions[0], [1, -3, 2])
    write_bvh(tmp_path / "b.bvh", m, unit_m=1.0)
    m2 = read_bvh(tmp_path / "b.bvh", unit_m=1.0)
    np.testing.assert_allclose(m2.rotations, m.rotations, atol=1e-8)
    assert not np.isnan(m2.skeleton.end_sites[1, 0])


def _motion_lines(path: Path) -> tuple[list[str], int]:
    lines = path.read_text().splitlines()
    return lines, next(i for i, ln in enumerate(lines) if ln.startswith("MOTION"))


def test_no_motion_section(tmp_path):
    lines, k = _motion_lines(CLIP)
    bad = tmp_path / "nomotion.bvh"
    bad.write_text("\n".join(lines[:k]))
    with pytest.raises(InputError, match="nomotion.bvh.*no MOTION"):
        read_bvh(bad)


def test_wrong_channel_count(tmp_path):
    lines, k = _motion_lines(CLIP)
    lines[k + 5] = lines[k + 5] + " 1.0"
    bad = tmp_path / "count.bvh"
    bad.write_text("\n".join(lines))
    with pytest.raises(InputError, match=rf"count.bvh:{k + 6}: frame 2 has 97 values"):
        read_bvh(bad)


def test_truncated_frames(tmp_path):
    lines, k = _motion_lines(CLIP)
    bad = tmp_path / "short.bvh"
    bad.write_text("\n".join(lines[: k + 10]))
    with pytest.raises(InputError, match="short.bvh.*truncated"):
        read_bvh(bad)


def test_nan_value(tmp_path):
    lines, k = _motion_lines(CLIP)
    lines[k + 4] = " ".join(["nan"] + lines[k + 4].split()[1:])
    bad = tmp_path / "nan.bvh"
    bad.write_text("\n".join(lines))
    with pytest.raises(InputError, match="nan.bvh"):
        read_bvh(bad)


def test_missing_file(tmp_path):
    with pytest.raises(InputError, match="no such BVH file"):
        read_bvh(tmp_path / "absent.bvh")


def test_not_a_bvh(tmp_path):
    bad = tmp_path / "junk.bvh"
    bad.write_text("hello world")
    with pytest.raises(InputError, match="junk.bvh:1"):
        read_bvh(bad)

"""Property: any mutation of a BVH file (byte flips, truncations, deleted or duplicated lines, swapped or replaced
numbers and words) either loads into a consistent :class:`~tracking.bvh.Motion` or raises our InputError with a
one-line message naming the file — never another exception."""

from __future__ import annotations

import math
import os
import tempfile
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from stereo.errors import InputError
from tracking.bvh import read_bvh
from tracking.model_files import MOCAP_DIR

# Seeded (the same examples every run, so CI cannot flicker); STRIDER_FUZZ_EXPLORE=1 draws new ones, as
# when looking for bugs (that is how the rig.yaml that hangs OpenCV's parser was found).
EXPLORE = bool(os.environ.get("STRIDER_FUZZ_EXPLORE"))

FRAMES = 6  # data rows kept from the clip (parsing cost grows with them; the mutations do not need more)


def small_clip() -> bytes:
    text = (MOCAP_DIR / "07" / "07_01.bvh").read_text()
    head, motion = text.split("MOTION", 1)
    lines = motion.strip("\n").splitlines()
    return (head + "MOTION\n" + f"Frames: {FRAMES}\n" + lines[1] + "\n" + "\n".join(lines[2:2 + FRAMES])
            + "\n").encode()


ORIGINAL = small_clip()
WORDS = ["nan", "-inf", "inf", "1e400", "-1", "0", "3", "6", "7", "2.5", "99999999999999999999", "-0", "{", "}",
         "ROOT", "JOINT", "End", "Site", "OFFSET", "CHANNELS", "MOTION", "HIERARCHY", "Frames:", "Frame", "Time:",
         "Xposition", "Yposition", "Zposition", "Xrotation", "Yrotation", "Zrotation", "Hips", "LeftLeg", "é", ""]


def _tokens(data: bytes) -> list[tuple[int, int]]:
    """(start, stop) byte spans of the whitespace-separated tokens."""
    spans, start = [], None
    for i, b in enumerate(data):
        if chr(b).isspace():
            if start is not None:
                spans.append((start, i))
                start = None
        elif start is None:
            start = i
    if start is not None:
        spans.append((start, len(data)))
    return spans


def _apply(data: bytes, op: tuple) -> bytes:
    kind, a, b, payload = op
    n = len(data)
    if n == 0:
        return data
    i = int(a * n)
    if kind == "flip":  # xor one byte with a non-zero mask
        out = bytearray(data)
        out[i] ^= payload[0] or 1
        return bytes(out)
    if kind == "bytes":  # overwrite a few bytes
        return data[:i] + payload + data[i + len(payload):]
    if kind == "truncate":
        return data[:i]
    lines = data.split(b"\n")
    li, lj = int(a * len(lines)), int(b * len(lines))
    if kind == "delete-line":
        return b"\n".join(lines[:li] + lines[li + 1:])
    if kind == "duplicate-line":
        return b"\n".join(lines[:li + 1] + lines[li:])
    if kind == "swap-lines":
        lines[li], lines[lj] = lines[lj], lines[li]
        return b"\n".join(lines)
    spans = _tokens(data)
    if not spans:
        return data
    ti, tj = spans[int(a * len(spans))], spans[int(b * len(spans))]
    if kind == "swap-tokens":
        if ti > tj:
            ti, tj = tj, ti
        if ti == tj:
            return data
        return (data[:ti[0]] + data[tj[0]:tj[1]] + data[ti[1]:tj[0]] + data[ti[0]:ti[1]] + data[tj[1]:])
    # "word": replace a token by an interesting word
    word = WORDS[payload[0] % len(WORDS)].encode()
    return data[:ti[0]] + word + data[ti[1]:]


KINDS = ["flip", "bytes", "truncate", "delete-line", "duplicate-line", "swap-lines", "swap-tokens", "word",
         "word", "word"]
ops = st.lists(st.tuples(st.sampled_from(KINDS), st.floats(0, 1, exclude_max=True),
                         st.floats(0, 1, exclude_max=True), st.binary(min_size=1, max_size=4)),
               min_size=1, max_size=4)


def mutate(data: bytes, mutations) -> bytes:
    for op in mutations:
        data = _apply(data, op)
    return data


def check_loaded(motion) -> None:
    """A file that loads gives a consistent Motion."""
    sk = motion.skeleton
    assert sk.n_joints == len(sk.parents) == len(sk.offsets) == len(sk.orders) == len(motion.channels)
    assert sk.parents[0] == -1 and all(0 <= sk.parents[j] < j for j in range(1, sk.n_joints))
    assert motion.rotations.shape == (motion.n_frames, sk.n_joints, 3)
    assert motion.root_positions.shape == (motion.n_frames, 3)
    assert all(sorted(o) == ["X", "Y", "Z"] for o in sk.orders)
    assert np.all(np.isfinite(motion.rotations)) and np.all(np.isfinite(motion.root_positions))
    assert np.all(np.isfinite(sk.offsets))
    assert math.isfinite(motion.frame_time_s) and motion.frame_time_s > 0
    assert np.all(np.isfinite(motion.global_poses()))


@pytest.fixture(scope="module")
def folder():
    with tempfile.TemporaryDirectory(prefix="strider-bvh-fuzz-") as tmp:
        yield Path(tmp)


def test_original_loads():
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "clip.bvh"
        path.write_bytes(ORIGINAL)
        motion = read_bvh(path)
    assert motion.n_frames == FRAMES
    check_loaded(motion)


@settings(max_examples=400, deadline=None, derandomize=not EXPLORE,
          suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(mutations=ops)
def test_mutated_bvh_loads_or_raises_input_error(folder: Path, mutations) -> None:
    path = folder / "clip.bvh"
    path.write_bytes(mutate(ORIGINAL, mutations))
    try:
        motion = read_bvh(path)
    except InputError as e:
        message = str(e)
        assert "\n" not in message and message.startswith(str(path)), message
    else:
        check_loaded(motion)


@pytest.mark.parametrize("old, new", [
    ("CHANNELS 3 Zrotation Yrotation Xrotation", "CHANNELS 3 Zrotation Zrotation Xrotation"),
    ("CHANNELS 6 Xposition Yposition Zposition Zrotation Yrotation Xrotation",
     "CHANNELS 6 Xrotation Yrotation Zrotation Zrotation Yrotation Xrotation"),
    ("CHANNELS 6 Xposition Yposition Zposition Zrotation Yrotation Xrotation",
     "CHANNELS 6 Xposition Yposition Xposition Zrotation Yrotation Xrotation"),
])
def test_repeated_rotation_channels_are_input_errors(folder: Path, old: str, new: str) -> None:
    """Found by the property test: a joint with a rotation axis twice (or more than three rotations)."""
    path = folder / "repeated.bvh"
    head, motion = ORIGINAL.decode().split("MOTION", 1)
    path.write_text(head.replace(old, new, 1) + "MOTION" + motion)
    with pytest.raises(InputError, match="twice"):
        read_bvh(path)

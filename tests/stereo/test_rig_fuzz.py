"""Property: any mutation of a rig file (rig.yaml, EasyMocap, COLMAP text) loads a valid rig or raises InputError
with a one-line message naming the file — never another exception (and never a crash: OpenCV's
``FileNode.mat()`` corrupted memory before we stopped using it).

Two families of mutations: raw byte edits (set, delete, insert) and structured ones (bit flips, truncations,
deleted, duplicated or swapped lines, swapped numbers, a token replaced by an awkward word such as ``nan``,
``-1``, ``]`` or ``!!opencv-matrix``).
"""

from __future__ import annotations

import os
import shutil
import tempfile
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from test_rig_formats import random_rig

from stereo.errors import InputError
from stereo.rig import read_rig_yaml, write_rig_yaml
from stereo.rig_formats import read_colmap, read_easymocap, write_colmap, write_easymocap

# Seeded (the same examples every run, so CI cannot flicker); STRIDER_FUZZ_EXPLORE=1 draws new ones, as
# when looking for bugs (that is how the rig.yaml that hangs OpenCV's parser was found).
EXPLORE = bool(os.environ.get("STRIDER_FUZZ_EXPLORE"))

CASES = {
    "rig.yaml": ("yaml", "rig.yaml"),
    "intri.yml": ("easymocap", "intri.yml"),
    "extri.yml": ("easymocap", "extri.yml"),
    "cameras.txt": ("colmap", "cameras.txt"),
    "images.txt": ("colmap", "images.txt"),
    "frames.txt": ("colmap", "frames.txt"),
}
edits = st.lists(st.tuples(st.sampled_from(["set", "delete", "insert"]), st.floats(0, 1, exclude_max=True),
                           st.binary(min_size=1, max_size=6)), min_size=1, max_size=4)
WORDS = ["nan", ".nan", ".inf", "-.Inf", "inf", "1e400", "-1", "0", "0.", "1", "3", "-554.2", "1e-300", "[", "]",
         "{", "}", ":", "-", ",", "!!opencv-matrix", "rows:", "cols:", "data:", "dt:", "d", "f", "name:", "K:", "R:",
         "t:", "dist:", "fps:", "width:", "height:", "cameras:", '"', "'", "&a", "*a", "%YAML:1.0", "---", "...",
         "PINHOLE", "OPENCV", "SIMPLE_RADIAL", "#", "é", ""]
structured = st.lists(st.tuples(st.sampled_from(["flip", "truncate", "delete-line", "duplicate-line", "swap-lines",
                                                 "swap-numbers", "word", "word"]),
                                st.floats(0, 1, exclude_max=True), st.floats(0, 1, exclude_max=True),
                                st.integers(0, 255)), min_size=1, max_size=4)


@pytest.fixture(scope="module")
def originals():
    root = Path(tempfile.mkdtemp(prefix="strider-fuzz-"))
    rig = random_rig(11)
    write_rig_yaml(root / "rig.yaml", rig)
    write_easymocap(root, rig)
    write_colmap(root, rig)
    yield root
    shutil.rmtree(root, ignore_errors=True)


def mutate(data: bytes, ops) -> bytes:
    b = bytearray(data)
    for op, where, payload in ops:
        pos = int(where * len(b)) if b else 0
        if op == "set":
            b[pos: pos + len(payload)] = payload
        elif op == "delete":
            del b[pos: pos + len(payload) * 4]
        else:
            b[pos:pos] = payload
    return bytes(b)


def _spans(data: bytes, number: bool) -> list[tuple[int, int]]:
    """Byte spans of whitespace/comma/bracket-separated tokens (only numeric ones when ``number``)."""
    out, start = [], None
    for i, c in enumerate(data + b" "):
        if chr(c).isspace() or c in b",[]{}":
            if start is not None:
                token = data[start:i]
                try:
                    float(token)
                    is_number = True
                except ValueError:
                    is_number = False
                if is_number or not number:
                    out.append((start, i))
                start = None
        elif start is None:
            start = i
    return out


def mutate_structured(data: bytes, ops) -> bytes:
    for kind, a, b, k in ops:
        if not data:
            return data
        if kind == "flip":
            out = bytearray(data)
            out[int(a * len(data))] ^= 1 << (k % 8)
            data = bytes(out)
        elif kind == "truncate":
            data = data[: int(a * len(data))]
        elif kind in ("delete-line", "duplicate-line", "swap-lines"):
            lines = data.split(b"\n")
            i, j = int(a * len(lines)), int(b * len(lines))
            if kind == "delete-line":
                del lines[i]
            elif kind == "duplicate-line":
                lines.insert(i, lines[i])
            else:
                lines[i], lines[j] = lines[j], lines[i]
            data = b"\n".join(lines)
        else:
            spans = _spans(data, number=kind == "swap-numbers")
            if not spans:
                continue
            s, t = spans[int(a * len(spans))], spans[int(b * len(spans))]
            if kind == "word":
                data = data[:s[0]] + WORDS[k % len(WORDS)].encode() + data[s[1]:]
            elif s != t:
                s, t = min(s, t), max(s, t)
                data = data[:s[0]] + data[t[0]:t[1]] + data[s[1]:t[0]] + data[s[0]:s[1]] + data[t[1]:]
    return data


def load_mutated(originals: Path, name: str, data: bytes) -> None:
    fmt, fname = CASES[name]
    with tempfile.TemporaryDirectory() as tmp:
        work = Path(tmp)
        for f in originals.iterdir():
            shutil.copy(f, work / f.name)
        (work / fname).write_bytes(data)
        reader = {"yaml": lambda: read_rig_yaml(work / "rig.yaml"), "easymocap": lambda: read_easymocap(work),
                  "colmap": lambda: read_colmap(work)}[fmt]
        try:
            rig = reader()
        except InputError as e:
            assert "\n" not in str(e)
            assert str(work) in str(e), str(e)  # names the file (or the folder of a multi-file format)
        else:
            assert len(rig.cameras) >= 2 and np.isfinite(rig.fps) and rig.fps > 0
            for cam in rig.cameras:
                assert cam.width > 0 and cam.height > 0 and cam.K[0, 0] > 0 and cam.K[1, 1] > 0
                np.testing.assert_allclose(cam.R @ cam.R.T, np.eye(3), atol=1e-3)
                assert all(np.all(np.isfinite(getattr(cam, f))) for f in ("K", "dist", "R", "t"))


@pytest.mark.parametrize("name", sorted(CASES))
@settings(max_examples=60, deadline=None, derandomize=not EXPLORE,
          suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(ops=edits)
def test_mutated_rig_loads_or_raises_input_error(originals: Path, name: str, ops) -> None:
    load_mutated(originals, name, mutate((originals / CASES[name][1]).read_bytes(), ops))


@pytest.mark.parametrize("name", sorted(CASES))
@settings(max_examples=80, deadline=None, derandomize=not EXPLORE,
          suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(ops=structured)
def test_structured_mutations_load_or_raise_input_error(originals: Path, name: str, ops) -> None:
    load_mutated(originals, name, mutate_structured((originals / CASES[name][1]).read_bytes(), ops))


@pytest.mark.parametrize("name, old, new", [
    ("extri.yml", b"- cam0", b"- .inf"),  # found by the property test: a camera name that is a non-finite number
    ("intri.yml", b"- cam0", b"- .nan"),
    ("rig.yaml", b"name: cam0", b"name: .inf"),
    ("rig.yaml", b"name: cam0", b"name: 2.5"),
])
def test_non_integer_camera_names_are_input_errors(originals: Path, name: str, old: bytes, new: bytes) -> None:
    data = (originals / CASES[name][1]).read_bytes()
    assert old in data
    with pytest.raises(InputError, match="must be a string or an integer"):
        fmt = CASES[name][0]
        with tempfile.TemporaryDirectory() as tmp:
            work = Path(tmp)
            for f in originals.iterdir():
                shutil.copy(f, work / f.name)
            (work / CASES[name][1]).write_bytes(data.replace(old, new, 1))
            {"yaml": lambda: read_rig_yaml(work / "rig.yaml"), "easymocap": lambda: read_easymocap(work)}[fmt]()


def test_non_finite_image_size_is_an_input_error(originals: Path, tmp_path: Path) -> None:
    for f in originals.iterdir():
        shutil.copy(f, tmp_path / f.name)
    intri = tmp_path / "intri.yml"
    text = intri.read_text()
    assert "W_cam0: 640" in text
    intri.write_text(text.replace("W_cam0: 640", "W_cam0: .nan", 1))
    with pytest.raises(InputError, match="W_cam0"):
        read_easymocap(tmp_path)

"""Property: any mutation of a rig file (rig.yaml, EasyMocap, COLMAP text) loads or raises InputError — never
another exception (and never a crash: OpenCV's ``FileNode.mat()`` corrupted memory before we stopped using it)."""

from __future__ import annotations

import shutil
import tempfile
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from test_rig_formats import random_rig

from stereo.errors import InputError
from stereo.rig import read_rig_yaml, write_rig_yaml
from stereo.rig_formats import read_colmap, read_easymocap, write_colmap, write_easymocap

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


@pytest.mark.parametrize("name", sorted(CASES))
@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(ops=edits)
def test_mutated_rig_loads_or_raises_input_error(originals: Path, name: str, ops) -> None:
    fmt, fname = CASES[name]
    with tempfile.TemporaryDirectory() as tmp:
        work = Path(tmp)
        for f in originals.iterdir():
            shutil.copy(f, work / f.name)
        (work / fname).write_bytes(mutate((originals / fname).read_bytes(), ops))
        reader = {"yaml": lambda: read_rig_yaml(work / "rig.yaml"), "easymocap": lambda: read_easymocap(work),
                  "colmap": lambda: read_colmap(work)}[fmt]
        try:
            reader()
        except InputError as e:
            assert "\n" not in str(e)

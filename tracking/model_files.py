"""Where the files that tracking/ ships live: mocap clips, the generic skeleton, the motion models.

Everything the product needs at run time is inside the package (``tracking/data``), never outside the
repository. The CMU clips come from mocap.cs.cmu.edu: "The data used in this project was obtained from
mocap.cs.cmu.edu. The database was created with funding from NSF EIA-0196217."
"""

from __future__ import annotations

from pathlib import Path

DATA_DIR = Path(__file__).resolve().parent / "data"
MOCAP_DIR = DATA_DIR / "mocap"
MOCAP_LABELS = MOCAP_DIR / "labels.txt"
SHIPPED_MODELS = ("walk", "run", "multi")


def generic_skeleton_path() -> Path:
    """The generic CMU skeleton (a one-frame BVH of bone lengths averaged over the shipped subjects)."""
    return DATA_DIR / "generic_skeleton.bvh"


def shipped_model_path(name: str) -> Path:
    """Path of a shipped motion model: ``walk``, ``run`` or ``multi``."""
    return DATA_DIR / f"{name}.npz"


def resolve_model(name_or_path: str) -> Path:
    """A shipped model name (walk, run, multi) → its path; anything else is taken as a path."""
    if name_or_path in SHIPPED_MODELS:
        return shipped_model_path(name_or_path)
    return Path(name_or_path)


def shipped_clips() -> list[tuple[Path, str]]:
    """The shipped CMU clips with their activity labels, as (path, activity) pairs."""
    return read_labels(MOCAP_LABELS)


def read_labels(path: Path) -> list[tuple[Path, str]]:
    """Read a label file: lines ``CLIP ACTIVITY``, '#' comments, clip paths relative to the file."""
    from stereo.errors import InputError

    out = []
    try:
        text = Path(path).read_text()
    except OSError as e:
        raise InputError(f"{path}: cannot read label file ({e.strerror})") from e
    for number, line in enumerate(text.splitlines(), start=1):
        line = line.split("#", 1)[0].strip()
        if not line:
            continue
        parts = line.split()
        if len(parts) != 2:
            raise InputError(f"{path}:{number}: expected 'CLIP ACTIVITY', found {line!r}")
        out.append(((Path(path).parent / parts[0]).resolve(), parts[1]))
    return out

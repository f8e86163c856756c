"""Small input folders cut from sample_data/walk, for tests that need a real capture but few frames."""

import shutil
from pathlib import Path

SAMPLE = Path(__file__).resolve().parents[2] / "sample_data" / "walk"


def cut_sample(root: Path, frames: int) -> Path:
    """Write the first ``frames`` frames of sample_data/walk (rig, background, cam0–cam2) into ``root``."""
    root.mkdir()
    shutil.copy(SAMPLE / "rig.yaml", root / "rig.yaml")
    shutil.copytree(SAMPLE / "background", root / "background")
    for cam in ("cam0", "cam1", "cam2"):
        (root / cam).mkdir()
        for p in sorted((SAMPLE / cam).iterdir())[:frames]:
            shutil.copy(p, root / cam / p.name)
    return root

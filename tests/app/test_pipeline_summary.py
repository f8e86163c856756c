"""`strider track`'s closing summary names the frames where the person is partly out of view (compute_clouds
lists the frames where stereo found the person at the edge of camera 0's image) and says when the background
was estimated from the frames (no background/ folder)."""

from __future__ import annotations

import shutil
from pathlib import Path
from types import SimpleNamespace

from sample_input import cut_sample

from app.pipeline import compute_clouds, run_summary


def test_summary_names_frames_partly_out_of_view() -> None:
    track = SimpleNamespace(n_frames=10, flags=((),) * 4 + (("lost",),) + ((),) * 5)
    text = run_summary(track, 2.0, Path("out"), stereo={"frames_at_image_border": [0, 1, 2, 9]})
    assert "1 frames lost (person not found): 4" in text
    assert "4 frames with the person partly out of view" in text and "0–2, 9" in text
    assert "out of view" not in run_summary(track, 2.0, Path("out"))


def test_compute_clouds_lists_border_frames_and_the_background(tmp_path: Path) -> None:
    folder = cut_sample(tmp_path / "walk3", 3)  # the sample walk is in view throughout
    clouds, _, summary = compute_clouds(folder, quiet=True)
    assert len(clouds) == 3 and summary["frames_at_image_border"] == []
    assert summary["background_median_frames"] == 0
    shutil.rmtree(folder / "background")
    _, _, summary = compute_clouds(folder, quiet=True)
    assert summary["background_median_frames"] == 3
    track = SimpleNamespace(n_frames=3, flags=((),) * 3)
    assert "median of 3 frames" in run_summary(track, 1.0, Path("out"), stereo=summary)
    assert "background" not in run_summary(track, 1.0, Path("out"), stereo={"background_median_frames": 0})

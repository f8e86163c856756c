"""Accuracy of the stereo stage on sample_data/walk against the true skin (issue 5's acceptance figures)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from app.stereo_eval import evaluate_folder, format_report

WALK = Path(__file__).resolve().parents[2] / "sample_data" / "walk"


@pytest.mark.skipif(not (WALK / "truth" / "body.json").is_file(), reason="sample_data/walk not present")
def test_walk_cloud_is_on_the_skin() -> None:
    """Every 4th frame (4.2 → 2.9 m): median distance to the skin ≤ 40 mm, ≥ 80 % of points within 5 cm,
    and ≥ 80 % of the skin camera 0 sees has a cloud point within 3 cm."""
    acc = evaluate_folder(WALK, frames=range(0, 28, 4))
    report = format_report(acc)
    assert len(acc.frames) == 7 and acc.n_points > 7 * 1000, report
    assert acc.median_mm <= 40.0, report
    assert acc.within_5cm >= 0.80, report
    assert acc.coverage_3cm >= 0.80, report
    # every frame on its own, too
    assert all(f.median_mm <= 40.0 and f.within_5cm >= 0.8 for f in acc.frames), report
    # error grows with distance (σ_Z ∝ Z²): the nearest frames are the most accurate
    near = min(acc.frames, key=lambda f: f.pelvis_depth_m)
    far = max(acc.frames, key=lambda f: f.pelvis_depth_m)
    assert near.median_mm < far.median_mm and np.isfinite(near.p90_mm)

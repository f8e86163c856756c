"""`strider track`'s closing summary names the frames where the person is partly out of view (compute_clouds
lists the frames where stereo found the person at the edge of camera 0's image) and says when the background
was estimated from the frames (no background/ folder)."""

from __future__ import annotations

import shutil
from pathlib import Path
from types import SimpleNamespace

from sample_input import cut_sample

from app.pipeline import (
    PARTIAL_VIEW_WEIGHT,
    compute_clouds,
    flag_partial_views,
    json_summary,
    run_summary,
    weigh_partial_views,
    with_stereo_findings,
)


def test_summary_names_frames_partly_out_of_view() -> None:
    track = SimpleNamespace(n_frames=10, flags=((),) * 4 + (("lost",),) + ((),) * 5)
    text = run_summary(track, 2.0, Path("out"), stereo={"frames_at_image_border": [0, 1, 2, 9]})
    assert "1 frames lost (person not found): 4" in text
    assert "4 frames with the person partly out of view" in text and "0–2, 9" in text
    assert "out of view" not in run_summary(track, 2.0, Path("out"))


def test_frames_partly_out_of_view_are_flagged_in_the_track() -> None:
    from dataclasses import dataclass

    @dataclass(frozen=True)
    class FakeTrack:
        flags: tuple

    track = FakeTrack(flags=((),) * 3 + (("lost",),) + ((),) * 2)
    flagged = flag_partial_views(track, [0, 3])
    assert flagged.flags == (("partly_out_of_view",), (), (), ("lost", "partly_out_of_view"), (), ())
    assert flag_partial_views(track, []) is track


def test_frames_partly_out_of_view_weigh_less_in_the_fit() -> None:
    from tracking.tracker import TrackerOptions

    options = weigh_partial_views(TrackerOptions(), 5, [0, 4])
    assert options.frame_weights == (PARTIAL_VIEW_WEIGHT, 1.0, 1.0, 1.0, PARTIAL_VIEW_WEIGHT)
    assert weigh_partial_views(TrackerOptions(), 5, []).frame_weights is None
    given = TrackerOptions(frame_weights=(1.0,) * 5)
    assert weigh_partial_views(given, 5, [0]) is given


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


def test_summary_warns_of_a_low_disparity(tmp_path: Path) -> None:
    track = SimpleNamespace(n_frames=3, flags=((),) * 3)
    assert "disparity is only 8.5 px" in run_summary(track, 1.0, Path("out"), stereo={"person_disparity_px": 8.5})
    for fine in (15.0, None):
        assert "disparity" not in run_summary(track, 1.0, Path("out"), stereo={"person_disparity_px": fine})
    # the sample walk: f = 554 px, 10 cm baseline, 2.9–4.2 m → about 15 px, and a range noise of
    # 0.1 px · Z² / (f·B) ≈ 1.5–3.2 cm
    _, _, summary = compute_clouds(cut_sample(tmp_path / "walk3", 3), quiet=True)
    assert 12 < summary["person_disparity_px"] < 20
    assert 0.015 < summary["person_range_noise_m"] < 0.035


def test_the_tracker_is_told_the_range_noise_and_the_partial_views() -> None:
    from tracking.tracker import TrackerOptions

    summary = {"frames_at_image_border": [0], "person_range_noise_m": 0.05}
    options = with_stereo_findings(TrackerOptions(), 3, summary)
    assert options.range_noise_m == 0.05 and options.frame_weights == (PARTIAL_VIEW_WEIGHT, 1.0, 1.0)
    # a noise the caller set stays; a summary without one (nobody found) changes nothing
    assert with_stereo_findings(TrackerOptions(range_noise_m=0.01), 3, summary).range_noise_m == 0.01
    assert with_stereo_findings(TrackerOptions(), 3, {"person_range_noise_m": None}).range_noise_m is None


def test_nobody_in_any_frame_is_one_clear_error(tmp_path: Path, capfd) -> None:
    # every frame the empty scene (wrong folder, person never in view): was a ValueError traceback from the
    # tracker; now exit 2, one line naming the folder, no output left
    import cv2

    from app.cli import main

    folder = cut_sample(tmp_path / "empty", 3)
    for cam in ("cam0", "cam1", "cam2"):
        empty = cv2.imread(str(folder / "background" / f"{cam}.png"))
        for p in sorted((folder / cam).iterdir()):
            cv2.imwrite(str(p), empty)
    code = main(["track", str(folder), "-o", str(tmp_path / "out"), "--no-video", "--quiet"])
    _, err = capfd.readouterr()
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert code == 2 and len(lines) == 1, err
    assert lines[0].startswith("strider: error: ") and "no person found in any of the 3 frames" in lines[0]
    assert str(folder) in lines[0]
    assert [p.name for p in tmp_path.iterdir()] == ["empty"]  # neither OUT nor a hidden partial


def test_outline_rays_graze_the_person_and_reach_the_tracker(tmp_path: Path) -> None:
    import json

    import numpy as np
    from scipy.spatial import cKDTree

    from stereo.rig import read_rig_yaml
    from tracking.tracker import TrackerOptions

    folder = cut_sample(tmp_path / "walk3", 3)
    clouds, rig, summary = compute_clouds(folder, quiet=True)
    centre = read_rig_yaml(folder / "rig.yaml").cameras[0].center_world
    assert len(summary["outline_rays"]) == 3
    for cloud, rays in zip(clouds, summary["outline_rays"], strict=True):
        assert 150 < len(rays) <= 800
        np.testing.assert_allclose(np.linalg.norm(rays, axis=1), 1.0, atol=1e-9)
        # each ray passes the person's cloud: the nearest point to its closest approach lies within a few cm
        along = (cloud - centre) @ rays.T                                          # (N, K)
        tree = cKDTree(cloud)
        reach = np.median(along, axis=0)
        gap, _ = tree.query(centre + reach[:, None] * rays)
        assert np.median(gap) < 0.05, np.median(gap)
    text = json.dumps(json_summary(summary))  # track.json keeps their counts only
    assert "outline_rays_per_frame" in text and '"outline_rays"' not in text
    told = with_stereo_findings(TrackerOptions(viewpoint=tuple(centre)), 3, summary)
    assert [len(r) for r in told.outline_rays] == [len(r) for r in summary["outline_rays"]]
    assert with_stereo_findings(TrackerOptions(), 3, summary).outline_rays is None   # no viewpoint, no rays

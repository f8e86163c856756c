"""Five frames where the person is gone (sample_data/walk with frames 12–16 replaced by the empty background in
every camera): `strider track` flags exactly those frames "lost" in track.json, summarises them at the end of
the run, bridges them with the priors, and tracks the frames after the gap as well as the frames before.

Tolerance: lower-body MPJPE (hips, knees, ankles; ``strider eval``'s metric) of frames 17–27 at most
max(1.25 × that of frames 0–11, frames 0–11 + 10 mm), and below 45 mm; no swapped legs after the gap.
Measured when written: 30.6 mm before, 28.2 mm after (26.8 mm on the same frames without the gap), 63.5 mm on
the bridged frames themselves.

A longer stretch, on clouds: the walker of ``benchmarks/long_sequence.py`` vanishes for 10 frames and comes back a
quarter of a gait cycle ahead and 0.3 m further on (they sped up unseen). The tracker must pick the walk up again
rather than drag the bridged pose along: frames after the gap within 10 mm of the frames before.
"""

from __future__ import annotations

import importlib.util
import json
import shutil
from pathlib import Path

import cv2
import numpy as np
import pytest

from app.cli import main
from app.export import read_joints_csv
from tracking.metrics import evaluate

ROOT = Path(__file__).resolve().parents[2]
SAMPLE = ROOT / "sample_data" / "walk"
GAP = range(12, 17)


@pytest.fixture(scope="module")
def tracked(tmp_path_factory):
    root = tmp_path_factory.mktemp("lost")
    data = root / "walk_gap"
    shutil.copytree(SAMPLE, data)
    for cam in ("cam0", "cam1", "cam2"):
        background = cv2.imread(str(data / "background" / f"{cam}.png"))
        ok, jpeg = cv2.imencode(".jpg", background, [cv2.IMWRITE_JPEG_QUALITY, 92])
        assert ok
        for t in GAP:
            (data / cam / f"{t:06d}.jpg").write_bytes(jpeg.tobytes())
    out = root / "out"
    return data, out


def test_lost_frames_flagged_summarised_and_recovered(tracked, capsys):
    data, out = tracked
    assert main(["track", str(data), "-o", str(out), "--no-video"]) == 0
    stdout = capsys.readouterr().out
    assert "5 frames lost (person not found): 12–16" in stdout, stdout

    doc = json.loads((out / "track.json").read_text())
    lost = [f["frame"] for f in doc["frames"] if "lost" in f["flags"]]
    assert lost == list(GAP)
    assert doc["frames_flagged"] == list(GAP)  # nothing else is flagged
    assert all(doc["frames"][t]["points_used"] == 0 for t in GAP)

    names, _, pred = read_joints_csv(out / "joints.csv")
    truth_names, _, truth = read_joints_csv(data / "truth" / "joints.csv")
    assert np.all(np.isfinite(pred))  # the gap is bridged, not left empty
    before = evaluate(pred, names, truth, truth_names, frames=np.arange(0, GAP.start))
    after = evaluate(pred, names, truth, truth_names, frames=np.arange(GAP.stop, len(pred)))
    bridged = evaluate(pred, names, truth, truth_names, frames=np.arange(GAP.start, GAP.stop))
    report = f"before {before.summary_line()} | after {after.summary_line()} | gap {bridged.summary_line()}"
    print(report)
    assert after.mpjpe_lower <= max(1.25 * before.mpjpe_lower, before.mpjpe_lower + 0.010), report
    assert after.mpjpe_lower < 0.045, report
    assert after.swaps == 0, report
    assert bridged.mpjpe_lower < 0.12, report  # the priors carry the legs through: no collapse


def test_walk_is_picked_up_after_a_long_lost_stretch():
    spec = importlib.util.spec_from_file_location("long_sequence", ROOT / "benchmarks" / "long_sequence.py")
    bench = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(bench)
    from tracking.motion_model import load_motion_model
    from tracking.tracker import TrackerOptions, track_sequence

    frames, gap, jump, ahead_m = 70, range(30, 40), 4, 0.3  # jump: poses of 16 per cycle
    walk = bench.WalkingClouds(points=500)
    clouds, truth = [], []
    for t in range(frames):
        k = (t + (jump if t >= gap.stop else 0)) % bench.PERIOD
        shift = walk.shift(t) + ([ahead_m, 0.0, 0.0] if t >= gap.stop else 0.0)
        noise = walk.rng.normal(scale=0.01, size=walk.local[k].shape)
        clouds.append(np.zeros((0, 3)) if t in gap else walk.local[k] + shift + noise)
        truth.append(walk._joints[k] + shift)
    track = track_sequence(clouds, bench.FPS, load_motion_model("multi"),
                           TrackerOptions(max_points=500, max_iterations=8))
    assert [t for t, f in enumerate(track.flags) if f] == list(gap)
    assert all(track.flags[t] == ("lost",) for t in gap)
    names = track.skeleton.names
    before = evaluate(track.joint_positions, names, np.array(truth), walk.skeleton.names, frames=np.arange(gap.start))
    after = evaluate(track.joint_positions, names, np.array(truth), walk.skeleton.names,
                     frames=np.arange(gap.stop, frames))
    report = f"before {before.summary_line()} | after {after.summary_line()}"
    print(report)
    assert after.mpjpe_lower <= before.mpjpe_lower + 0.010 and after.mpjpe_lower < 0.030, report
    assert after.swaps == 0, report

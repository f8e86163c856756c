"""benchmarks/compare.py's call counting (§4.4's cost comparison, README "Particle-filter baselines"): the
deterministic tracker runs through every wrapped ``BodyModel`` entry point with the arguments it passes today
(the wrappers had fallen behind the ``sight`` arguments and crashed the benchmark unseen), every kind of call
is counted, and the wrapped methods are restored afterwards."""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

import numpy as np

from tracking.body import BodyModel
from tracking.motion_model import load_motion_model
from tracking.tracker import TrackerOptions, track_sequence

ROOT = Path(__file__).resolve().parents[2]


def _module(name: str):
    spec = importlib.util.spec_from_file_location(f"strider_bench_{name}", ROOT / "benchmarks" / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module  # its dataclasses look their module up there
    spec.loader.exec_module(module)
    return module


def test_call_log_counts_every_kind_and_restores_the_body_model():
    compare, bench = _module("compare"), _module("long_sequence")
    walk = bench.WalkingClouds(points=400)
    clouds = [walk.local[t % bench.PERIOD] + walk.shift(t) for t in range(6)]
    before = {name: getattr(BodyModel, name) for name in dir(BodyModel) if not name.startswith("__")}
    # as compare.py runs it: one process, the residual along the line of sight from a viewpoint
    options = TrackerOptions(max_points=400, max_iterations=3, workers=0, viewpoint=(0.0, -3.5, 1.2))
    with compare.CallLog() as log:
        track = track_sequence(clouds, bench.FPS, load_motion_model("multi"), options)
        wrapped = {name for name, fn in before.items() if getattr(BodyModel, name) is not fn}
    assert track.joint_positions.shape[0] == 6
    counts = log.counts()
    assert np.all(counts > 0), dict(zip(compare.KINDS, counts, strict=True))
    assert {"normal_statistics_frames", "residuals_frames", "sight_offsets_frames",
            "residuals_and_jacobian_frames", "attached_costs"} <= wrapped
    assert all(getattr(BodyModel, name) is fn for name, fn in before.items())

"""Memory stays flat with sequence length, on both sides of `strider track` (issue 9).

Small in-suite versions of ``benchmarks/long_sequence.py`` (which runs 100 against 1 000 frames with the default
options and reports the figures): the tracker on 20 against 80 frames of a synthetic walk (cheaper options), the
stereo on 28 against 112 looped frames, each run in a fresh process. tracemalloc is on from before the input is
made, so the clouds held for the whole sequence count. The long run's peak must stay within 1.5× of the short
one's, and what grows per frame must be no more than the clouds themselves (everything else is released).
"""

from __future__ import annotations

import importlib.util
from pathlib import Path

import pytest

from tracking.tracker import TrackerOptions

ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module")
def bench():
    spec = importlib.util.spec_from_file_location("long_sequence", ROOT / "benchmarks" / "long_sequence.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


# cheap but sound: 500 points, 8 iterations, one style, no proportion fit or final refinement, and the first frame's
# phase given (the walk starts at μ = 0), which spares the initial phase search — a fixed cost
# — and in one process: with a worker (tracking.parallel) this process holds only its half of each block of frames,
# untraced work happens elsewhere, and the short run's smaller blocks would make the difference no measure of growth
CHEAP = {"max_points": 500, "max_iterations": 8, "style": "steady", "fit_proportions": False, "refine_stiffness": 0.0,
         "init_phase": 0.0, "workers": 0}
SHORT, LONG = 20, 80


def test_tracker_memory_is_flat_and_a_long_walk_runs_to_the_end(bench):
    short = bench.child("tracker", SHORT, CHEAP)
    long = bench.child("tracker", LONG, CHEAP)
    growth = (long["traced_peak_mb"] - short["traced_peak_mb"]) * 1e6 / (LONG - SHORT)
    report = (f"tracker traced peak {short['traced_peak_mb']:.1f} MB ({SHORT} frames) → {long['traced_peak_mb']:.1f} "
              f"MB ({LONG} frames), {growth / 1e3:.1f} kB per frame; MPJPE-lower first/last "
              f"{long['mpjpe_lower_first_mm']:.1f}/{long['mpjpe_lower_last_mm']:.1f} mm")
    print(report)
    assert long["frames"] == LONG and long["flagged"] == 0, report
    assert long["traced_peak_mb"] <= 1.5 * short["traced_peak_mb"], report
    # what grows is the clouds, held once in float64 (app.pipeline.tracker_input: 12 kB a frame here), and
    # ~10–15 kB of whole-sequence arrays per frame (Θ(μ, α) of every frame and its derivatives); nothing else
    assert growth <= 1.5 * CHEAP["max_points"] * 3 * 8 + 20e3, report
    # no drift: the end of the walk is tracked like its start
    assert long["mpjpe_lower_last_mm"] <= long["mpjpe_lower_first_mm"] + 20.0, report
    assert long["swaps_last"] == 0, report


def test_stereo_memory_is_flat(bench):
    # 28 frames: one pass over sample_data/walk, whose last frames (the person nearest) cost the most
    short = bench.child("stereo", 28)
    long = bench.child("stereo", 112)
    growth = (long["traced_peak_mb"] - short["traced_peak_mb"]) * 1e6 / (112 - 28)
    report = (f"stereo traced peak {short['traced_peak_mb']:.1f} MB (28 frames) → {long['traced_peak_mb']:.1f} MB "
              f"(112 frames), {growth / 1e3:.1f} kB per frame; clouds kept {long['kept_mb']:.2f} MB")
    print(report)
    assert long["frames"] == 112
    points = TrackerOptions.max_points
    assert long["kept_mb"] <= 112 * points * 3 * 4 / 1e6 + 1e-9  # cut to the tracker's points as produced
    assert long["traced_peak_mb"] <= 1.5 * short["traced_peak_mb"], report
    # a leak of per-frame data grows by ≥ 0.9 MB a frame (one 640×480 image); the traced peak itself
    # moves by a few MB between runs on a busy machine (≈ 35 kB a frame over 84 frames seen), so the
    # bound sits well above that noise and far below an image; the clouds kept are bounded just above
    assert growth <= 100e3, report

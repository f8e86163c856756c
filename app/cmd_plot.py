"""`strider plot OUT [--truth DIR/truth] [-o DIR]`: hip/knee flexion (paper Fig. 7) and the model's
parameters over time, as PNGs (default OUT/plots/)."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from stereo.errors import InputError


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "plot", help="plot hip/knee flexion (against the truth) and phase, coefficients, activity over time",
        description="Reads OUT/joints.csv and OUT/track.json and writes flexion.png (2×2: right/left leg × hip/"
        "knee, degrees against time, as in Fig. 7 of Urtasun & Fua) and parameters.png (phase μ, coefficients "
        "α, activity).",
    )
    p.add_argument("output_dir", type=Path, metavar="OUT", help="output folder of `strider track`")
    p.add_argument("--truth", type=Path, metavar="DIR/truth",
                   help="ground truth: a folder holding joints.csv, or the joints.csv itself")
    p.add_argument("-o", "--plots", type=Path, metavar="DIR", help="where to write the PNGs (default OUT/plots)")
    p.set_defaults(func=run)


def read_track_parameters(path: Path) -> tuple[np.ndarray, np.ndarray, np.ndarray, tuple[str, ...], np.ndarray]:
    """From track.json: times (T,) s, phases (T,), coefficients (T, m), activity (T,), flagged (T,) bool.

    Missing values (lost frames) become NaN. InputError naming the file when it is unreadable or malformed.
    """
    try:
        doc = json.loads(path.read_text(encoding="utf-8"))
        frames = doc["frames"]
        times = np.array([f["time_s"] for f in frames], dtype=float)
        phases = np.array([np.nan if f["phase"] is None else f["phase"] for f in frames], dtype=float)
        m = max((len(f["coefficients"]) for f in frames), default=0)
        coefficients = np.full((len(frames), m), np.nan)
        for t, f in enumerate(frames):
            values = [np.nan if v is None else v for v in f["coefficients"]]
            coefficients[t, :len(values)] = values
        activity = tuple(str(f["activity"]) for f in frames)
        flagged = np.array([bool(f.get("flags")) for f in frames])
    except OSError as e:
        raise InputError(f"{path}: cannot read ({e.strerror})") from e
    except (UnicodeDecodeError, json.JSONDecodeError) as e:
        raise InputError(f"{path}: not a JSON file ({e})") from e
    except (KeyError, TypeError, ValueError) as e:
        raise InputError(f"{path}: not a strider track file (bad or missing field {e})") from e
    return times, phases, coefficients, activity, flagged


def run(args: argparse.Namespace) -> int:
    from app.export import read_joints_csv
    from app.plots import plot_flexion, plot_parameters

    out = args.output_dir
    if not out.is_dir():
        raise InputError(f"{out}: no such output folder")
    names, times, positions = read_joints_csv(out / "joints.csv")
    truth = None
    if args.truth is not None:
        truth_file = args.truth / "joints.csv" if args.truth.is_dir() else args.truth
        truth_names, truth_times, truth_positions = read_joints_csv(truth_file)
        truth = (truth_times, truth_positions, truth_names)
    plots = args.plots if args.plots is not None else out / "plots"
    plots.mkdir(parents=True, exist_ok=True)
    try:
        written = [plot_flexion(plots / "flexion.png", times, positions, names, truth=truth,
                                title=f"Hip and knee flexion — {out.name}")]
    except KeyError as e:
        raise InputError(f"{out / 'joints.csv'} or the truth: missing joint {e} (CMU names expected)") from e
    if (out / "track.json").is_file():
        t, phases, coefficients, activity, flagged = read_track_parameters(out / "track.json")
        written.append(plot_parameters(plots / "parameters.png", t, phases, coefficients, activity,
                                       flagged=flagged, title=f"Motion-model parameters — {out.name}"))
    for path in written:
        print(path)
    return 0

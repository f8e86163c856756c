"""Plots of a track (matplotlib, Agg, no display): hip and knee flexion against the truth, and the motion
model's parameters over time.

- :func:`plot_flexion` — the paper's Fig. 7: a 2×2 grid, left column the right leg and right column the
  left leg, top row hip and bottom row knee flexion-extension (sagittal rotation), degrees against seconds;
  the track solid, the truth (when given) a thinner smooth line, with the RMS difference in each title.
  Angles are measured from the 3-D joints by :mod:`tracking.metrics` (so track and truth are comparable
  whatever the skeletons' Euler conventions).
- :func:`plot_parameters` — phase μ_t, coefficients α_t and activity over time, flagged frames shaded.

Figures are built on :class:`matplotlib.figure.Figure` directly (no pyplot state) and written atomically.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
from matplotlib.figure import Figure

from app.atomic import atomic_path
from tracking.metrics import hip_flexion, knee_flexion

SIDES = ("Right", "Left")          # Fig. 7's columns
JOINTS = ("hip", "knee")           # Fig. 7's rows
TRACK_STYLE = {"color": "#c0392b", "lw": 1.8, "label": "tracked"}
TRUTH_STYLE = {"color": "#2c3e50", "lw": 1.0, "ls": "--", "label": "truth"}


def flexion_degrees(positions: np.ndarray, names: tuple[str, ...]) -> dict[tuple[str, str], np.ndarray]:
    """Hip and knee flexion (T,) in degrees for both sides from joints (T, J, 3) world m with CMU ``names``.

    Keys ``(side, joint)``: side "Right" / "Left", joint "hip" / "knee". Frames with missing joints → NaN.
    """
    return {(side, "hip"): np.rad2deg(hip_flexion(positions, names, side)) for side in SIDES} | {
        (side, "knee"): np.rad2deg(knee_flexion(positions, names, side)) for side in SIDES}


def save_figure(fig: Figure, path: str | os.PathLike[str], dpi: int = 110) -> Path:
    """Write ``fig`` as a PNG at ``path`` (atomically) and return the path."""
    path = Path(path)
    with atomic_path(path) as tmp:
        fig.savefig(tmp, format="png", dpi=dpi)
    return path


def plot_flexion(path: str | os.PathLike[str], times_s: np.ndarray, positions: np.ndarray,
                 names: tuple[str, ...], *, truth: tuple[np.ndarray, np.ndarray, tuple[str, ...]] | None = None,
                 title: str = "Hip and knee flexion") -> Path:
    """Fig. 7-style plot of a track's hip and knee flexion (and the truth's) into a PNG at ``path``.

    times_s (T,) s; positions (T, J, 3) world m; names (J,). truth: (times (T',) s, positions (T', J', 3),
    names (J',)) — resampled linearly onto the track's times for the RMS differences.
    """
    times_s = np.asarray(times_s, dtype=float)
    track = flexion_degrees(np.asarray(positions, dtype=float), names)
    truth_curves = None
    if truth is not None:
        truth_t = np.asarray(truth[0], dtype=float)
        truth_curves = flexion_degrees(np.asarray(truth[1], dtype=float), truth[2])
    fig = Figure(figsize=(9.0, 6.0), layout="constrained")
    axes = fig.subplots(2, 2, sharex=True)
    for col, side in enumerate(SIDES):
        for row, joint in enumerate(JOINTS):
            ax = axes[row, col]
            label = f"{side.lower()} {joint}"
            ax.plot(times_s, track[side, joint], **TRACK_STYLE)
            if truth_curves is not None:
                ax.plot(truth_t, truth_curves[side, joint], **TRUTH_STYLE)
                good = np.isfinite(truth_curves[side, joint])
                if good.sum() >= 2:
                    inside = (times_s >= truth_t[good][0]) & (times_s <= truth_t[good][-1])
                    ref = np.interp(times_s, truth_t[good], truth_curves[side, joint][good])
                    diff = (track[side, joint] - ref)[inside]
                    diff = diff[np.isfinite(diff)]
                    if len(diff):
                        label += f"  (RMS {np.sqrt(np.mean(diff ** 2)):.1f}°)"
            ax.set_title(label, fontsize=10)
            ax.grid(alpha=0.3)
            if col == 0:
                ax.set_ylabel("flexion (degrees)")
            if row == 1:
                ax.set_xlabel("time (s)")
    axes[0, 0].legend(loc="best", fontsize=8)
    fig.suptitle(title)
    return save_figure(fig, path)


def _shade_flagged(ax, times_s: np.ndarray, flagged: np.ndarray) -> None:
    dt = float(np.median(np.diff(times_s))) if len(times_s) > 1 else 1.0
    for t in np.flatnonzero(flagged):
        ax.axvspan(times_s[t] - dt / 2, times_s[t] + dt / 2, color="#e74c3c", alpha=0.15, lw=0)


def plot_parameters(path: str | os.PathLike[str], times_s: np.ndarray, phases: np.ndarray,
                    coefficients: np.ndarray, activity: tuple[str, ...] | list[str], *,
                    flagged: np.ndarray | None = None, title: str = "Motion-model parameters") -> Path:
    """Phase μ_t (cycles, unwrapped), coefficients α_t (T, m) and activity (T,) over time, into a PNG.

    flagged: (T,) bool, frames the tracker flagged (shaded red in every panel).
    """
    times_s = np.asarray(times_s, dtype=float)
    phases = np.asarray(phases, dtype=float)
    coefficients = np.asarray(coefficients, dtype=float).reshape(len(times_s), -1)
    fig = Figure(figsize=(9.0, 7.0), layout="constrained")
    ax_phase, ax_coef, ax_act = fig.subplots(3, 1, sharex=True, height_ratios=(2, 2, 1))
    ax_phase.plot(times_s, phases, color="#2c3e50", lw=1.6, label="μ (unwrapped)")
    ax_phase.plot(times_s, np.mod(phases, 1.0), ".", color="#7f8c8d", ms=3, label="μ mod 1")
    ax_phase.set_ylabel("phase μ (cycles)")
    if flagged is not None and np.any(flagged):
        ax_phase.fill_between([], [], color="#e74c3c", alpha=0.15, label="flagged frames")
    ax_phase.legend(loc="upper left", fontsize=8)
    for k in range(coefficients.shape[1]):
        ax_coef.plot(times_s, coefficients[:, k], lw=1.2, label=f"α{k + 1}" if k < 8 else None)
    ax_coef.set_ylabel("coefficients α")
    if coefficients.shape[1]:
        ax_coef.legend(loc="upper left", fontsize=8, ncols=min(coefficients.shape[1], 8))
    kinds = sorted(set(activity))
    level = np.array([kinds.index(a) for a in activity])
    ax_act.step(times_s, level, where="mid", color="#8e44ad", lw=1.6)
    ax_act.set_yticks(range(len(kinds)), kinds)
    ax_act.set_ylim(-0.5, len(kinds) - 0.5)
    ax_act.set_ylabel("activity")
    ax_act.set_xlabel("time (s)")
    for ax in (ax_phase, ax_coef, ax_act):
        ax.grid(alpha=0.3)
        if flagged is not None:
            _shade_flagged(ax, times_s, np.asarray(flagged, dtype=bool))
    fig.suptitle(title)
    return save_figure(fig, path)

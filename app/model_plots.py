"""Figures of a motion model (matplotlib, Agg): the paper's Fig. 1b, Fig. 1c and Fig. 4.

- :func:`plot_coefficients` (Fig. 1b): the first two coefficients α1, α2 of every training cycle, colour
  by activity, marker by subject.
- :func:`plot_sigma` (Fig. 1c): σ (Eq. 5), the fraction of the database reached, against the number of
  eigenvectors kept.
- :func:`plot_knee` (Fig. 4): the first five eigenvectors Θ_i(μ) of left-knee flexion (DOF
  ``LeftLeg.X``) and their phase derivatives ∂Θ_i/∂μ, as evaluated between samples by the model.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from tracking.motion_model import MotionModel

_MARKERS = "osD^v<>pPX*h"
_COLOURS = {"walk": "tab:blue", "run": "tab:red"}


def _pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _save(fig, path: Path) -> Path:
    tmp = path.with_name(f".{path.stem}.partial{path.suffix}")
    fig.savefig(tmp, dpi=110)
    tmp.replace(path)
    return path


def plot_coefficients(model: MotionModel, path: Path, title: str = "") -> Path:
    """Fig. 1b: α1 against α2 for every training cycle (α2 = 0 for a one-component model)."""
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(6.4, 4.8))
    a = model.cycle_coefficients
    a2 = a[:, 1] if model.n_components > 1 else np.zeros(len(a))
    subjects = sorted(set(model.cycle_subject))
    subj = np.array(model.cycle_subject)
    act = np.array(model.cycle_activity)
    others = iter(plt.cm.tab10.colors[2:])
    for activity in model.activities:
        colour = _COLOURS.get(activity) or next(others)
        for k, s in enumerate(subjects):
            sel = (subj == s) & (act == activity)
            if sel.any():
                ax.scatter(a[sel, 0], a2[sel], marker=_MARKERS[k % len(_MARKERS)], color=colour, alpha=0.75,
                           label=f"{activity}, subject {s}", edgecolors="k", linewidths=0.4)
    ax.set_xlabel("α1 (rad)")
    ax.set_ylabel("α2 (rad)")
    ax.set_title(title or f"First two coefficients of {model.n_cycles} training cycles (Fig. 1b)")
    ax.legend(fontsize=7, ncol=2)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    out = _save(fig, path)
    plt.close(fig)
    return out


def plot_sigma(model: MotionModel, path: Path, title: str = "") -> Path:
    """Fig. 1c: σ(m) for m = 1…M, the σ line and the m kept."""
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(6.4, 4.0))
    explained = model.explained()
    m = np.arange(1, len(explained) + 1)
    ax.plot(m, explained, "-o", ms=3, color="tab:blue")
    ax.axhline(model.sigma, color="tab:gray", ls="--", lw=1, label=f"σ = {model.sigma:g}")
    ax.axvline(model.n_components, color="tab:red", ls=":", lw=1, label=f"m = {model.n_components}")
    ax.set_xlabel("number of eigenvectors m")
    ax.set_ylabel("σ (fraction of the database)")
    ax.set_ylim(0, 1.02)
    ax.set_xlim(0, min(len(explained), 40) + 0.5)
    ax.set_title(title or f"σ against components, {model.n_cycles} cycles (Fig. 1c)")
    ax.legend(loc="lower right")
    ax.grid(alpha=0.3)
    fig.tight_layout()
    out = _save(fig, path)
    plt.close(fig)
    return out


def plot_knee(model: MotionModel, path: Path, dof: str = "LeftLeg.X", count: int = 5, title: str = "") -> Path:
    """Fig. 4: the first ``count`` eigenvectors of one DOF (left knee flexion) and their ∂/∂μ."""
    plt = _pyplot()
    d = model.dof_names.index(dof)
    count = min(count, model.n_components)
    mu = np.linspace(0.0, 1.0, 401)
    samples = np.arange(model.samples) / model.samples
    fig, (left, right) = plt.subplots(1, 2, figsize=(10, 4))
    eye = np.eye(model.n_components)
    for i in range(count):
        # Θ_i(μ) alone: Θ(μ, e_i) − Θ0(μ), and likewise for the derivative
        values = model.theta(mu, eye[i])[:, d] - model.theta(mu, 0 * eye[i])[:, d]
        slopes = model.dtheta_dphase(mu, eye[i])[:, d] - model.dtheta_dphase(mu, 0 * eye[i])[:, d]
        line, = left.plot(mu, values, label=f"Θ{i + 1}")
        left.plot(samples, model.components[i, :, d], ".", ms=3, color=line.get_color())
        right.plot(mu, slopes, color=line.get_color(), label=f"∂Θ{i + 1}/∂μ")
        right.plot(samples, model.components_dphase[i, :, d], ".", ms=3, color=line.get_color())
    left.set_title(f"First {count} eigenvectors, {dof} (left knee flexion)")
    right.set_title("Phase derivatives ∂Θi/∂μ")
    for ax, label in ((left, "Θi (rad per unit α)"), (right, "∂Θi/∂μ (per cycle)")):
        ax.set_xlabel("phase μ (0 = left heel strike)")
        ax.set_ylabel(label)
        ax.axhline(0, color="k", lw=0.5)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7)
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    out = _save(fig, path)
    plt.close(fig)
    return out


def plot_all(model: MotionModel, folder: Path, stem: str) -> list[Path]:
    """The three figures as ``folder/model_<stem>_fig1b.png``, ``…_fig1c.png``, ``…_fig4.png``."""
    folder = Path(folder)
    return [
        plot_coefficients(model, folder / f"model_{stem}_fig1b.png"),
        plot_sigma(model, folder / f"model_{stem}_fig1c.png"),
        plot_knee(model, folder / f"model_{stem}_fig4.png"),
    ]

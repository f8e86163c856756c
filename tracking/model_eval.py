"""How well a motion model explains gait cycles: reconstruction error, activity, leave-one-subject-out.

Reconstruction error of a cycle x (N, ndof) is the RMS over its N·ndof angles of ``x − x̂``, where
``x̂ = Θ0 + Σ_{i≤m} α_i Θ_i`` with α = the cycle's projection (:meth:`MotionModel.project`); the
baseline is the mean motion alone, ``x̂ = Θ0``. Both are reported in degrees. Pooled figures are the
RMS over all the cycles' angles together.

Leave-one-subject-out (:func:`leave_one_subject_out`): for each subject s, models are built at σ from
the other subjects' cycles only — a walking model, a running model and the multi-activity model of both
— and every cycle of s is scored on the model of its own activity and on the multi-activity model, whose
coefficients also give the activity found (:meth:`MotionModel.classify`).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from tracking.cycles import Cycle
from tracking.motion_model import MotionModel, build_motion_model, motion_vectors


@dataclass(frozen=True)
class CycleScore:
    """One cycle scored on a model: squared-error sums (rad²) over its ``size`` angles."""

    clip: str
    label: str
    subject: str
    activity: str
    found: str
    sq_model: float
    sq_mean: float
    size: int

    @property
    def rms_deg(self) -> float:
        return float(np.rad2deg(np.sqrt(self.sq_model / self.size)))

    @property
    def rms_mean_deg(self) -> float:
        return float(np.rad2deg(np.sqrt(self.sq_mean / self.size)))


def score_cycles(model: MotionModel, cycles: Sequence[Cycle]) -> list[CycleScore]:
    """Project each cycle on ``model``; its reconstruction error, its mean-only error and its activity.

    The cycles must have ``model.samples`` samples.
    """
    if not cycles:
        return []
    x = motion_vectors(cycles, model.dof_joints, model.dof_axes)
    alpha = model.project(x)  # (n, m)
    rec = model.reconstruct(alpha)
    found = model.classify(alpha)
    sq_model = np.sum((x - rec) ** 2, axis=(1, 2))
    sq_mean = np.sum((x - model.mean) ** 2, axis=(1, 2))
    return [CycleScore(c.clip, c.label, c.subject, c.activity, str(f), float(a), float(b), x[0].size)
            for c, f, a, b in zip(cycles, found, sq_model, sq_mean, strict=True)]


def pooled_rms_deg(scores: Sequence[CycleScore], *, baseline: bool = False) -> float:
    """RMS in degrees over all angles of ``scores`` (the model's, or the mean motion's with baseline)."""
    if not scores:
        return float("nan")
    sq = sum(s.sq_mean if baseline else s.sq_model for s in scores)
    return float(np.rad2deg(np.sqrt(sq / sum(s.size for s in scores))))


def accuracy(scores: Sequence[CycleScore]) -> float:
    """Fraction of cycles whose activity found is their labelled activity."""
    return float(np.mean([s.found == s.activity for s in scores])) if scores else float("nan")


@dataclass(frozen=True)
class LosoRow:
    """One held-out subject and activity (or ``subject == "pooled"``).

    m_own / m_multi: components of the activity model / multi model built without the subject.
    own / multi: the cycles scored on the activity model / on the multi model.
    """

    subject: str
    activity: str
    m_own: int
    m_multi: int
    own: tuple[CycleScore, ...]
    multi: tuple[CycleScore, ...]

    @property
    def n_cycles(self) -> int:
        return len(self.multi)

    @property
    def ratio_own(self) -> float:
        return pooled_rms_deg(self.own) / pooled_rms_deg(self.own, baseline=True)

    @property
    def ratio_multi(self) -> float:
        return pooled_rms_deg(self.multi) / pooled_rms_deg(self.multi, baseline=True)


def leave_one_subject_out(cycles: Sequence[Cycle], *, sigma: float = 0.9) -> list[LosoRow]:
    """Leave-one-subject-out rows, per subject and activity, then one pooled row per activity and one
    ``("pooled", "all")`` row (module docstring)."""
    subjects = sorted({c.subject for c in cycles})
    rows: list[LosoRow] = []
    for s in subjects:
        train = [c for c in cycles if c.subject != s]
        test = [c for c in cycles if c.subject == s]
        multi = build_motion_model(train, sigma=sigma)
        for act in sorted({c.activity for c in test}, key=lambda a: (a != "walk", a)):
            held = [c for c in test if c.activity == act]
            own_train = [c for c in train if c.activity == act]
            if len(own_train) >= 2:
                own_model = build_motion_model(own_train, sigma=sigma)
                own, m_own = tuple(score_cycles(own_model, held)), own_model.n_components
            else:
                own, m_own = (), 0
            rows.append(LosoRow(s, act, m_own, multi.n_components, own, tuple(score_cycles(multi, held))))
    pooled = []
    for act in sorted({r.activity for r in rows}, key=lambda a: (a != "walk", a)):
        sel = [r for r in rows if r.activity == act]
        pooled.append(LosoRow("pooled", act, 0, 0, tuple(x for r in sel for x in r.own),
                              tuple(x for r in sel for x in r.multi)))
    pooled.append(LosoRow("pooled", "all", 0, 0, tuple(x for r in rows for x in r.own),
                          tuple(x for r in rows for x in r.multi)))
    return rows + pooled


def loso_table(rows: Sequence[LosoRow], sigma: float) -> str:
    """The leave-one-subject-out rows as a Markdown table (degrees)."""
    head = (f"| held-out subject | activity | cycles | m own (σ={sigma:g}) | Θ0 own | model own | ratio | "
            f"m multi | Θ0 multi | model multi | ratio | activity accuracy |")
    lines = [head, "|" + "---|" * 12]
    for r in rows:
        own = (f"{pooled_rms_deg(r.own, baseline=True):.2f}° | {pooled_rms_deg(r.own):.2f}° | {r.ratio_own:.2f}"
               if r.own else "– | – | –")
        multi = (f"{pooled_rms_deg(r.multi, baseline=True):.2f}° | {pooled_rms_deg(r.multi):.2f}° | "
                 f"{r.ratio_multi:.2f}")
        m_own = str(r.m_own) if r.subject != "pooled" else ""
        m_multi = str(r.m_multi) if r.subject != "pooled" else ""
        lines.append(f"| {r.subject} | {r.activity} | {r.n_cycles} | {m_own} | {own} | {m_multi} | {multi} | "
                     f"{accuracy(r.multi):.2f} |")
    return "\n".join(lines)

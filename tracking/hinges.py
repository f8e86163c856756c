"""Hinge joints: the motion model's joints that turn about one axis, and soft rows that keep them on it.

Beyond the paper. In the CMU motion capture the model is learnt from, each knee turns about one axis fixed
in its parent bone: its local rotation R satisfies R·h = h for one unit h at every frame, as a person's
knee nearly does. The motion model's poses Θ(μ, α) keep that (0.2° RMS off the axis over its training
cycles' styles, the elbows 2.5–3.4°, the other joints 2.6° or more); the refinement's corrections
θ_t − Θ_t (``tracking.problem.SequenceRefineProblem``), three Euler angles a joint, need not, and on
stereo clouds they turned the knees 2–5° RMS off their axis, which the knee-flexion measure (the angle
between thigh and shank) reads as flexion.

:func:`model_hinges` finds the hinges from the model's own poses (every training cycle's style at
:data:`AXIS_PHASES` phases): for each joint with three DOFs, h is the unit vector that minimises
Σ |R_i h − h|² (the eigenvector of Σ (R_i − I)ᵀ(R_i − I) of the smallest eigenvalue), and the joint is a hinge
when the RMS of |R_i h − h| (radians off the axis) is below :data:`MAX_OFF_RATIO` of the range of its
turning. :func:`hinge_rows` are the refinement's linear prior rows w·c_t with c_t = R(θ_t) h − h
linearised at Θ_t: c(θ) ≈ c(Θ_t) + D_t (θ − Θ_t), D_t[:, k] = ∂R/∂θ_k h (|c| is the angle off the axis
to first order, whatever the flexion).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp

from tracking.motion_model import MotionModel
from tracking.rotations import euler_to_matrix, euler_to_matrix_derivatives
from tracking.skeleton import Skeleton

AXIS_PHASES = 16       # phases per training cycle at which the model's poses are taken (model_hinges)
# a joint is a hinge when its rotations leave the axis by less than this share of their range (RMS radians
# over the range's radians), in the shipped model: the knees 0.2 %, the elbows 2.2–2.9 %, the others 19 % or more.
# The elbows held as hinges too (0.035): nine sequences 17.90 → 18.25 mm, all joints 20.16 → 20.39 mm (seed 0)
MAX_OFF_RATIO = 0.01
MIN_RANGE_RAD = np.deg2rad(20.0)  # … and turn through at least this much (a joint that barely moves is no hinge)


@dataclass(frozen=True)
class Hinge:
    """A hinge joint: its name, the columns of θ (model DOFs) holding its Euler angles in its skeleton
    order ``order``, and its axis (3,) (unit, in the parent bone's frame)."""

    joint: str
    columns: np.ndarray
    order: str
    axis: np.ndarray

    def off_axis(self, euler: np.ndarray) -> np.ndarray:
        """R h − h (n, 3) at the joint's Euler angles (n, 3) in ``order``: its length is the angle off the axis
        (radians, to first order), zero for any turn about it."""
        return euler_to_matrix(euler, self.order) @ self.axis - self.axis


def _columns(model: MotionModel, skeleton: Skeleton, joint: str) -> np.ndarray | None:
    """The θ columns (3,) of ``joint``'s Euler angles in the skeleton's order, or None unless the model has
    all three."""
    found = {axis: i for i, (name, axis) in enumerate(zip(model.dof_joints, model.dof_axes, strict=True))
             if name == joint}
    if joint not in skeleton.names or sorted(found) != ["X", "Y", "Z"]:
        return None
    return np.array([found[axis] for axis in skeleton.orders[skeleton.index(joint)]])


def _model_poses(model: MotionModel) -> np.ndarray:
    """θ (n, ndof): every training cycle's style at AXIS_PHASES phases."""
    phases = np.tile(np.arange(AXIS_PHASES) / AXIS_PHASES, len(model.cycle_coefficients))
    return model.theta(phases, np.repeat(model.cycle_coefficients, AXIS_PHASES, axis=0))


def model_hinges(model: MotionModel, skeleton: Skeleton) -> tuple[Hinge, ...]:
    """The hinges among the model's three-DOF joints (module docstring): the knees, in the shipped model."""
    theta = _model_poses(model)
    out = []
    for joint in dict.fromkeys(model.dof_joints):
        columns = _columns(model, skeleton, joint)
        if columns is None:
            continue
        order = skeleton.orders[skeleton.index(joint)]
        lever = euler_to_matrix(theta[:, columns], order) - np.eye(3)  # R_i − I, (n, 3, 3)
        values, vectors = np.linalg.eigh(np.einsum("nki,nkj->ij", lever, lever))
        axis = vectors[:, 0]
        off = np.sqrt(max(values[0], 0.0) / len(theta))
        # the turning about the axis: the rotation angle of each R_i (trace = 1 + 2 cos φ)
        angle = np.arccos(np.clip((np.trace(lever, axis1=1, axis2=2) + 2.0) / 2.0, -1.0, 1.0))
        span = float(np.ptp(angle))
        if span >= MIN_RANGE_RAD and off < MAX_OFF_RATIO * span:
            out.append(Hinge(joint, columns, order, axis))
    return tuple(out)


def hinge_rows(hinges: tuple[Hinge, ...], theta_model: np.ndarray, weight: float
               ) -> tuple[sp.csr_matrix, np.ndarray]:
    """Linear rows P (3·H·T, T·ndof) and offsets b such that P θ − b = w·(c(Θ_t) + D_t (θ_t − Θ_t)) for every
    hinge and frame (module docstring), θ = [θ_1 … θ_T] frame after frame; theta_model Θ (T, ndof)."""
    t_count, k = theta_model.shape
    if not hinges or not t_count:
        return sp.csr_matrix((0, t_count * k)), np.zeros(0)
    data, offsets, columns = [], [], []
    for hinge in hinges:
        held = theta_model[:, hinge.columns]                                       # (T, 3)
        c = hinge.off_axis(held)                                                  # (T, 3)
        d = np.einsum("tkij,j->tik", euler_to_matrix_derivatives(held, hinge.order), hinge.axis)  # (T, 3, 3)
        data.append(weight * d)
        offsets.append(weight * (np.einsum("tik,tk->ti", d, held) - c))
        columns.append(k * np.arange(t_count)[:, None, None] + hinge.columns[None, None, :]
                       + np.zeros((1, 3, 1), dtype=int))
    data_all, cols = np.stack(data), np.stack(columns)                           # (H, T, 3, 3)
    rows = np.broadcast_to(np.arange(data_all.shape[0] * t_count * 3).reshape(-1, t_count, 3, 1), cols.shape)
    matrix = sp.csr_matrix((data_all.ravel(), (rows.ravel(), cols.ravel())),
                           shape=(data_all.shape[0] * t_count * 3, t_count * k))
    return matrix, np.concatenate(offsets).ravel()

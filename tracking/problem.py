"""Residuals and Jacobians of the tracking objectives (paper Eq. 4, 7–10), shaped for :mod:`tracking.solver`.

The problems share one body model (soft objects, Eq. 2–4) and one attachment mechanism (Eq. 3):

- :class:`GlobalPoseProblem` — one frame, x = G_t (6,), joint angles fixed at Θ0(μ_t) or any Θ (§4,
  the recursive global-pose step).
- :class:`SequenceProblem` — all frames at once (Eq. 7), x = [G_1..G_T, μ_1..μ_T, α¹..α^W]: steady style
  (W = 1, Eq. 8) or variable style (one α per window of frames, Eq. 10). Each frame's residuals touch only
  its own G_t, μ_t and its window's α, so the Jacobian is sparse (block structure). Its α and μ columns
  come from the chain rule of Eq. 9: ∂r/∂α_i = ∂r/∂θ · Θ_i(μ_t), ∂r/∂μ_t = ∂r/∂θ · ∂Θ/∂μ(μ_t, α).
- :class:`FramePoseProblem` — one frame, x = [G_t, θ] over every joint angle of the model's DOFs,
  without the motion model (the §4.1 baseline).
- :class:`SequenceRefineProblem` — all frames, x = [G_1..G_T, θ_1..θ_T]: the tracker's last step, every
  angle about the motion model's pose Θ(μ_t, α_t), its corrections smooth between neighbouring frames.

The sequence problems keep their data terms (points, attachment, merit attachments) in a
:class:`tracking.frame_terms.FrameBlocks`, block by block in the processes of a pool when given one; the
solver is handed their *reduced* residuals and normal equations (one entry per frame of the same norm as
the point residuals, JᵀJ and Jᵀr assembled here from per-frame blocks), which need no per-point array here.

Point residuals of frame t are scaled by 1/√n_t (n_t attached points), so F_t is a mean squared field
error and every frame counts alike whatever its point count; soft priors are added as extra rows:
α against the model's eigenvalues, smoothness of α between windows (Eq. 10 "with a smoothness term"),
constant gait frequency (second differences of μ) and smooth global motion (second differences of G).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np
import scipy.sparse as sp

from tracking.body import BodyModel, FramePoints
from tracking.frame_terms import FrameBlocks, MeritKeys, Outlines, SequenceSlice
from tracking.frame_terms import moment_normal as _moment_normal
from tracking.hinges import Hinge, hinge_rows
from tracking.motion_model import MotionModel
from tracking.parallel import FramePool


def model_dofs(model: MotionModel, skeleton) -> list[tuple[int, int]]:
    """The (joint index, Euler slot) pair of each of the model's DOFs in ``skeleton``."""
    out = []
    for joint, axis in zip(model.dof_joints, model.dof_axes, strict=True):
        j = skeleton.index(joint)
        out.append((j, skeleton.orders[j].index(axis)))
    return out


SIGHT_NOISE_REFERENCE_M = 0.03  # PriorWeights.sight_acceleration's reference range noise


@dataclass(frozen=True)
class PriorWeights:
    """Weights of the soft terms of :class:`SequenceProblem` (dimensionless, relative to a frame's F_t).

    coefficients: (α_i − ᾱ_i)/√λ_i (keeps the style within the learnt distribution; ᾱ = 0, the mean
    style, or the mean style of the frame's activity when the tracker knows it).
    style_smoothness: (α^{w+1} − α^w)/√λ_i between neighbouring windows (variable style).
    phase_acceleration: μ_{t+1} − 2μ_t + μ_{t−1} (cycles per frame²).
    translation_acceleration: per metre of second difference of the root position.
    rotation_acceleration: per radian of second difference of the root orientation.
    sight_acceleration: per metre of second difference of the root position along the line of sight from the
    sensor, on top of translation_acceleration, for a frame whose range noise is SIGHT_NOISE_REFERENCE_M; it
    grows as the square of the frame's noise σ_t (stereo's σ_t ∝ r_t²). Stereo measures the range of a
    person far away in patches of correlated error, so the fitted root wanders along the sight by several
    centimetres within a few frames (the sample walk → run at 6 m: second differences of the error up to
    4–5 cm) while its lateral and vertical position is sharp; the true root's are 4–6 mm RMS on walks, 14–17
    mm on runs (at 14 fps). Only where the problem knows the sight origin and the frames' range noise.
    """

    coefficients: float = 0.002
    style_smoothness: float = 0.3
    # phase 100 and rotation 0.5 rather than 30 and 2 (session 10): nine sequences × seeds 0, 1, mean lower-body
    # MPJPE 20.05 → 19.74 mm, knee 3.69 → 3.60° (the capsule run 27.3 / 31.3 → 27.1 / 28.1, but the sample run
    # 22.2 / 22.4 → 24.0 / 24.2); the robustness sweep's 41 captures 16.68 → 16.52 mm, knee 3.18 → 2.92° (the
    # capsule body 4.05 → 3.01°, the mirrored rig 4.45 → 2.44°); rotation 0.5 alone 19.98, phase 100 alone 19.99,
    # rotation 1 with phase 100 19.81, rotation 0.5 with phase 300 19.86
    phase_acceleration: float = 100.0
    translation_acceleration: float = 5.0
    rotation_acceleration: float = 0.5
    sight_acceleration: float = 20.0


class GlobalPoseProblem:
    """F_t(G_t) with the joint angles held (Eq. 4 over G only). x = G_t (6,)."""

    def __init__(self, body: BodyModel, points: np.ndarray, joint_angles: np.ndarray,
                 *, max_distance_m: float = 0.1) -> None:
        self.body = body
        self.points = np.asarray(points, dtype=float)
        self.joint_angles = joint_angles
        self.max_distance_m = max_distance_m
        self.attachment = np.full(len(self.points), -1)
        self._merits = _MeritCache()

    def reattach(self, x: np.ndarray) -> None:
        known = self._merits.attachments(x)
        self.attachment = known[0] if known is not None else self.body.attach(
            x, self.joint_angles, self.points, max_distance_m=self.max_distance_m)

    def merit(self, x: np.ndarray) -> float:
        """½ F_t/N_t, the points re-attached at x, outliers charged C² (:meth:`BodyModel.attached_cost`,
        by :meth:`BodyModel.rigidly_attached_cost`: only G moves)."""
        cost, attachment = self.body.rigidly_attached_cost(x, self.joint_angles, self.points, self.max_distance_m)
        self._merits.store(x, [attachment])
        return 0.5 * cost

    def _scale(self) -> float:
        return 1.0 / np.sqrt(max(int(np.count_nonzero(self.attachment >= 0)), 1))

    def residuals(self, x: np.ndarray) -> np.ndarray:
        return self.body.residuals(x, self.joint_angles, self.points, self.attachment) * self._scale()

    def residuals_and_jacobian(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        r, jg, _ = self.body.residuals_and_jacobian(x, self.joint_angles, self.points, self.attachment, [])
        s = self._scale()
        return r * s, jg * s

    def normal_equations(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(r, JᵀJ (6, 6), Jᵀr (6,)) from the part moments (:meth:`BodyModel.normal_statistics`)."""
        r, twists, moments, weighted = self.body.normal_statistics(x, self.joint_angles, self.points,
                                                                   self.attachment, [])
        s = self._scale()
        a, v = _moment_normal(twists, moments, weighted)
        return r * s, a * s**2, v * s**2


class FramePoseProblem:
    """The no-motion-model baseline (§4.1): x = [G_t (6), θ (ndof)] for one frame.

    A weak prior ``stiffness·(θ − θ_prev)`` keeps directions the points do not constrain where they were
    (it is small: it only conditions the normal equations).
    """

    def __init__(self, body: BodyModel, model: MotionModel, points: np.ndarray, theta_previous: np.ndarray,
                 *, max_distance_m: float = 0.1, stiffness: float = 1e-3) -> None:
        self.body = body
        self.model = model
        self.points = np.asarray(points, dtype=float)
        self.dofs = model_dofs(model, body.skeleton)
        self.theta_previous = np.asarray(theta_previous, dtype=float)
        self.stiffness = stiffness
        self.max_distance_m = max_distance_m
        self.attachment = np.full(len(self.points), -1)
        self._merits = _MeritCache()

    def angles(self, x: np.ndarray) -> np.ndarray:
        return self.model.joint_angles(x[None, 6:], self.body.skeleton)[0]

    def reattach(self, x: np.ndarray) -> None:
        known = self._merits.attachments(x)
        self.attachment = known[0] if known is not None else self.body.attach(
            x[:6], self.angles(x), self.points, max_distance_m=self.max_distance_m)

    def merit(self, x: np.ndarray) -> float:
        """½ (F_t/N_t re-attached at x, outliers charged C², plus the prior row's square)."""
        cost, attachment = self.body.attached_cost(x[:6], self.angles(x), self.points, self.max_distance_m)
        self._merits.store(x, [attachment])
        prior = self.stiffness * (x[6:] - self.theta_previous)
        return 0.5 * (cost + float(prior @ prior))

    def _scale(self) -> float:
        return 1.0 / np.sqrt(max(int(np.count_nonzero(self.attachment >= 0)), 1))

    def residuals(self, x: np.ndarray) -> np.ndarray:
        r = self.body.residuals(x[:6], self.angles(x), self.points, self.attachment) * self._scale()
        return np.concatenate([r, self.stiffness * (x[6:] - self.theta_previous)])

    def residuals_and_jacobian(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        r, jg, jt = self.body.residuals_and_jacobian(x[:6], self.angles(x), self.points, self.attachment, self.dofs)
        s = self._scale()
        n_theta = len(x) - 6
        prior_j = np.hstack([np.zeros((n_theta, 6)), self.stiffness * np.eye(n_theta)])
        return (np.concatenate([r * s, self.stiffness * (x[6:] - self.theta_previous)]),
                np.vstack([np.hstack([jg * s, jt * s]), prior_j]))


class _HeldFrames:
    """What the sequence problems share about their data terms (``_terms``, a :class:`FrameBlocks`): the
    re-attachment, the merit and the residuals, the state gathered for checks, and :meth:`close`. A problem
    gives ``frame_angles(x)`` (G (T, 6) first, the joint angles (T, J, 3) last), its prior rows
    (``_prior_matrix`` @ x − ``_prior_offset``) and ``reduced_normal_equations``."""

    body: BodyModel
    clouds: list[np.ndarray]
    n_frames: int
    frame_weights: np.ndarray | None
    _terms: FrameBlocks
    _keys: MeritKeys
    _prior_matrix: sp.csr_matrix
    _prior_offset: np.ndarray

    def _poses(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """G (T, 6) and the joint angles (T, J, 3) at x."""
        values = self.frame_angles(x)
        return values[0], values[-1]

    def _prior_residuals(self, x: np.ndarray) -> np.ndarray:
        return self._prior_matrix @ x - self._prior_offset

    # -- attachment (Eq. 3) ----------------------------------------------------------------------------
    def reattach(self, x: np.ndarray) -> None:
        """Eq. 3 for every frame whose body moved by more than ``reattach_tolerance_m`` since its last
        attachment (:meth:`tracking.frame_terms.FrameTerms.reattach`); at an x the merit was evaluated at,
        that evaluation's attachment."""
        g, angles = self._poses(x)
        self._terms.reattach(g, angles, self._keys.get(x))

    def merit(self, x: np.ndarray) -> float:
        """½ (Σ_t w_t F_t/N_t re-attached at x with outliers charged C² (:meth:`BodyModel.attached_costs`)
        + the prior rows' squares)."""
        g, angles = self._poses(x)
        return _merit(self._terms.costs(g, angles, self._keys.new(x)), self.frame_weights, self._prior_residuals(x))

    # -- residuals -------------------------------------------------------------------------------------
    def residuals(self, x: np.ndarray) -> np.ndarray:
        """Every attached point's residual √(w_t/n_t)·(f − C) (Eq. 4), frame after frame, then the prior rows
        (the attachment gathered from the blocks: for checks; the solver takes :meth:`reduced_residuals`; the
        points of the clouds only, not those of outline rays, each measured along its line of sight when the
        problem has a ``sight_origin``, as the blocks measure it)."""
        g, angles = self._poses(x)
        return _point_residuals(self.body, g, angles, self._points, self._terms.attachment(), self.frame_weights,
                                self._prior_residuals(x), self._terms.sight_origin, self._terms.sight_offsets())

    def reduced_residuals(self, x: np.ndarray) -> np.ndarray:
        """A vector of the norm of :meth:`residuals`: per frame √(w_t/n_t · Σ_i r_i²) (T,), then the prior
        rows; from the per-frame sums of the blocks (:meth:`FrameBlocks.sums`), no point residual crosses a
        pipe. (:func:`tracking.solver.levenberg_marquardt` uses only ‖r‖².)"""
        g, angles = self._poses(x)
        squares, counts = self._terms.sums(g, angles)
        return _reduced(squares, _frame_scales(counts, self.frame_weights), self._prior_residuals(x))

    def normal_equations(self, x: np.ndarray):
        """(r, JᵀJ, Jᵀr) of ``reduced_normal_equations`` with r every point's residual (:meth:`residuals`)."""
        _, jtj, jtr = self.reduced_normal_equations(x)
        return self.residuals(x), jtj, jtr

    _last_angles: tuple[bytes, tuple] | None = None

    def _angles_of(self, x: np.ndarray) -> tuple | None:
        last = self._last_angles
        return last[1] if last is not None and last[0] == np.asarray(x, dtype=float).tobytes() else None

    def _keep_angles(self, x: np.ndarray, value: tuple) -> tuple:
        self._last_angles = (np.asarray(x, dtype=float).tobytes(), value)
        return value

    def _scales(self, counts: np.ndarray | None = None) -> np.ndarray:
        return _frame_scales(self._attached_counts() if counts is None else counts, self.frame_weights)

    @cached_property
    def _points(self) -> FramePoints:
        return FramePoints.of(self.clouds)

    def _attached_counts(self) -> np.ndarray:
        return np.bincount(self._points.frame[self._terms.attachment() >= 0], minlength=self.n_frames)

    @property
    def attachments(self) -> list[np.ndarray]:
        """The current attachment of each frame's points, T × (N_t,) (gathered from the blocks; views of the
        attachment itself when it is all kept here)."""
        return self._points.split(self._terms.attachment())

    def close(self) -> None:
        """Free the data terms (in the pool's workers too)."""
        self._terms.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


class SequenceProblem(_HeldFrames):
    """Eq. 7 over T frames. x = [G (T·6), μ (T), α (W·m)], ``window[t]`` the α block of frame t.

    Steady style: W = 1 (Eq. 8). Variable style: W > 1 (Eq. 10). ``outlines``: camera 0's outline rays of
    the frames, each one more data point of its frame (:mod:`tracking.frame_terms`). ``sight_origin`` (3,):
    where the clouds' ranges were measured from; each cloud point's residual is then measured along its line
    of sight (:meth:`tracking.body.BodyModel._ray_terms`).
    """

    def __init__(self, body: BodyModel, model: MotionModel, clouds: list[np.ndarray], window: np.ndarray,
                 *, priors: PriorWeights | None = None, max_distance_m: float = 0.1,
                 reattach_tolerance_m: float = 0.003, coefficient_means: np.ndarray | None = None,
                 style_breaks: np.ndarray | None = None, frame_weights: np.ndarray | None = None,
                 pool: FramePool | None = None, source: SequenceSlice | None = None,
                 outlines: Outlines | None = None, sight_origin: np.ndarray | None = None,
                 range_noise_m: np.ndarray | None = None) -> None:
        self.body = body
        self.frame_weights = None if frame_weights is None else np.asarray(frame_weights, dtype=float)
        self.model = model
        self.clouds = [np.asarray(c, dtype=float) for c in clouds]
        self.window = np.asarray(window, dtype=int)
        self.n_frames = len(clouds)
        self.n_windows = int(self.window.max()) + 1
        self.m = model.n_components
        self.priors = priors or PriorWeights()
        self.max_distance_m = max_distance_m
        self.dofs = model_dofs(model, body.skeleton)
        self.reattach_tolerance_m = reattach_tolerance_m
        # the data terms, block by block where they are evaluated (pool: in its workers too; source: where
        # they take their clouds from, see FrameBlocks); close() frees them
        self._terms = FrameBlocks(body, self.clouds, max_distance_m=max_distance_m, tolerance_m=reattach_tolerance_m,
                                  dofs=self.dofs, pool=pool, source=source, outlines=outlines,
                                  sight_origin=sight_origin)
        self._keys = MeritKeys()
        self.inv_sqrt_eig = 1.0 / np.sqrt(np.maximum(model.eigenvalues[: self.m], 1e-12))
        # style_breaks (W − 1,) bool: no style smoothness between windows w and w + 1 (an activity change)
        self.style_breaks = (np.zeros(max(self.n_windows - 1, 0), dtype=bool) if style_breaks is None
                             else np.asarray(style_breaks, dtype=bool).reshape(max(self.n_windows - 1, 0)))
        # the frames' range noise σ_t (T,) (m; None: unknown) and lines of sight: PriorWeights.sight_acceleration
        self.range_noise_m = None if range_noise_m is None else np.asarray(range_noise_m, dtype=float)
        self._sight_directions = _sight_directions(self.clouds, sight_origin)
        self._prior_matrix = self._build_prior_matrix()
        # the α prior pulls each window towards coefficient_means (W, m) (e.g. its activity's mean style)
        self._prior_offset = np.zeros(self._prior_matrix.shape[0])
        if coefficient_means is not None:
            means = np.broadcast_to(np.asarray(coefficient_means, dtype=float), (self.n_windows, self.m))
            self._prior_offset[: self.n_windows * self.m] = (
                np.sqrt(self.priors.coefficients) * means * self.inv_sqrt_eig).ravel()
        self._prior_normal = (self._prior_matrix.T @ self._prior_matrix).toarray()

    # -- parameter layout ------------------------------------------------------------------------------
    @property
    def n_parameters(self) -> int:
        return 7 * self.n_frames + self.n_windows * self.m

    def pack(self, global_poses: np.ndarray, phases: np.ndarray, coefficients: np.ndarray) -> np.ndarray:
        """(T, 6), (T,), (W, m) → x."""
        return np.concatenate([np.ravel(global_poses), np.ravel(phases), np.ravel(coefficients)])

    def unpack(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """x → global poses (T, 6), phases (T,), coefficients per window (W, m)."""
        t = self.n_frames
        return x[: 6 * t].reshape(t, 6), x[6 * t: 7 * t], x[7 * t:].reshape(self.n_windows, self.m)

    def frame_angles(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Per-frame G (T,6), μ (T,), α (T,m) and full joint angles (T, J, 3) of Eq. 6 (those of the last x
        kept: the solver asks at one x for the merit, the re-attachment and the normal equations)."""
        known = self._angles_of(x)
        if known is not None:
            return known
        g, mu, alpha_w = self.unpack(x)
        alpha = alpha_w[self.window]
        theta = self.model.theta(mu, alpha)
        angles = self.model.joint_angles(theta, self.body.skeleton)
        return self._keep_angles(x, (g.copy(), mu.copy(), alpha, angles))

    # -- priors ----------------------------------------------------------------------------------------
    def _build_prior_matrix(self) -> sp.csr_matrix:
        """Linear prior rows P so that the prior residuals are P @ x (all priors are linear in x)."""
        t, m, w = self.n_frames, self.m, self.n_windows
        pw = self.priors
        n = self.n_parameters
        blocks = []
        # α magnitude against the eigenvalues, every window
        a_rows = sp.kron(sp.eye(w), sp.diags(self.inv_sqrt_eig)) * np.sqrt(pw.coefficients)
        blocks.append(sp.hstack([sp.csr_matrix((w * m, 7 * t)), a_rows]))
        if w > 1:
            keep = (~self.style_breaks).astype(float)
            diff = sp.diags([-keep, keep], [0, 1], shape=(w - 1, w))
            s_rows = sp.kron(diff, sp.diags(self.inv_sqrt_eig)) * np.sqrt(pw.style_smoothness)
            blocks.append(sp.hstack([sp.csr_matrix(((w - 1) * m, 7 * t)), s_rows]))
        if t >= 3:
            d2 = sp.diags([np.ones(t - 2), -2 * np.ones(t - 2), np.ones(t - 2)], [0, 1, 2], shape=(t - 2, t))
            mu_rows = d2 * np.sqrt(pw.phase_acceleration)
            blocks.append(sp.hstack([sp.csr_matrix((t - 2, 6 * t)), mu_rows, sp.csr_matrix((t - 2, w * m))]))
            g_rows = _root_acceleration_rows(pw, t, self._sight_directions, self.range_noise_m)
            blocks.append(sp.hstack([g_rows, sp.csr_matrix((6 * (t - 2), t + w * m))]))
        p = sp.vstack(blocks).tocsr()
        assert p.shape[1] == n
        return p

    # -- residuals and Jacobian ------------------------------------------------------------------------
    def residuals_and_jacobian(self, x: np.ndarray) -> tuple[np.ndarray, sp.csr_matrix]:
        g, mu, alpha, angles = self.frame_angles(x)
        t_count, m = self.n_frames, self.m
        dtheta_dmu = self.model.dtheta_dphase(mu, alpha)          # (T, ndof)
        dtheta_dalpha = self.model.dtheta_dcoefficients(mu)       # (T, ndof, m)
        attachments = self.attachments
        scales = _frame_scales(np.array([np.count_nonzero(a >= 0) for a in attachments]), self.frame_weights)
        residual_parts, rows, cols, vals = [], [], [], []
        offset = 0
        for t in range(t_count):
            r, jg, jt = self.body.residuals_and_jacobian(g[t], angles[t], self.clouds[t], attachments[t],
                                                         self.dofs)
            n = len(r)
            s = scales[t]
            residual_parts.append(r * s)
            if n == 0:
                continue
            block = np.hstack([jg, (jt @ dtheta_dmu[t])[:, None], jt @ dtheta_dalpha[t]]) * s   # (n, 7 + m)
            col = np.concatenate([6 * t + np.arange(6), [6 * t_count + t],
                                  7 * t_count + self.window[t] * m + np.arange(m)])
            rows.append(np.repeat(offset + np.arange(n), 7 + m))
            cols.append(np.tile(col, n))
            vals.append(block.ravel())
            offset += n
        data_j = sp.csr_matrix(
            (np.concatenate(vals) if vals else np.zeros(0),
             (np.concatenate(rows) if rows else np.zeros(0, int), np.concatenate(cols) if cols else np.zeros(0, int))),
            shape=(offset, self.n_parameters),
        )
        residual_parts.append(self._prior_residuals(x))
        return np.concatenate(residual_parts), sp.vstack([data_j, self._prior_matrix]).tocsr()

    def reduced_normal_equations(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(r of :meth:`reduced_residuals`, JᵀJ (n, n) dense, Jᵀr (n,)) without forming J (n = 7T + W·m is a
        few hundred per chunk): each frame's (7 + m)² block over (G_t, μ_t, α) from its part moments, where
        the frame's terms are kept (:meth:`tracking.frame_terms.FrameTerms.normal`: its twists mapped by the
        chain rule of Eq. 9, ∂θ/∂(μ_t, α) computed here), scaled by w_t/n_t and summed into JᵀJ by one
        scatter-add, the priors' rows added."""
        g, mu, alpha, angles = self.frame_angles(x)
        t_count, m = self.n_frames, self.m
        dtheta = np.concatenate([self.model.dtheta_dphase(mu, alpha)[:, :, None],
                                 self.model.dtheta_dcoefficients(mu)], axis=2)  # (T, ndof, 1 + m): ∂θ/∂(μ_t, α)
        n = self.n_parameters
        prior_r = self._prior_residuals(x)
        a, v, squares, counts = self._terms.normal(g, angles, dtheta)  # (T, 7 + m, 7 + m), (T, 7 + m), (T,), (T,)
        scales = _frame_scales(counts, self.frame_weights)
        s2 = scales ** 2
        col = np.concatenate([6 * np.arange(t_count)[:, None] + np.arange(6), 6 * t_count + np.arange(t_count)[:, None],
                              7 * t_count + self.window[:, None] * m + np.arange(m)], axis=1)  # (T, 7 + m)
        flat = (col[:, :, None] * n + col[:, None, :]).ravel()
        jtj = self._prior_normal + np.bincount(flat, weights=(a * s2[:, None, None]).ravel(),
                                               minlength=n * n).reshape(n, n)
        jtr = self._prior_matrix.T @ prior_r + np.bincount(col.ravel(), weights=(v * s2[:, None]).ravel(), minlength=n)
        return _reduced(squares, scales, prior_r), jtj, jtr

    def frame_costs(self, x: np.ndarray) -> np.ndarray:
        """F_t / n_t for every frame (T,): the mean squared field residual of each frame."""
        g, _, _, angles = self.frame_angles(x)
        squares, counts = self._terms.sums(g, angles)
        return squares / np.maximum(counts, 1)


class SequenceRefineProblem(_HeldFrames):
    """Step 4 of the tracker over T frames: every model DOF of every frame about the motion model's pose.

    x = [G (T·6), θ (T·ndof)]. Residuals: each frame's points (Eq. 4, scaled by 1/√n_t as above);
    ``stiffness``·(θ_t − Θ_t) (Θ_t = Θ(μ_t, α_t) from the batch fit, held); ``smoothness``·(δ_{t+1} − δ_t)
    with δ_t = θ_t − Θ_t — the corrections to the motion model change slowly, so frame-to-frame stereo
    noise is not fitted —, ``hinge_smoothness`` instead for the DOFs of ``hinges`` (None: ``smoothness``);
    the second differences of G as in :class:`SequenceProblem`; and, with
    ``hinge_weight`` w > 0, w·(R(θ_t) h − h) for each of ``hinges`` (the model's hinge joints, the knees:
    :func:`tracking.hinges.model_hinges`), linearised at Θ_t, so that the corrections turn them about their
    axis only. The normal equations are sparse (each frame's data block is (6 + ndof)², the priors couple
    neighbours only) and are solved as such (:func:`tracking.solver.levenberg_marquardt`).
    """

    def __init__(self, body: BodyModel, model: MotionModel, clouds: list[np.ndarray], theta_model: np.ndarray,
                 *, stiffness: float, smoothness: float, priors: PriorWeights | None = None,
                 max_distance_m: float = 0.1, reattach_tolerance_m: float = 0.003,
                 frame_weights: np.ndarray | None = None, pool: FramePool | None = None,
                 source: SequenceSlice | None = None, outlines: Outlines | None = None,
                 sight_origin: np.ndarray | None = None, range_noise_m: np.ndarray | None = None,
                 hinges: tuple[Hinge, ...] = (), hinge_weight: float = 0.0,
                 hinge_smoothness: float | None = None) -> None:
        self.body = body
        self.frame_weights = None if frame_weights is None else np.asarray(frame_weights, dtype=float)
        self.model = model
        self.clouds = [np.asarray(c, dtype=float) for c in clouds]
        self.n_frames = len(clouds)
        self.theta_model = np.asarray(theta_model, dtype=float)
        self.hinges, self.hinge_weight, self.hinge_smoothness = hinges, hinge_weight, hinge_smoothness
        self.n_dofs = self.theta_model.shape[1]
        self.dofs = model_dofs(model, body.skeleton)
        self.max_distance_m = max_distance_m
        self.reattach_tolerance_m = reattach_tolerance_m
        self._terms = FrameBlocks(body, self.clouds, max_distance_m=max_distance_m, tolerance_m=reattach_tolerance_m,
                                  dofs=self.dofs, pool=pool, source=source, outlines=outlines,
                                  sight_origin=sight_origin)  # as in SequenceProblem
        self._keys = MeritKeys()
        # the frames' range noise σ_t (T,) (m; None: unknown) and lines of sight: PriorWeights.sight_acceleration
        self.range_noise_m = None if range_noise_m is None else np.asarray(range_noise_m, dtype=float)
        self._sight_directions = _sight_directions(self.clouds, sight_origin)
        self._prior_matrix, self._prior_offset = self._build_priors(stiffness, smoothness, priors or PriorWeights())
        self._prior_normal = (self._prior_matrix.T @ self._prior_matrix).tocsr()

    @property
    def n_parameters(self) -> int:
        return self.n_frames * (6 + self.n_dofs)

    @property
    def band_order(self) -> np.ndarray:
        """The unknowns frame by frame, [G_t, θ_t] for t = 1..T: JᵀJ is then banded (half-bandwidth
        2·(6 + ndof), the second differences of G), for :func:`tracking.solver.levenberg_marquardt`."""
        t, k = self.n_frames, self.n_dofs
        return np.concatenate([np.concatenate([6 * f + np.arange(6), 6 * t + k * f + np.arange(k)])
                               for f in range(t)]) if t else np.zeros(0, dtype=int)

    def pack(self, global_poses: np.ndarray, theta: np.ndarray) -> np.ndarray:
        return np.concatenate([np.ravel(global_poses), np.ravel(theta)])

    def unpack(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """x → G (T, 6), θ (T, ndof)."""
        t = self.n_frames
        return x[: 6 * t].reshape(t, 6), x[6 * t:].reshape(t, self.n_dofs)

    def _build_priors(self, stiffness: float, smoothness: float, pw: PriorWeights):
        """Linear prior rows: residuals P @ x − b."""
        t, k = self.n_frames, self.n_dofs
        zeros_g = sp.csr_matrix((t * k, 6 * t))
        blocks = [sp.hstack([zeros_g, stiffness * sp.eye(t * k)])]
        offsets = [stiffness * self.theta_model.ravel()]
        if t >= 2:
            weights = np.full(k, float(smoothness))  # per DOF: the hinge joints' at their own
            if self.hinge_smoothness is not None:
                for hinge in self.hinges:
                    weights[np.asarray(hinge.columns)] = self.hinge_smoothness
            d1 = sp.kron(sp.diags([-np.ones(t - 1), np.ones(t - 1)], [0, 1], shape=(t - 1, t)), sp.diags(weights))
            blocks.append(sp.hstack([sp.csr_matrix(((t - 1) * k, 6 * t)), d1]))
            offsets.append(d1 @ self.theta_model.ravel())
        if t >= 3:
            blocks.append(sp.hstack([_root_acceleration_rows(pw, t, self._sight_directions, self.range_noise_m),
                                     sp.csr_matrix((6 * (t - 2), t * k))]))
            offsets.append(np.zeros(6 * (t - 2)))
        if self.hinges and self.hinge_weight > 0 and t:
            rows, offset = hinge_rows(self.hinges, self.theta_model, self.hinge_weight)
            blocks.append(sp.hstack([sp.csr_matrix((rows.shape[0], 6 * t)), rows]))
            offsets.append(offset)
        return sp.vstack(blocks).tocsr(), np.concatenate(offsets)

    def frame_angles(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """G (T, 6), θ (T, ndof) and the joint angles (T, J, 3) (the last x's kept, as in
        :meth:`SequenceProblem.frame_angles`)."""
        known = self._angles_of(x)
        if known is not None:
            return known
        g, theta = self.unpack(x)
        return self._keep_angles(x, (g.copy(), theta.copy(), self.model.joint_angles(theta, self.body.skeleton)))

    def reduced_normal_equations(self, x: np.ndarray) -> tuple[np.ndarray, sp.csr_matrix, np.ndarray]:
        """(r of :meth:`reduced_residuals`, JᵀJ sparse (n, n), Jᵀr (n,)) from each frame's (6 + ndof)² block
        (from its part moments, where the frame's terms are kept: :meth:`tracking.frame_terms.FrameTerms.normal`)
        scaled by w_t/n_t, and the prior rows."""
        g, _, angles = self.frame_angles(x)
        t_count, k = self.n_frames, self.n_dofs
        prior_r = self._prior_residuals(x)
        jtr = self._prior_matrix.T @ prior_r
        a, v, squares, counts = self._terms.normal(g, angles)  # (T, 6 + K, 6 + K), (T, 6 + K), (T,), (T,)
        scales = _frame_scales(counts, self.frame_weights)
        used = np.flatnonzero(counts > 0)  # frames without points add no block
        a, v = a[used], v[used]
        s2 = scales[used] ** 2
        col = np.concatenate([6 * used[:, None] + np.arange(6), 6 * t_count + k * used[:, None] + np.arange(k)],
                             axis=1)  # (T', 6 + K), distinct
        q = col.shape[1]
        jtr[col.ravel()] += (v * s2[:, None]).ravel()
        n = self.n_parameters
        data = sp.csr_matrix(((a * s2[:, None, None]).ravel(), (np.repeat(col, q, axis=1).ravel(),
                                                                 np.tile(col, (1, q)).ravel())), shape=(n, n))
        return _reduced(squares, scales, prior_r), (data + self._prior_normal).tocsr(), jtr


def _sight_directions(clouds: list[np.ndarray], origin: np.ndarray | None) -> np.ndarray | None:
    """(T, 3) unit directions from ``origin`` to each frame's cloud centroid (a frame without points takes the
    nearest frame's), or None without an origin or any points."""
    counts = np.array([len(c) for c in clouds])
    if origin is None or not counts.any():
        return None
    have = np.flatnonzero(counts > 0)
    nearest = have[np.abs(np.arange(len(clouds))[:, None] - have[None, :]).argmin(axis=1)]
    d = np.array([clouds[t].mean(axis=0) for t in nearest]) - np.asarray(origin, dtype=float)
    return d / np.maximum(np.linalg.norm(d, axis=1, keepdims=True), 1e-9)


def _root_acceleration_rows(pw: PriorWeights, t: int, directions: np.ndarray | None,
                            range_noise_m: np.ndarray | None) -> sp.csr_matrix:
    """(6(T − 2), 6T) the prior rows on the second differences of G over T ≥ 3 frames: √translation_acceleration
    per metre in every direction, √rotation_acceleration per radian, and along the line of sight s of the
    triple's middle frame (``directions`` (T, 3)) √(a + b_t) instead, b_t = sight_acceleration ·
    (σ_t / SIGHT_NOISE_REFERENCE_M)² (σ_t = ``range_noise_m`` (T,) of that frame): the row block
    √a·I + (√(a + b_t) − √a)·s sᵀ."""
    d2 = sp.diags([np.ones(t - 2), -2 * np.ones(t - 2), np.ones(t - 2)], [0, 1, 2], shape=(t - 2, t))
    weights = np.array([pw.translation_acceleration] * 3 + [pw.rotation_acceleration] * 3)
    if directions is None or range_noise_m is None or pw.sight_acceleration <= 0.0:
        return sp.kron(d2, sp.diags(np.sqrt(weights))).tocsr()
    a = pw.translation_acceleration
    b = pw.sight_acceleration * (np.asarray(range_noise_m, dtype=float)[1:-1] / SIGHT_NOISE_REFERENCE_M) ** 2
    s = directions[1:-1]
    blocks = np.zeros((t - 2, 6, 6))
    blocks[:, :3, :3] = (np.sqrt(a) * np.eye(3)
                         + (np.sqrt(a + b) - np.sqrt(a))[:, None, None] * s[:, :, None] * s[:, None, :])
    blocks[:, 3:, 3:] = np.sqrt(pw.rotation_acceleration) * np.eye(3)
    return (sp.block_diag(list(blocks), format="csr") @ sp.kron(d2, sp.eye(6))).tocsr()


def _frame_scales(counts: np.ndarray, frame_weights: np.ndarray | None) -> np.ndarray:
    """Per frame √(w_t / n_t): residuals scaled so that frame t's F_t is a mean over its n_t attached points,
    weighted by w_t (1 unless given)."""
    return np.sqrt((1.0 if frame_weights is None else frame_weights) / np.maximum(counts, 1))


def _merit(costs: np.ndarray, frame_weights: np.ndarray | None, prior_residuals: np.ndarray) -> float:
    """½ (Σ_t w_t F_t/N_t + |prior residuals|²) from the per-frame costs (T,) (:meth:`FrameBlocks.costs`)."""
    data = float(costs.sum() if frame_weights is None else costs @ frame_weights)
    return 0.5 * (data + float(prior_residuals @ prior_residuals))


def _reduced(squares: np.ndarray, scales: np.ndarray, prior_residuals: np.ndarray) -> np.ndarray:
    """[s_t √(Σ_i r_i²) per frame (T,), prior residuals]: the norm of the scaled point residuals and priors."""
    return np.concatenate([scales * np.sqrt(squares), prior_residuals])


def _point_residuals(body: BodyModel, g: np.ndarray, angles: np.ndarray, points: FramePoints, attachment: np.ndarray,
                     frame_weights: np.ndarray | None, prior_residuals: np.ndarray,
                     sight_origin: np.ndarray | None = None, sight_offsets: np.ndarray | None = None) -> np.ndarray:
    """[√(w_t/n_t)·(f − C) of every attached point (Eq. 4), frame after frame, prior residuals]; with
    ``sight_origin``, every point's residual along its line of sight from there instead, against its held
    ``sight_offsets`` (N,) (tracking.body.BodyModel.sight_bias)."""
    counts = np.bincount(points.frame[attachment >= 0], minlength=len(points.counts))
    sight = (None if sight_origin is None
             else (sight_origin, np.ones(len(points.points), dtype=bool), sight_offsets))
    r = body.residuals_frames(g, angles, points, attachment, sight)
    return np.concatenate([r * np.repeat(_frame_scales(counts, frame_weights), counts), prior_residuals])


class _MeritCache:
    """The attachments found by the last few merit evaluations, so that re-attaching at a point the solver
    accepted (:func:`tracking.solver.levenberg_marquardt`: the last or the one before) costs nothing. Kept
    as int8 (part indices < 128), a sixteenth of the memory of the solver's own arrays."""

    def __init__(self, size: int = 3) -> None:
        self.size = size
        self._entries: dict[bytes, list[np.ndarray]] = {}

    def store(self, x: np.ndarray, attachments: list[np.ndarray]) -> None:
        if len(self._entries) >= self.size:
            self._entries.pop(next(iter(self._entries)))
        self._entries[np.asarray(x, dtype=float).tobytes()] = [a.astype(np.int8) for a in attachments]

    def attachments(self, x: np.ndarray) -> list[np.ndarray] | None:
        found = self._entries.get(np.asarray(x, dtype=float).tobytes())
        return None if found is None else [a.astype(np.intp) for a in found]

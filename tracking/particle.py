"""Particle-filter baselines (§4.4), on the same objective Eq. 4 as the deterministic tracker.

- :func:`track_condensation` — CONDENSATION (Isard & Blake 1998) over the motion model's state
  s_t = (G_t, μ_t, α): the phase advances with the gait frequency, α and G drift (G also follows the
  cloud's displacement); particles are weighted by exp(−F_t/λ), resampled every frame, and the estimate
  is the weighted mean.
- :func:`track_annealed` — the annealed particle filter (Deutscher, Blake & Reid, CVPR 2000) over G_t and
  every joint angle of the model's DOFs, i.e. without the motion model: per frame K layers with
  increasing β_k, each weighting by exp(−β_k F_t), resampling, and diffusing with a shrinking covariance.

The temperature of each weighting is set so that the effective sample size is a fixed fraction of the
particles (Deutscher's "particle survival rate", 0.5 by default) — the usual way of making the likelihood
scale-free. Every random choice draws from ``numpy.random.default_rng(seed)``; one "evaluation" is Eq. 4
over one frame's points (attachment of Eq. 3 included), counted in ``Track.iterations["evaluations"]``.
"""

from __future__ import annotations

import time

import numpy as np

from tracking.body import BodyModel
from tracking.motion_model import MotionModel
from tracking.tracker import Track, TrackerOptions, assemble_track, initialise, subsample


class FrameObjective:
    """F_t / n_t for one frame's points (mean squared field residual; outliers charged C²). Counts calls."""

    def __init__(self, body: BodyModel, max_distance_m: float) -> None:
        self.body = body
        self.max_distance_m = max_distance_m
        self.evaluations = 0

    def __call__(self, global_pose: np.ndarray, joint_angles: np.ndarray, points: np.ndarray) -> float:
        self.evaluations += 1
        if len(points) == 0:
            return 0.0
        att = self.body.attach(global_pose, joint_angles, points, max_distance_m=self.max_distance_m)
        r = self.body.residuals(global_pose, joint_angles, points, att)
        outliers = len(points) - len(r)
        return (float(r @ r) + outliers * float(self.body.level) ** 2) / len(points)


def _weights(costs: np.ndarray, survival: float) -> np.ndarray:
    """Normalised weights exp(−β(F − F_min)) with β chosen so that ESS ≈ survival·N (bisection on log β)."""
    c = costs - costs.min()
    n = len(c)
    if np.all(c == 0):
        return np.full(n, 1.0 / n)
    lo, hi = -10.0, 10.0
    scale = 1.0 / max(np.median(c[c > 0]) if np.any(c > 0) else 1.0, 1e-12)
    w = np.full(n, 1.0 / n)
    for _ in range(40):
        mid = 0.5 * (lo + hi)
        w = np.exp(-np.exp(mid) * scale * c)
        w /= w.sum()
        ess = 1.0 / np.sum(w**2)
        if ess > survival * n:
            lo = mid
        else:
            hi = mid
    return w


def _resample(rng: np.random.Generator, weights: np.ndarray) -> np.ndarray:
    """Systematic resampling: indices (N,)."""
    n = len(weights)
    positions = (rng.random() + np.arange(n)) / n
    return np.minimum(np.searchsorted(np.cumsum(weights), positions), n - 1)


def track_condensation(clouds: list[np.ndarray], fps: float, model: MotionModel, options: TrackerOptions | None = None,
                       *, particles: int = 500, survival: float = 0.5, phase_noise: float = 0.02,
                       style_noise: float = 0.1, translation_noise_m: float = 0.03,
                       rotation_noise_rad: float = 0.03) -> Track:
    """CONDENSATION over (G_t, μ_t, α) — see the module docstring. Noise levels are per frame."""
    options = options or TrackerOptions()
    rng = np.random.default_rng(options.seed)
    clock = time.perf_counter()
    clouds = subsample(clouds, options.max_points, options.seed)
    init = initialise(clouds, fps, model, options)
    body = BodyModel(init.skeleton)
    objective = FrameObjective(body, options.max_distance_m)
    m = model.n_components
    sd_alpha = np.sqrt(np.maximum(model.eigenvalues[:m], 1e-12))
    g = np.tile(init.global_poses[0], (particles, 1))
    g[:, :3] += rng.normal(scale=translation_noise_m, size=(particles, 3))
    g[:, 3:] += rng.normal(scale=rotation_noise_rad, size=(particles, 3))
    mu = init.phases[0] + rng.normal(scale=3 * phase_noise, size=particles)
    alpha = init.coefficients + rng.normal(size=(particles, m)) * sd_alpha * style_noise
    step = init.frequency_hz / fps
    t_count = len(clouds)
    est_g, est_mu, est_alpha = np.zeros((t_count, 6)), np.zeros(t_count), np.zeros((t_count, m))
    for t in range(t_count):
        if t > 0:
            g[:, :2] += init.global_poses[t, :2] - init.global_poses[t - 1, :2]
            g[:, :3] += rng.normal(scale=translation_noise_m, size=(particles, 3))
            g[:, 3:] += rng.normal(scale=rotation_noise_rad, size=(particles, 3))
            mu = mu + step + rng.normal(scale=phase_noise, size=particles)
            alpha = alpha + rng.normal(size=(particles, m)) * sd_alpha * style_noise
        angles = model.joint_angles(model.theta(mu, alpha), body.skeleton)
        if init.lost[t]:
            w = np.full(particles, 1.0 / particles)
        else:
            costs = np.array([objective(g[i], angles[i], clouds[t]) for i in range(particles)])
            w = _weights(costs, survival)
        est_g[t], est_mu[t], est_alpha[t] = w @ g, w @ mu, w @ alpha
        idx = _resample(rng, w)
        g, mu, alpha = g[idx], mu[idx], alpha[idx]
    angles = model.joint_angles(model.theta(est_mu, est_alpha), body.skeleton)
    activity = tuple(str(a) for a in model.classify(est_alpha))
    timings = {"condensation": time.perf_counter() - clock}
    return assemble_track(body, clouds, est_g, est_mu, est_alpha, activity, angles, init.lost,
                          f"condensation-{particles}", {"evaluations": objective.evaluations}, timings, options, fps)


def track_annealed(clouds: list[np.ndarray], fps: float, model: MotionModel, options: TrackerOptions | None = None,
                   *, particles: int = 500, layers: int = 5, survival: float = 0.5,
                   translation_noise_m: float = 0.05, rotation_noise_rad: float = 0.05,
                   angle_noise_rad: float = 0.15) -> Track:
    """Annealed particle filter over G_t and all the model's joint-angle DOFs (no motion model)."""
    options = options or TrackerOptions()
    rng = np.random.default_rng(options.seed)
    clock = time.perf_counter()
    clouds = subsample(clouds, options.max_points, options.seed)
    init = initialise(clouds, fps, model, options)
    body = BodyModel(init.skeleton)
    objective = FrameObjective(body, options.max_distance_m)
    ndof = model.n_dofs
    theta0 = model.theta(init.phases[:1], init.coefficients)[0]
    state = np.tile(np.concatenate([init.global_poses[0], theta0]), (particles, 1))
    sigma = np.concatenate([[translation_noise_m] * 3, [rotation_noise_rad] * 3, [angle_noise_rad] * ndof])
    t_count = len(clouds)
    est = np.zeros((t_count, 6 + ndof))
    for t in range(t_count):
        if t > 0:
            state[:, :2] += init.global_poses[t, :2] - init.global_poses[t - 1, :2]
        if init.lost[t]:
            est[t] = state.mean(axis=0)
            continue
        w = np.full(particles, 1.0 / particles)
        for layer in range(layers):
            shrink = 0.5 ** layer
            state = state + rng.normal(size=state.shape) * sigma * shrink
            angles = model.joint_angles(state[:, 6:], body.skeleton)
            costs = np.array([objective(state[i, :6], angles[i], clouds[t]) for i in range(particles)])
            w = _weights(costs, survival)
            if layer < layers - 1:
                state = state[_resample(rng, w)]
        est[t] = w @ state
        state = state[_resample(rng, w)]
    angles = model.joint_angles(est[:, 6:], body.skeleton)
    timings = {"annealed": time.perf_counter() - clock}
    m = model.n_components
    return assemble_track(body, clouds, est[:, :6], np.full(t_count, np.nan), np.full((t_count, m), np.nan),
                          ("unknown",) * t_count, angles, init.lost, f"annealed-{particles}x{layers}",
                          {"evaluations": objective.evaluations}, timings, options, fps)

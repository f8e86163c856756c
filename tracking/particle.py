"""Particle-filter baselines (§4.4), on the same objective Eq. 4 as the deterministic tracker.

Both filters start where the deterministic tracker does (:func:`tracking.tracker.prepare`): the seeded
point subsets and the initialisation — the scaled generic skeleton, G_t from the cloud's median, the
heading, μ_1, the gait frequency f and the activity's mean style ᾱ. They know nothing else; unlike the
tracker they fit neither the segment lengths nor the body's girths.

- :func:`track_condensation` — CONDENSATION (Isard & Blake, IJCV 1998) over the motion model's state
  s_t = (G_t, μ_t, f_t, α_t): the phase advances with the particle's gait frequency,
  μ_t = μ_{t−1} + f_t/fps + ε_μ, f and α drift (f_t = f_{t−1}·exp(ε_f), α_t = α_{t−1} + ε_α with ε_α,i
  ∝ √λ_i), and G_t follows the cloud's horizontal displacement plus a random walk. Each frame: predict,
  weight by exp(−β F_t), estimate (weighted mean), resample.
- :func:`track_annealed` — the annealed particle filter (Deutscher, Blake & Reid, CVPR 2000) over G_t and
  every joint angle of the model's DOFs (54 dimensions), i.e. without the motion model: a zero-velocity
  model, and per frame K layers, each diffusing by a Gaussian whose deviation shrinks layer by layer,
  weighting by exp(−β_k F_t) and resampling. The diffusion of each angle is proportional to how far it
  moves in one frame of the training gaits (RMS of ∂Θ/∂μ · f/fps, so the neck is not shaken like the
  knee), and angles are kept within the training range (joint limits) widened by a margin.

Weights. F_t here is Eq. 4 as a mean over the frame's points, with outliers (Eq. 3) charged C² — the
value a point far outside the body tends to, so that moving off the data is never cheaper than fitting
it (:class:`FrameObjective`). The inverse temperature β of each weighting is set so that the effective
sample size 1/Σw² is a fixed fraction ``survival`` of the particles — Deutscher's "particle survival
rate", which makes the likelihood free of the objective's scale; ``survival = 1`` gives uniform weights
(the filter then ignores the data, which the tests use as a control).

Defaults. The noise levels and survival rates were chosen on body-sampled clouds of CMU 07_03 (walk) and
09_05 (run), 12 frames each, two seeds. None of these clips is among the benchmark's sequences. With 300
CONDENSATION particles, survival 0.05 and the noise levels below gave 47 mm lower-body MPJPE on those
clouds; survival 0.5 with half the noise gave 68 mm. For the annealed filter (200 × 5), survival 0.5,
shrink 0.7 and a diffusion of 1× the per-frame motion (81 mm; the run clip is the hard one) beat the
variants tried: shrink 0.5 or 0.8, diffusion 0.7× or 1.4×, survival 0.3 or 0.7, 10 layers of 100,
a constant-velocity prediction, and diffusion proportional to the particles' spread (86–170 mm).

Randomness: every draw comes from ``numpy.random.default_rng(options.seed)``, so a seeded run repeats
exactly. One "evaluation" is F_t over one frame's points (attachment Eq. 3 included), counted in
``Track.iterations["evaluations"]``; initialisation and the final residuals of
:func:`tracking.tracker.assemble_track` are not in that count (``benchmarks/compare.py`` counts
everything).
"""

from __future__ import annotations

import time

import numpy as np

from stereo.errors import InputError
from tracking.body import BodyModel
from tracking.motion_model import MotionModel
from tracking.tracker import Track, TrackerOptions, assemble_track, prepare


class FrameObjective:
    """F_t / n_t of one frame (Eq. 4 with the attachment of Eq. 3): mean squared field residual over the
    frame's n_t points, outliers charged C². Counts its calls in :attr:`evaluations`."""

    def __init__(self, body: BodyModel, max_distance_m: float) -> None:
        self.body = body
        self.max_distance_m = max_distance_m
        self.evaluations = 0

    def __call__(self, global_pose: np.ndarray, joint_angles: np.ndarray, points: np.ndarray) -> float:
        """global_pose (6,), joint_angles (J, 3) rad, points (n, 3) world m → F_t / n_t (field units²)."""
        self.evaluations += 1
        if len(points) == 0:
            return 0.0
        att = self.body.attach(global_pose, joint_angles, points, max_distance_m=self.max_distance_m)
        r = self.body.residuals(global_pose, joint_angles, points, att)
        outliers = len(points) - len(r)
        return (float(r @ r) + outliers * float(self.body.level) ** 2) / len(points)

    def many(self, global_poses: np.ndarray, joint_angles: np.ndarray, points: np.ndarray) -> np.ndarray:
        """Costs (P,) of P poses: global_poses (P, 6), joint_angles (P, J, 3)."""
        return np.array([self(g, a, points) for g, a in zip(global_poses, joint_angles, strict=True)])


def temperature_weights(costs: np.ndarray, survival: float) -> tuple[np.ndarray, float]:
    """Normalised weights w ∝ exp(−β (F − F_min)) (P,) and β, with β set by bisection on log β so that the
    effective sample size 1/Σw² is ``survival``·P (to 1 %). survival ≥ 1 or equal costs → uniform, β = 0."""
    c = np.asarray(costs, dtype=float)
    n = len(c)
    c = c - c.min()
    uniform = np.full(n, 1.0 / n)
    positive = c[c > 0]
    if survival >= 1.0 or len(positive) == 0:
        return uniform, 0.0
    target = survival * n
    scale = 1.0 / float(np.median(positive))
    lo, hi = np.log(1e-6), np.log(1e6)  # log of β·median
    w = uniform
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        w = np.exp(-np.exp(mid) * scale * c)
        w /= w.sum()
        ess = 1.0 / float(np.sum(w * w))
        if abs(ess - target) < 0.01 * target:
            break
        if ess > target:
            lo = mid
        else:
            hi = mid
    return w, float(np.exp(mid) * scale)


def systematic_resample(rng: np.random.Generator, weights: np.ndarray) -> np.ndarray:
    """Indices (P,) drawn by systematic resampling (one uniform draw) from normalised ``weights`` (P,)."""
    n = len(weights)
    positions = (rng.random() + np.arange(n)) / n
    return np.minimum(np.searchsorted(np.cumsum(weights), positions), n - 1)


def per_frame_motion(model: MotionModel, cycles_per_frame: float) -> np.ndarray:
    """How far each DOF moves in one frame (ndof,) rad: RMS over the training cycles and phases of
    ∂Θ/∂μ (Eq. 9, each cycle's own α) times the phase advance per frame (cycles)."""
    slopes = model.mean_dphase + np.tensordot(model.cycle_coefficients, model.components_dphase, axes=1)
    return np.sqrt(np.mean(slopes**2, axis=(0, 1))) * cycles_per_frame


def angle_limits(model: MotionModel, margin: float = 0.25) -> tuple[np.ndarray, np.ndarray]:
    """Joint limits (ndof,), (ndof,) rad: the training cycles' range of each DOF widened by ``margin``×range
    (and at least 0.05 rad) on each side."""
    cycles = model.reconstruct(model.cycle_coefficients)  # (n, N, ndof)
    low, high = cycles.min(axis=(0, 1)), cycles.max(axis=(0, 1))
    pad = np.maximum(margin * (high - low), 0.05)
    return low - pad, high + pad


def _validate(particles: int, layers: int, survival: float) -> None:
    if particles < 2:
        raise InputError(f"particles: expected at least 2, found {particles}")
    if layers < 1:
        raise InputError(f"layers: expected at least 1, found {layers}")
    if not 0 < survival <= 1:
        raise InputError(f"survival: expected a fraction in (0, 1], found {survival}")


def _spread_global(rng: np.random.Generator, g0: np.ndarray, particles: int, translation_m: float,
                   rotation_rad: float) -> np.ndarray:
    """(P, 6) global poses: g0 (6,) plus Gaussian noise (metres on tx, ty, tz; radians on θx, θy, θz)."""
    g = np.tile(g0, (particles, 1))
    g[:, :3] += rng.normal(scale=translation_m, size=(particles, 3))
    g[:, 3:] += rng.normal(scale=rotation_rad, size=(particles, 3))
    return g


def track_condensation(clouds: list[np.ndarray], fps: float, model: MotionModel,
                       options: TrackerOptions | None = None, *, particles: int = 500, survival: float = 0.05,
                       phase_noise: float = 0.02, frequency_noise: float = 0.04, style_noise: float = 0.1,
                       translation_noise_m: float = 0.02, rotation_noise_rad: float = 0.04,
                       initial_phase: float = 0.08, initial_frequency: float = 0.1, initial_style: float = 0.5,
                       initial_translation_m: float = 0.05, initial_rotation_rad: float = 0.1) -> Track:
    """CONDENSATION over (G_t, μ_t, f_t, α_t) (module docstring) on clouds T × (N_t, 3) world m at ``fps`` Hz.

    Per-frame noise deviations: phase_noise (cycles), frequency_noise (relative), style_noise (× √λ_i),
    translation_noise_m, rotation_noise_rad. The initial particles spread about the initialisation by the
    ``initial_*`` deviations in the same units. Returns a :class:`Track` (method ``condensation-P``).
    """
    _validate(particles, 1, survival)
    options = options or TrackerOptions()
    clouds, init, body, timings = prepare(clouds, fps, model, options)
    objective = FrameObjective(body, options.max_distance_m)
    clock = time.perf_counter()
    rng = np.random.default_rng(options.seed)
    m = model.n_components
    sd_alpha = np.sqrt(np.maximum(model.eigenvalues[:m], 1e-12))
    g = _spread_global(rng, init.global_poses[0], particles, initial_translation_m, initial_rotation_rad)
    mu = init.phases[0] + rng.normal(scale=initial_phase, size=particles)
    freq = init.frequency_hz * np.exp(rng.normal(scale=initial_frequency, size=particles))
    alpha = init.coefficients[0] + rng.normal(size=(particles, m)) * sd_alpha * initial_style
    t_count = len(clouds)
    est_g, est_mu, est_alpha = np.zeros((t_count, 6)), np.zeros(t_count), np.zeros((t_count, m))
    for t in range(t_count):
        if t > 0:
            g[:, :2] += init.global_poses[t, :2] - init.global_poses[t - 1, :2]
            g[:, :3] += rng.normal(scale=translation_noise_m, size=(particles, 3))
            g[:, 3:] += rng.normal(scale=rotation_noise_rad, size=(particles, 3))
            freq = freq * np.exp(rng.normal(scale=frequency_noise, size=particles))
            mu = mu + freq / fps + rng.normal(scale=phase_noise, size=particles)
            alpha = alpha + rng.normal(size=(particles, m)) * sd_alpha * style_noise
        if init.lost[t]:
            w = np.full(particles, 1.0 / particles)
        else:
            angles = model.joint_angles(model.theta(mu, alpha), body.skeleton)
            w, _ = temperature_weights(objective.many(g, angles, clouds[t]), survival)
        est_g[t], est_mu[t], est_alpha[t] = w @ g, w @ mu, w @ alpha
        idx = systematic_resample(rng, w)
        g, mu, freq, alpha = g[idx], mu[idx], freq[idx], alpha[idx]
    timings["condensation"] = time.perf_counter() - clock
    angles = model.joint_angles(model.theta(est_mu, est_alpha), body.skeleton)
    activity = tuple(str(a) for a in model.classify(est_alpha))
    return assemble_track(body, clouds, est_g, est_mu, est_alpha, activity, angles, init.lost,
                          f"condensation-{particles}", {"evaluations": objective.evaluations}, timings, options, fps,
                          init)


def track_annealed(clouds: list[np.ndarray], fps: float, model: MotionModel, options: TrackerOptions | None = None,
                   *, particles: int = 500, layers: int = 5, survival: float = 0.5, shrink: float = 0.7,
                   angle_noise: float = 1.0, translation_noise_m: float = 0.02, rotation_noise_rad: float = 0.03,
                   initial_angle: float = 1.0, initial_translation_m: float = 0.05,
                   initial_rotation_rad: float = 0.1, limit_margin: float = 0.25) -> Track:
    """Annealed particle filter over (G_t, θ_t), θ all the model's DOFs (module docstring).

    Clouds T × (N_t, 3) world m at ``fps`` Hz. Layer k (0 … K−1) of a frame diffuses by
    ``shrink``^k × (translation_noise_m, rotation_noise_rad, angle_noise × the DOF's per-frame motion),
    weights with survival rate ``survival`` and resamples. The first frame's particles spread about the
    initial pose Θ(μ_1, ᾱ) by the ``initial_*`` deviations. Returns a :class:`Track` (``annealed-PxK``).
    """
    _validate(particles, layers, survival)
    options = options or TrackerOptions()
    clouds, init, body, timings = prepare(clouds, fps, model, options)
    objective = FrameObjective(body, options.max_distance_m)
    clock = time.perf_counter()
    rng = np.random.default_rng(options.seed)
    ndof = model.n_dofs
    motion = np.maximum(per_frame_motion(model, init.frequency_hz / fps), 0.005)
    low, high = angle_limits(model, limit_margin)
    theta0 = model.theta(init.phases[:1], init.coefficients[:1])[0]
    g = _spread_global(rng, init.global_poses[0], particles, initial_translation_m, initial_rotation_rad)
    theta = np.clip(theta0 + rng.normal(size=(particles, ndof)) * motion * initial_angle, low, high)
    state = np.hstack([g, theta])
    sigma = np.concatenate([[translation_noise_m] * 3, [rotation_noise_rad] * 3, angle_noise * motion])
    t_count = len(clouds)
    est = np.zeros((t_count, 6 + ndof))
    for t in range(t_count):
        if t > 0:
            state[:, :2] += init.global_poses[t, :2] - init.global_poses[t - 1, :2]
        if init.lost[t]:
            est[t] = state.mean(axis=0)
            continue
        for layer in range(layers):
            if t > 0 or layer > 0:
                state = state + rng.normal(size=state.shape) * sigma * shrink**layer
                state[:, 6:] = np.clip(state[:, 6:], low, high)
            angles = model.joint_angles(state[:, 6:], body.skeleton)
            w, _ = temperature_weights(objective.many(state[:, :6], angles, clouds[t]), survival)
            if layer < layers - 1:
                state = state[systematic_resample(rng, w)]
        est[t] = w @ state
        state = state[systematic_resample(rng, w)]
    timings["annealed"] = time.perf_counter() - clock
    angles = model.joint_angles(est[:, 6:], body.skeleton)
    m = model.n_components
    return assemble_track(body, clouds, est[:, :6], np.full(t_count, np.nan), np.full((t_count, m), np.nan),
                          ("unknown",) * t_count, angles, init.lost, f"annealed-{particles}x{layers}",
                          {"evaluations": objective.evaluations}, timings, options, fps, init)

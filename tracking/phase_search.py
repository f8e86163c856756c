"""Initial phases μ_t and activity per frame, found over the whole sequence at once (beyond the paper).

The paper placed frame 1 by hand and interpolated μ_t linearly. Here every frame is scored against the
motion model's mean pose of each activity at K phases (:func:`phase_cost_table`: F_t / n_t of Eq. 4,
outliers charged C², with the frame's initial global pose G_t), and a dynamic programme
(:func:`best_phase_path`, Viterbi) picks the sequence of (activity, phase, phase rate) that minimises

    Σ_t c_t(a_t, μ_t)  +  κ_rate · Σ_t |r_t − r_{t−1}|  +  κ_switch · #{t : a_t ≠ a_{t−1}}

with μ_t = μ_{t−1} + r_t (cycles), r_t within the activity's cadence range (from the training cycles of
similar leg-normalised speed). Phases are states on a fine grid (``resolution`` per cycle) with the
table interpolated periodically between its K samples. Because both activities' cycles start at the left
heel strike (:mod:`tracking.cycles`), a switch keeps the phase and changes the rate: walk ↔ run
transitions are found where they happen, and a steady motion is one activity at a near-constant rate.
The whole sequence votes for the phase, so the left/right ambiguity (μ vs μ + ½) is settled by every
frame together, not by the first one. Costs: A·K·T evaluations of Eq. 4 on a small point subset.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from tracking.body import BodyModel
from tracking.motion_model import MotionModel
from tracking.parallel import FramePool, join_blocks, split_frames
from tracking.subsets import subsample


@dataclass(frozen=True)
class PhasePath:
    """Result of :func:`best_phase_path`: phases (T,) unwrapped cycles, activity index (T,) into the
    activities given, rate (T,) cycles per frame, cost of the path."""

    phases: np.ndarray
    activity: np.ndarray
    rate: np.ndarray
    cost: float


def phase_cost_table(body: BodyModel, model: MotionModel, clouds: list[np.ndarray], global_poses: np.ndarray,
                     lost: np.ndarray, coefficients: list[np.ndarray], n_phases: int, max_distance_m: float,
                     pool: FramePool | None = None, max_points: int | None = None, seed: int = 0) -> np.ndarray:
    """c[a, t, k] (A, T, K): frame t's cost with the pose Θ(k/K, α_a) at G_t; NaN for lost frames.

    clouds: T × (N_t, 3) (a small subset is enough: ``max_points`` per frame, seeded by ``seed`` and the
    frame, when given); coefficients: one α (m,) per activity; ``pool``: the frames shared out between
    processes (:mod:`tracking.parallel`; the same table without; clouds shared there are not copied).
    """
    t_count, n_act = len(clouds), len(coefficients)
    phases = np.arange(n_phases) / n_phases
    angles = np.stack([model.joint_angles(model.theta(phases, alpha), body.skeleton)
                       for alpha in coefficients])  # (A, K, J, 3)
    table = np.full((n_act, t_count, n_phases), np.nan)
    seen = np.flatnonzero(~lost)
    pool = pool or FramePool(workers=0)
    weights = [min(len(clouds[t]), max_points or len(clouds[t])) for t in seen]
    blocks = pool.run_blocks(_cost_table_block, [slice(seen[b][0], seen[b][-1] + 1)
                                                 for b in split_frames(weights, pool.parts)],
                             body, angles, np.asarray(global_poses), lost, clouds, max_distance_m, max_points, seed)
    if blocks:
        table[:, seen] = join_blocks(blocks).transpose(1, 0, 2)
    return table


def _cost_table_block(frames: slice, body: BodyModel, angles: np.ndarray, global_poses: np.ndarray,
                      lost: np.ndarray, clouds: list[np.ndarray], max_distance_m: float, max_points: int | None,
                      seed: int) -> np.ndarray:
    """:func:`phase_cost_table` of the frames seen in a block, (seen frames, A, K): the body posed once per
    phase, each cloud moved into the root's frame once (:meth:`BodyModel.attached_cost_table`)."""
    seen = np.arange(frames.start, frames.stop)[~lost[frames]]
    small = [clouds[t] for t in seen]
    if max_points is not None:
        small = subsample(small, max_points, seed, seen)
    return np.stack([body.attached_cost_table(global_poses[seen], angles_a, small, max_distance_m)
                     for angles_a in angles], axis=1)


def _interpolate_periodic(table: np.ndarray, resolution: int) -> np.ndarray:
    """(..., K) samples of a periodic function → (..., resolution) by linear interpolation."""
    k = table.shape[-1]
    x = np.arange(resolution) * k / resolution
    lo = np.floor(x).astype(int) % k
    hi = (lo + 1) % k
    w = x - np.floor(x)
    return table[..., lo] * (1 - w) + table[..., hi] * w


def best_phase_path(table: np.ndarray, rate_ranges: list[tuple[float, float]], *, resolution: int = 128,
                    rate_penalty: float, switch_penalty: float, first_phase: float | None = None) -> PhasePath:
    """Viterbi over (activity, phase, rate) states (module docstring).

    table (A, T, K) frame costs (NaN rows = no evidence); rate_ranges: per activity the (min, max) phase
    advance per frame (cycles); rate_penalty per fine bin of rate change (cost units); switch_penalty per
    change of activity; first_phase: μ_1 forced (cycles) if given.
    """
    n_act, t_count, _ = table.shape
    n = resolution
    cost = np.nan_to_num(_interpolate_periodic(table, n), nan=0.0)  # (A, T, N)
    rates = [np.arange(max(1, int(np.floor(lo * n))), max(1, int(np.ceil(hi * n))) + 1) for lo, hi in rate_ranges]
    n_rate = max(len(r) for r in rates)
    rate_of = np.zeros((n_act, n_rate), dtype=int)
    valid = np.zeros((n_act, n_rate), dtype=bool)
    for a, r in enumerate(rates):
        rate_of[a, : len(r)] = r
        valid[a, : len(r)] = True
    inf = np.inf
    d = np.where(valid[:, :, None], cost[:, None, 0, :], inf)  # (A, R, N)
    if first_phase is not None:
        start = int(round((first_phase % 1.0) * n)) % n
        allowed = np.full(n, inf)
        allowed[start] = 0.0
        d = d + allowed
    # predecessor (activity, rate index, phase bin) of every state: int16 keeps long sequences cheap
    back = np.zeros((t_count, n_act, n_rate, n, 3), dtype=np.int16)
    phase_index = np.arange(n)
    for t in range(1, t_count):
        new = np.full((n_act, n_rate, n), inf)
        arg = np.zeros((n_act, n_rate, n, 3), dtype=np.int16)
        best_any = d.min(axis=1)                    # (A, N): best over rates, per activity
        best_any_r = d.argmin(axis=1)
        for a in range(n_act):
            for ri in np.flatnonzero(valid[a]):
                r = rate_of[a, ri]
                # same activity: rate index within ±1
                cands, sources = [], []
                for dr in (-1, 0, 1):
                    rj = ri + dr
                    if 0 <= rj < n_rate and valid[a, rj]:
                        cands.append(d[a, rj] + rate_penalty * abs(rate_of[a, rj] - r))
                        sources.append((a, rj))
                for b in range(n_act):
                    if b != a:
                        cands.append(best_any[b] + switch_penalty)
                        sources.append((b, -1))
                stack = np.stack(cands)                 # (S, N) over previous phase n'
                pick = stack.argmin(axis=0)
                prev_best = stack[pick, phase_index]
                src_a = np.array([s[0] for s in sources])[pick]
                src_r = np.array([s[1] for s in sources])[pick]
                src_r = np.where(src_r < 0, best_any_r[src_a, phase_index], src_r)
                # arriving at phase n from n' = n − r
                target = (phase_index + r) % n
                new[a, ri, target] = prev_best + cost[a, t, target]
                arg[a, ri, target, 0] = src_a
                arg[a, ri, target, 1] = src_r
                arg[a, ri, target, 2] = phase_index
        d = new
        back[t] = arg
    a, ri, k = np.unravel_index(int(np.argmin(d)), d.shape)
    total = float(d[a, ri, k])
    acts = np.zeros(t_count, dtype=int)
    bins = np.zeros(t_count, dtype=int)
    rate = np.zeros(t_count)
    for t in range(t_count - 1, -1, -1):
        acts[t], bins[t], rate[t] = a, k, rate_of[a, ri] / n
        if t:
            a, ri, k = back[t, a, ri, k]
    steps = np.diff(bins) % n
    phases = (bins[0] + np.concatenate([[0], np.cumsum(steps)])) / n
    rate[0] = rate[1] if t_count > 1 else rate[0]
    if first_phase is not None:   # the grid holds it to half a bin: start exactly there
        phases = phases + (first_phase - phases[0])
    return PhasePath(phases=phases, activity=acts, rate=rate, cost=total)

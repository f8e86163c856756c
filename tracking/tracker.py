"""The deterministic tracker of §4: initialisation, recursive global pose, batch fit of Eq. 7.

Steps (:func:`track_sequence`):

1. **Initialisation without a hand** (:func:`initialise`). Stature from the clouds (ground at z = 0) →
   the generic skeleton's scale; root position per frame from the cloud's median; heading from the
   cloud's motion about each frame (the person faces where they go; a curved course is followed) — or,
   when the root stays in place
   (a treadmill: :func:`_in_place`), by a search over headings of each one's best fit
   (:func:`_search_heading`), the speed then no cue to the activity; phases μ_t and the activity of
   every frame by a dynamic programme over (activity, phase, cadence) scored by every frame against the
   activities' mean styles (:mod:`tracking.phase_search`; the paper placed frame 1 by hand and
   interpolated μ linearly between hand-set ends); the root's depth behind the visible surface.
2. **Recursive global pose** (§4): G_t fitted by Levenberg–Marquardt with Θ(μ_t) held, started from
   the neighbouring frame's fit: forward from the first frame over the first half of the sequence and
   backward from the last over the second half (the two halves run side by side,
   :mod:`tracking.parallel`); then the phase search again with the fitted G_t.
3. **Batch fit** of Eq. 7 over all frames: steady style (one α, Eq. 8; when the activity changes, a
   variable pass instead in the variable style, none in the steady); then the person's segment lengths are
   fitted with twelve frames' leg poses free near that fit's (:mod:`tracking.proportions`); then the steady
   fit repeated
   (``style="steady"``) or one α per window of frames (Eq. 10, ``style="variable"``) started from the
   previous solution. Both refine G_t and μ_t;
   each window's α is pulled towards its activity's mean style, and smoothly to its neighbours' except
   across a change of activity found by the phase search (a run → walk transition must not be dragged
   into the longer activity's style); each frame's activity is read from α (LDA,
   :meth:`MotionModel.classify`) taken linearly between the windows' centres; points are re-attached
   (Eq. 3) after
   every accepted step. Long sequences are fitted in overlapping chunks, so memory and time grow
   linearly with length.
4. **Refinement** of every angle about Θ(μ_t, α_t), coupled between neighbouring frames
   (:func:`refine_frames`).

Steps 2–3 use a body whose field is softened when the clouds are noisy (``TrackerOptions.range_noise_m``,
:func:`field_sharpness_for`); step 1's searches and step 4 the shape's own sharp field. Given camera 0's
outline rays (``TrackerOptions.outline_rays``), the batch fits and the proportions fit of step 3 and the
refinement keep the body grazing them (:mod:`tracking.frame_terms`, :class:`Outlines`): the lateral cue
the range noise lacks. Given the viewpoint, the same fits measure each cloud point along its line of sight
from it (``TrackerOptions.residual_along_sight``, :func:`sight_origin_of`; :mod:`tracking.body`, "Residual
along the line of sight"), where the stereo's range noise lies, so that the noise does not draw the body
towards the camera; step 1 and the recursive pose keep f − C. The batch fits and the refinement also weigh
each frame's points by (r̄/r_t)², its cloud's range r_t from the viewpoint against their mean
(``TrackerOptions.range_weight_power``, :func:`range_weights`): the range noise grows as r². Given the
range noise as well, they charge the root's second difference along the line of sight in proportion to
each frame's noise variance (:func:`frame_range_noise`, ``PriorWeights.sight_acceleration``), where the
stereo's patchy range error makes a far person's root wander.

The no-motion-model baseline (§4.1, :func:`track_without_model`) fits each frame separately over G_t
and every joint angle, started from the previous frame's result.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable
from dataclasses import dataclass, field, replace

import numpy as np
from threadpoolctl import threadpool_limits

from stereo.errors import InputError
from tracking.body import BodyModel, BodyShape, FramePoints, fit_sight_bias
from tracking.frame_terms import Outlines, SequenceSlice
from tracking.hinges import Hinge, model_hinges
from tracking.motion_model import MotionModel
from tracking.parallel import FramePool, LocalOnly
from tracking.phase_search import PhasePath, best_phase_path, phase_cost_table
from tracking.problem import (
    FramePoseProblem,
    GlobalPoseProblem,
    PriorWeights,
    SequenceProblem,
    SequenceRefineProblem,
)
from tracking.proportions import fit_proportions
from tracking.skeleton import Skeleton, forward_kinematics, generic_skeleton
from tracking.solver import levenberg_marquardt
from tracking.subsets import subsample

log = logging.getLogger(__name__)

# progress(stage, done, total): called as each stage advances (frames done of the stage's frames), so a
# caller can show it; the tracker itself prints nothing
ProgressCallback = Callable[[str, int, int], None]


def _no_progress(stage: str, done: int, total: int) -> None:
    return None

PROPORTION_POINTS = 1000  # points a frame for the segment-length fit (12 frames, a few shape parameters)
RECURSIVE_POINTS = 800    # points a frame for the recursive global pose (it only starts the batch fit)
REFINE_FTOL = 5e-4        # the refinement stops below this relative decrease a step (its last steps gain ~0.03 %)
PHASE_POINTS = 200     # points a frame for the phase search
PHASE_SAMPLES = 24     # phases per cycle in the phase search's cost table
SPEED_SCALE = 0.5      # leg-normalised speed (1/s) outside an activity's range that costs one table spread


@dataclass(frozen=True)
class TrackerOptions:
    """Settings of the tracker. Lengths in metres, angles in radians, rates in Hz."""

    style: str = "variable"                # "steady" (Eq. 8) or "variable" (Eq. 10)
    use_motion_model: bool = True          # False: the §4.1 per-frame baseline
    # frames per α block in the variable style. 2 rather than 3: over nine sequences × three seeds, mean lower-
    # body MPJPE 33.3 → 33.1 mm, knee 6.5 → 6.3°, and the transitions switch activity at frames 14 and 10
    # (truth 12 and 10) instead of 15 and 9; 1 frame: 33.2 mm, the walk → run 48 mm
    window_frames: int = 2
    max_iterations: int = 15
    max_distance_m: float = 0.1            # attachment outlier distance (Eq. 3)
    # points per frame kept for fitting (random subset, seeded). 1500 was tried (session 8): over the nine
    # benchmark sequences × two seeds about the same (23.4 → 23.3 mm, knee 4.12 → 3.98°) at 26 % less CPU time,
    # but on the robustness sweep's hard captures much worse: the capsule body 20.8 → 29.3 mm (knee 4.8 → 8.9°),
    # the treadmill without background/ 30.8 → 42.6, JPEG quality 40 17.4 → 21.4
    max_points: int = 3000
    min_points: int = 60                   # fewer → the frame is "lost"
    init_phase: float | None = None        # μ_1 override
    heading: float | None = None           # heading override (radians, 0 = walking towards −Y)
    height_m: float | None = None          # stature override
    skeleton: Skeleton | None = None       # a known subject's skeleton instead of the scaled generic one
    viewpoint: tuple[float, float, float] | None = None  # the sensor's position (world m), if known
    fit_proportions: bool = True           # fit segment lengths to the sequence (tracking.proportions)
    refine_stiffness: float = 0.1          # final refinement of all angles about Θ(μ_t, α_t); 0 = off
    refine_smoothness: float = 0.5         # … and of the corrections θ_t − Θ_t between neighbouring frames
    # … and of the hinge joints' corrections (the knees, tracking.hinges): their flexion changes fastest in a
    # gait cycle, and so do the motion model's errors in it. Nine sequences × seeds 0, 1 (session 14): mean
    # lower-body MPJPE 17.61 / 17.11 → 17.53 / 16.99 mm, knee 3.21 / 3.28 → 3.00 / 3.11° (the treadmill's knee
    # 3.10 / 2.90 → 3.00 / 2.68°, the capsule walk's 3.23 / 3.18 → 2.99 / 3.13°); the robustness sweep 13.56 →
    # 13.35 mm, knee 2.58 → 2.19°, 34 rows better, 5 worse. 0.1: 17.56 mm, knee 3.11°; 0: 17.50 mm, 3.17°; 0.35:
    # 17.49 mm, 3.08° (seed 0); all DOFs at 0.25: 17.99 mm, 3.04°, at 1: 17.94 mm, 3.66°. The hinges are found
    # only while hinge_weight > 0 (_hinges), so hinge_weight 0 ties the knees at refine_smoothness too
    refine_hinge_smoothness: float = 0.25
    # … and the refinement's pull (per radian off the axis) keeping the knees turning about their axis
    # (tracking.hinges); 0 = off, also in the proportions fit (which holds its free poses there at its own
    # weight, tracking.proportions). Without it the corrections turned the knees 2–5° RMS off their axis. Nine
    # sequences × seeds 0, 1 (session 13, the refinement's rows alone): mean lower-body MPJPE 18.41 / 17.84 →
    # 18.30 / 17.56 mm, knee 3.47 / 3.51 → 3.24 / 3.29° (the sample run's knee 4.28 / 4.19 → 3.82 / 3.80°, 09_05
    # 3.16 / 3.20 → 2.64 / 2.60°); the robustness sweep 14.25 → 14.07 mm, knee 2.75 → 2.64° (26 rows better, 6
    # worse). A prototype at 1: 18.20 / 17.65 mm, knee 3.26 / 3.34°; at 10: 18.32 mm, knee 3.31° (seed 0; the
    # walk → run 6.05°)
    hinge_weight: float = 3.0
    chunk_frames: int = 40                 # batch fit in chunks of this many frames (with overlap)
    chunk_overlap: int = 8
    divergence_m: float = 0.03             # RMS point-to-skin distance above which a frame is flagged
    min_inlier_ratio: float = 0.5          # attached/used below which a frame is flagged
    seed: int = 0
    priors: PriorWeights = field(default_factory=PriorWeights)
    # per frame, the weight of its points in the batch fit and the refinement (e.g. < 1 where the person is
    # partly out of view, so the priors carry the frame); None: all 1
    frame_weights: tuple[float, ...] | None = None
    # worker processes besides this one for the per-frame work (tracking.parallel); None: the cores less one,
    # 0: all in this process. The results do not depend on it.
    workers: int | None = None
    # the range noise σ (m) of the person's points, when known (the stereo's, from the rig and the distance):
    # the body's field is softened for noisy clouds (field_sharpness_for); None: the shape's own sharpness
    range_noise_m: float | None = None
    # per frame, unit world directions (K_t, 3) from ``viewpoint`` (camera 0's centre) through the outline of the
    # person's foreground in camera 0 (app.pipeline.compute_clouds): rays that graze the skin, held by the batch
    # fits, the proportions fit and the refinement (tracking.frame_terms, Outlines); None: the clouds alone
    outline_rays: tuple[np.ndarray, ...] | None = None
    # the clouds' residuals in the batch fits, the proportions fit and the refinement measured along each point's
    # line of sight from ``viewpoint`` (where the stereo measured its range, and its noise lies): unbiased where
    # the distance to the skin is not (tracking.body, "Residual along the line of sight"); needs the viewpoint
    residual_along_sight: bool = True
    # each frame's points in the batch fits and the refinement weighted by (r̄/r_t)^p, r_t the median range of its
    # cloud from ``viewpoint`` and r̄ their mean (range_weights; times ``frame_weights``); 0: off, as without
    # the viewpoint. Stereo's range noise grows as r², so a far frame's points say less. p = 2, nine sequences ×
    # seeds 0, 1: mean lower-body MPJPE 20.86 / 20.87 → 20.22 / 20.79 mm, knee 3.82 / 3.86 → 3.72 / 3.83° (the
    # sample run 24.8 / 24.8 → 23.4 / 24.6, walk → run 33.1 / 32.3 → 31.5 / 31.8); walking towards the camera
    # (robustness) 21.6 → 21.0; p = 4 (the variances' own ratio) 20.88 on average. Held within [1/4, 4] of their
    # mean (RANGE_WEIGHT_SPAN)
    range_weight_power: float = 2.0
    # the clouds' range bias by the skin's obliquity to the line of sight, found from the batch fit's residuals
    # along the sight (sight_bias_of) and taken out in the refinement (BodyModel.sight_bias); needs the viewpoint
    # and residual_along_sight. Nine sequences × seeds 0, 1 (session 14): mean lower-body MPJPE 17.90 / 17.56 →
    # 17.61 / 17.11 mm, knee 3.19 / 3.28 → 3.21 / 3.28° (the treadmill 15.0 / 14.1 → 13.0 / 12.8 mm, knee 3.36 /
    # 3.06 → 3.10 / 2.90°); the robustness sweep 13.99 → 13.56 mm, knee 2.60 → 2.58°, 32 rows better, 5 worse
    # (JPEG 40 16.6 → 17.2 mm). Found after the steady pass and taken out from the proportions fit on, it was
    # smaller (the treadmill's +8 mm at cos 0.35 against +17) and gave 17.91 / 17.21 mm
    range_bias_by_obliquity: bool = True


@dataclass(frozen=True)
class Track:
    """A tracked sequence. T frames, J joints, m coefficients.

    times_s (T,); global_poses (T, 6) (tx, ty, tz m; θx, θy, θz rad); phases (T,) μ_t (unwrapped, cycles);
    coefficients (T, m) α per frame; activity (T,) "walk"/"run"; joint_angles (T, J, 3) rad;
    joint_positions (T, J, 3) world metres; residual_rms (T,) RMS point-to-skin distance (m, from f − C) over
    attached points;
    points_used (T,), points_attached (T,); flags: per frame a tuple of flag words ("lost", "diverged").
    """

    skeleton: Skeleton
    times_s: np.ndarray
    global_poses: np.ndarray
    phases: np.ndarray
    coefficients: np.ndarray
    activity: tuple[str, ...]
    joint_angles: np.ndarray
    joint_positions: np.ndarray
    residual_rms: np.ndarray
    points_used: np.ndarray
    points_attached: np.ndarray
    flags: tuple[tuple[str, ...], ...]
    method: str
    iterations: dict[str, int]
    timings_s: dict[str, float]
    settings: dict[str, object]

    @property
    def n_frames(self) -> int:
        return len(self.times_s)


@dataclass(frozen=True)
class Initialisation:
    """Result of :func:`initialise`: scaled skeleton, per-frame G_t, μ_t, the style α_t (T, m) (the mean
    style of each frame's activity), the most frequent activity, the median gait frequency and the lost
    frames."""

    skeleton: Skeleton
    height_m: float
    global_poses: np.ndarray
    phases: np.ndarray
    coefficients: np.ndarray
    activity: str
    frequency_hz: float
    lost: np.ndarray
    in_place: bool = False    # the root barely moves (a treadmill): heading searched, speed says nothing


def estimate_stature(clouds: list[np.ndarray], lost: np.ndarray) -> float:
    """Stature (m) from the clouds: median over frames of the 99th percentile of z (ground at z = 0)."""
    tops = [np.percentile(c[:, 2], 99.0) for c, bad in zip(clouds, lost, strict=True) if not bad]
    return float(np.median(tops))


def _track_velocity(centres: np.ndarray, valid: np.ndarray, fps: float) -> np.ndarray:
    """(2,) velocity (m/s) of a straight-line fit of the root track (T, 2) over its valid frames (0 if
    fewer than two)."""
    t = np.flatnonzero(valid)
    if len(t) < 2:
        return np.zeros(2)
    a = np.vstack([t / fps, np.ones(len(t))]).T
    return np.linalg.lstsq(a, centres[t], rcond=None)[0][0]


def heading_from_track(centres: np.ndarray, valid: np.ndarray, fps: float) -> tuple[float, float]:
    """Heading (rad, 0 = facing −Y) and speed (m/s) from a straight-line fit of the root track (T, 2)."""
    velocity = _track_velocity(centres, valid, fps)
    speed = float(np.linalg.norm(velocity))
    if speed < 1e-6:
        return 0.0, 0.0
    return float(np.arctan2(velocity[1], velocity[0]) + np.pi / 2), speed


def _stature_ratio(body: BodyModel) -> tuple[float, float]:
    """(skin height / skeleton rest height, root height above the soles / skin height) at rest."""
    mesh = body.skin_mesh(np.zeros(6), np.zeros((body.skeleton.n_joints, 3)), voxel_m=0.02)
    z = mesh.vertices[:, 2]
    return float((z.max() - z.min()) / body.skeleton.rest_height()), float(-z.min() / (z.max() - z.min()))


def _frequency_prior(model: MotionModel, activity: str, speed: float, leg_length: float) -> float:
    """Gait frequency (Hz) of the training cycles of ``activity`` whose leg-normalised speed is nearest."""
    sel = np.array([a == activity for a in model.cycle_activity])
    if not np.any(sel):
        sel = np.ones(len(model.cycle_activity), dtype=bool)
    norm_speed = model.cycle_speed_mps[sel] / model.cycle_leg_length_m[sel]
    duration = model.cycle_duration_s[sel]
    order = np.argsort(np.abs(norm_speed - speed / leg_length))[: max(3, len(duration) // 5)]
    return float(1.0 / np.median(duration[order]))


def initialise(clouds: list[np.ndarray], fps: float, model: MotionModel, options: TrackerOptions,
               body_factory=BodyModel, pool: FramePool | None = None) -> Initialisation:
    """Initial skeleton, global poses, phases and style from the clouds alone (step 1 of the module doc);
    the phase searches' frames shared out in ``pool``."""
    t_count = len(clouds)
    lost = np.array([len(c) < options.min_points for c in clouds])
    if np.all(lost):
        raise ValueError("no frame has enough points to track")
    generic = options.skeleton or generic_skeleton()
    ratio, root_fraction = _stature_ratio(body_factory(generic))
    if options.skeleton is not None:
        skeleton = options.skeleton
        height = ratio * skeleton.rest_height()
    else:
        height = options.height_m or estimate_stature(clouds, lost)
        skeleton = generic_skeleton(height / ratio)
    body = body_factory(skeleton)
    centres = np.array([np.median(c[:, :2], axis=0) if not bad else [np.nan, np.nan]
                        for c, bad in zip(clouds, lost, strict=True)])
    centres = _fill_missing(centres, ~lost)
    heading, speed = heading_from_track(centres, ~lost, fps)
    in_place = _in_place(model, speed, _leg_length(skeleton))
    root_z = root_fraction * height
    g = np.zeros((t_count, 6))
    g[:, :2] = centres
    g[:, 2] = root_z
    if options.heading is not None:
        g[:, 5] = heading = options.heading
    elif in_place:
        g[:, 5] = heading = _search_heading(body, model, clouds, g, lost, options, pool=pool)
    else:
        g[:, 5] = local_headings(centres, ~lost, fps, heading)
    if in_place:
        speed = None
    path = _search_phases(body, model, clouds, g, centres, lost, fps, speed, options, pool)
    activities = model.activities or ("walk",)
    alpha = np.array([_activity_mean(model, activities[a]) for a in path.activity])
    if options.viewpoint is not None:
        g = _search_depth(body, model, clouds, g, lost, path.phases, alpha, np.asarray(options.viewpoint, dtype=float),
                          height, options)
        path = _search_phases(body, model, clouds, g, centres, lost, fps, speed, options, pool)  # at the new depth
        alpha = np.array([_activity_mean(model, activities[a]) for a in path.activity])
    counts = np.bincount(path.activity, minlength=len(activities))
    activity = activities[int(np.argmax(counts))]
    frequency = float(np.median(path.rate)) * fps
    log.info("initial phase %.2f, frequency %.2f Hz, activity %s, heading %.2f rad%s, stature %.2f m",
             path.phases[0] % 1.0, frequency, activity, heading, " (in place: searched)" if in_place else "", height)
    return Initialisation(skeleton=skeleton, height_m=height, global_poses=g, phases=path.phases,
                          coefficients=alpha, activity=activity, frequency_hz=frequency, lost=lost,
                          in_place=in_place)


IN_PLACE_FRACTION = 0.25   # a track slower than this fraction of the slowest training gaits is "in place"
HEADINGS = 12              # headings tried (evenly over the circle) when the person stays in place


def _in_place(model: MotionModel, speed: float, leg_length_m: float) -> bool:
    """Whether the root's overall speed (m/s) is below ``IN_PLACE_FRACTION`` of the 10th-percentile
    leg-normalised speed of the slowest activity's training cycles: a treadmill, or walking on the spot,
    where the track's direction says nothing of the heading and its speed nothing of the activity."""
    slowest = min(lo for lo, _ in _speed_ranges(model, model.activities or ("walk",), leg_length_m))
    return speed / leg_length_m < IN_PLACE_FRACTION * slowest


def _search_heading(body: BodyModel, model: MotionModel, clouds: list[np.ndarray], g: np.ndarray, lost: np.ndarray,
                    options: TrackerOptions, frames: int = 12, n_phases: int = 16, pool: FramePool | None = None
                    ) -> float:
    """The heading (rad) whose best phase and activity fit up to ``frames`` evenly spread frames best:
    Σ_t min_(a, μ) F_t at ``HEADINGS`` headings, then ±10° and ±20° about the best (the recursive global
    pose refines it further). All headings of a round are scored in one cost table (``pool``: its rows
    shared out between processes)."""
    seen = np.flatnonzero(~lost)
    pick = seen[np.unique(np.linspace(0, len(seen) - 1, min(frames, len(seen))).astype(int))]
    small = subsample([clouds[t] for t in pick], PHASE_POINTS, options.seed + 3)
    means = [_activity_mean(model, a) for a in model.activities or ("walk",)]

    def scores(headings: np.ndarray) -> np.ndarray:
        gh = np.tile(g[pick], (len(headings), 1))
        gh[:, 5] = np.repeat(headings, len(pick))
        table = phase_cost_table(body, model, small * len(headings), gh, np.zeros(len(gh), dtype=bool), means,
                                 n_phases, 2 * options.max_distance_m, pool)
        return table.min(axis=(0, 2)).reshape(len(headings), len(pick)).sum(axis=1)

    coarse = np.arange(HEADINGS) * 2 * np.pi / HEADINGS
    best = float(coarse[int(np.argmin(scores(coarse)))])
    candidates = best + np.radians([0.0, -20.0, -10.0, 10.0, 20.0])
    return float(np.angle(np.exp(1j * candidates[int(np.argmin(scores(candidates)))])))


def _search_phases(body: BodyModel, model: MotionModel, clouds: list[np.ndarray], g: np.ndarray,
                   centres: np.ndarray, lost: np.ndarray, fps: float, speed: float | None, options: TrackerOptions,
                   pool: FramePool | None = None) -> PhasePath:
    """Phases μ_t and activity per frame (:mod:`tracking.phase_search`) from every frame's cost against
    each activity's mean style at ``PHASE_SAMPLES`` phases (200 points a frame, G_t from the cloud), the
    cadence range of training cycles of similar leg-normalised speed (−25 % … +35 %), and the local
    walking speed as a cue to the activity (its leg-normalised value against the activity's training
    cycles, before and after each frame apart, :func:`_local_velocity`'s ``side``). ``speed`` None (in
    place): no speed cue, and each activity's whole training cadence range."""
    activities = model.activities or ("walk",)
    leg = _leg_length(body.skeleton)
    table = phase_cost_table(body, model, clouds, g, lost, [_activity_mean(model, a) for a in activities],
                             PHASE_SAMPLES, 2 * options.max_distance_m, pool,
                             max_points=PHASE_POINTS, seed=options.seed + 1)
    seen = table[:, ~lost]
    spread = float(np.median(seen.max(axis=2) - seen.min(axis=2))) if seen.size else 1.0
    if speed is None:
        rates = [(0.85 * lo / fps, 1.15 * hi / fps) for lo, hi in (_cadence_range(model, a) for a in activities)]
    else:
        # the speed before and after each frame apart (each over the half-window on its side): the frame pays for
        # an activity only if its speed on both sides is outside that activity's range, so a centred window
        # straddling a walk ↔ run change does not hold the old activity past it
        sides = [_local_speed(centres, ~lost, fps, side=side) / leg for side in (-1, 1)]
        ranges = _speed_ranges(model, activities, leg)
        for a, (lo, hi) in enumerate(ranges):
            outside = np.min([np.maximum(0.0, np.maximum(lo - v, v - hi)) for v in sides], axis=0) / SPEED_SCALE
            table[a] += spread * outside[:, None] ** 2
        rates = [(0.75 * f / fps, 1.35 * f / fps)
                 for f in (_frequency_prior(model, a, speed, leg) for a in activities)]
    return best_phase_path(table, rates, rate_penalty=0.05 * spread, switch_penalty=2.0 * spread,
                           first_phase=options.init_phase)


def _cadence_range(model: MotionModel, activity: str) -> tuple[float, float]:
    """(lowest, highest) gait frequency (Hz) of the training cycles of ``activity`` (all cycles if none)."""
    sel = np.array([a == activity for a in model.cycle_activity])
    frequency = 1.0 / model.cycle_duration_s[sel if np.any(sel) else slice(None)]
    return float(frequency.min()), float(frequency.max())


def _local_velocity(centres: np.ndarray, valid: np.ndarray, fps: float, half_window_s: float = 0.5,
                    side: int = 0) -> np.ndarray:
    """(T, 2) horizontal velocity (m/s) of the root track (T, 2): :func:`_track_velocity` over
    ±``half_window_s`` (at least ±2 frames) about each frame; ``side`` −1 or +1: over the half-window
    before or after the frame only (the frame included; the whole window where that side holds fewer than
    two valid frames, as at the ends of the sequence)."""
    t_count = len(centres)
    half = max(2, int(round(half_window_s * fps)))
    before, after = (half if side <= 0 else 0), (half if side >= 0 else 0)
    windows = [slice(max(0, t - before), min(t_count, t + after + 1)) for t in range(t_count)]
    windows = [w if np.count_nonzero(valid[w]) >= 2 else slice(max(0, t - half), min(t_count, t + half + 1))
               for t, w in enumerate(windows)]
    return np.array([_track_velocity(centres[w], valid[w], fps) for w in windows]).reshape(t_count, 2)


def _local_speed(centres: np.ndarray, valid: np.ndarray, fps: float, half_window_s: float = 0.5,
                 side: int = 0) -> np.ndarray:
    """(T,) horizontal speed (m/s) of the root track (T, 2), from :func:`_local_velocity`."""
    return np.linalg.norm(_local_velocity(centres, valid, fps, half_window_s, side), axis=1)


def local_headings(centres: np.ndarray, valid: np.ndarray, fps: float, heading: float) -> np.ndarray:
    """(T,) heading (rad, 0 = facing −Y) of each frame from its local direction of travel
    (:func:`_local_velocity`), so a curved course is followed; unwrapped about ``heading`` (the whole
    track's), and ``heading`` itself where the person barely moves (under 0.2 m/s)."""
    velocity = _local_velocity(centres, valid, fps)
    moving = np.linalg.norm(velocity, axis=1) > 0.2
    if not np.any(moving):
        return np.full(len(centres), heading)
    local = np.arctan2(velocity[:, 1], velocity[:, 0]) + np.pi / 2
    local = heading + np.angle(np.exp(1j * (local - heading)))   # nearest turn to the overall heading
    t = np.arange(len(centres))
    return np.interp(t, t[moving], np.unwrap(local[moving]))


def _speed_ranges(model: MotionModel, activities: tuple[str, ...], leg_length_m: float
                  ) -> list[tuple[float, float]]:
    """Per activity, the leg-normalised speeds (1/s) that do not count against it: the 10th–90th percentile
    of its training cycles, widened so that activities ordered by speed meet without a gap — where there is
    one (walks end near 2.2/s, runs start near 3.3/s), at the speed of the walk–run transition, Froude
    number v²/(g·L) = 0.5 (Alexander, "Optimization and gaits in the locomotion of vertebrates", 1989),
    clipped into the gap."""
    out = []
    for activity in activities:
        sel = np.array([a == activity for a in model.cycle_activity])
        if not np.any(sel):
            out.append([0.0, np.inf])
            continue
        v = model.cycle_speed_mps[sel] / model.cycle_leg_length_m[sel]
        out.append([float(np.percentile(v, 10)), float(np.percentile(v, 90))])
    transition = float(np.sqrt(0.5 * 9.81 * leg_length_m) / leg_length_m)
    order = np.argsort([lo for lo, _ in out])
    for slower, faster in zip(order[:-1], order[1:], strict=True):
        if out[slower][1] < out[faster][0]:
            meet = float(np.clip(transition, out[slower][1], out[faster][0]))
            out[slower][1], out[faster][0] = meet, meet
    return [(lo, hi) for lo, hi in out]


def _search_depth(body: BodyModel, model: MotionModel, clouds: list[np.ndarray], g: np.ndarray, lost: np.ndarray,
                  phases: np.ndarray, alpha: np.ndarray, viewpoint: np.ndarray, height: float,
                  options: TrackerOptions) -> np.ndarray:
    """Push the root away from the sensor by the depth that fits best.

    A stereo cloud only holds the surface facing the cameras, so its median lies in front of the root by
    about half the body's depth. The offset is chosen among 0 … 0.2·stature along each frame's horizontal
    line of sight, by Σ_t F_t over a few frames with the initial pose.
    """
    sight = g[:, :2] - viewpoint[:2]
    sight /= np.maximum(np.linalg.norm(sight, axis=1, keepdims=True), 1e-9)
    frames = np.flatnonzero(~lost)[:12]
    small = subsample([clouds[t] for t in frames], 400, options.seed + 2)
    alpha = np.asarray(alpha, dtype=float)
    angles = model.joint_angles(model.theta(phases[frames], alpha[frames] if alpha.ndim == 2 else alpha),
                                body.skeleton)
    offsets = np.linspace(0.0, 0.2, 9) * height
    trial = np.tile(g[frames], (len(offsets), 1))  # every offset × frame in one evaluation
    trial[:, :2] += np.repeat(offsets, len(frames))[:, None] * np.tile(sight[frames], (len(offsets), 1))
    costs, _ = body.attached_costs(trial, np.tile(angles, (len(offsets), 1, 1)), small * len(offsets),
                                   2 * options.max_distance_m)
    best = float(offsets[int(np.argmin(costs.reshape(len(offsets), len(frames)).sum(axis=1)))])
    out = g.copy()
    out[:, :2] += best * sight
    return out


def _leg_length(skeleton: Skeleton) -> float:
    return float(np.linalg.norm(skeleton.offsets[skeleton.index("LeftLeg")])
                 + np.linalg.norm(skeleton.offsets[skeleton.index("LeftFoot")]))


def _activity_mean(model: MotionModel, activity: str) -> np.ndarray:
    sel = np.array([a == activity for a in model.cycle_activity])
    if not np.any(sel):
        return np.zeros(model.n_components)
    return model.cycle_coefficients[sel].mean(axis=0)


def _fill_missing(values: np.ndarray, valid: np.ndarray) -> np.ndarray:
    """Linear interpolation (constant at the ends) of rows of ``values`` (T, k) where ``valid`` is False."""
    out = np.array(values, dtype=float)
    t = np.arange(len(values))
    good = np.flatnonzero(valid)
    for k in range(out.shape[1]):
        out[:, k] = np.interp(t, good, out[good, k])
    return out


def recursive_global_pose(body: BodyModel, model: MotionModel, clouds: list[np.ndarray], init: Initialisation,
                          options: TrackerOptions, progress: ProgressCallback = _no_progress,
                          stage: str = "global pose", pool: FramePool | None = None) -> tuple[np.ndarray, int]:
    """Step 2: G_t frame by frame with Θ(μ_t, α) held (§4), each frame started from its neighbour's fit:
    forward from the first frame over the first half, backward from the last frame over the second half
    (the halves run side by side in ``pool``, the result the same without it).

    Returns G (T, 6) and the most iterations any frame took."""
    theta = model.theta(init.phases, init.coefficients)
    angles = model.joint_angles(theta, body.skeleton)
    t_count = len(clouds)
    half = (t_count + 1) // 2
    halves = [slice(0, half), slice(half, t_count)] if t_count > 1 else [slice(0, t_count)]
    progress(stage, 0, t_count)

    def report(done: int, total: int) -> None:  # this process runs the first half; the other keeps pace
        progress(stage, min(round(done * t_count / max(total, 1)), t_count - 1), t_count)

    pool = pool or FramePool(workers=0)
    results = pool.run_blocks(_recursive_block, halves, body, clouds, angles, init.global_poses, init.lost,
                              options, LocalOnly(report))
    g = init.global_poses.copy()
    for block, (g_block, _) in zip(halves, results, strict=True):
        g[block] = g_block
    progress(stage, t_count, t_count)
    return g, max(its for _, its in results)


def _recursive_block(block: slice, body: BodyModel, clouds: list[np.ndarray], angles: np.ndarray,
                     global_poses: np.ndarray, lost: np.ndarray, options: TrackerOptions,
                     progress: Callable[[int, int], None] | None) -> tuple[np.ndarray, int]:
    """:func:`recursive_global_pose` over one block of frames (``RECURSIVE_POINTS`` of each cloud): forward
    from its first frame when the block starts the sequence, else backward from its last; G (len, 6) of the
    block and the most iterations. ``progress(done, total)`` after each frame (the workers get none: it
    would not reach the caller)."""
    frames = np.arange(block.start, block.stop)
    clouds = dict(zip(frames, subsample(clouds[block], RECURSIVE_POINTS, options.seed + 4, frames), strict=True))
    order = frames if block.start == 0 else frames[::-1]
    g = global_poses.copy()
    iterations = 0
    previous = None
    for done, t in enumerate(order, start=1):
        if lost[t]:
            if previous is not None:
                g[t, 2:] = previous[2:]
            continue
        start = g[t].copy()
        if previous is not None:
            start[2:] = previous[2:]
        problem = GlobalPoseProblem(body, clouds[t], angles[t], max_distance_m=options.max_distance_m)
        problem.reattach(start)
        result = levenberg_marquardt(problem.residuals, None, start, normal_equations=problem.normal_equations,
                                     max_iterations=options.max_iterations, on_accept=problem.reattach,
                                     merit=problem.merit)
        g[t] = result.x
        previous = result.x
        iterations = max(iterations, result.iterations)
        if progress is not None:
            progress(done, len(order))
    return g[block], iterations


def _windows(t_count: int, style: str, window_frames: int) -> np.ndarray:
    """α block of each frame: one for the steady style, else windows of ``window_frames`` frames."""
    if style == "steady":
        return np.zeros(t_count, dtype=int)
    return np.arange(t_count) // max(1, window_frames)


def batch_fit(body: BodyModel, model: MotionModel, clouds: list[np.ndarray], global_poses: np.ndarray,
              phases: np.ndarray, coefficients: np.ndarray, style: str, options: TrackerOptions,
              prior_coefficients: np.ndarray | None = None, frame_weights: np.ndarray | None = None,
              pool: FramePool | None = None, source: SequenceSlice | None = None, outlines: Outlines | None = None,
              sight_origin: np.ndarray | None = None, range_noise_m: np.ndarray | None = None
              ) -> tuple[np.ndarray, np.ndarray, np.ndarray, int]:
    """Step 3 over one chunk: minimise Eq. 7. coefficients: (m,) or (T, m) start; prior_coefficients (T, m):
    the style each frame's α is pulled towards (its activity's mean). Returns G, μ, α (T, m), iters.
    ``pool``: the frames' data terms evaluated in its processes too, each block's kept there
    (:class:`tracking.frame_terms.FrameBlocks`; ``source``: where in the shared sequence the chunk's clouds
    are); the result is the same without it. ``outlines``: the chunk's outline rays (:class:`Outlines`);
    ``sight_origin``: the clouds' residuals along the lines of sight from there (:func:`sight_origin_of`);
    ``range_noise_m`` (T,): the frames' range noise, for the prior along the lines of sight (PriorWeights)."""
    t_count = len(clouds)
    window = _windows(t_count, style, options.window_frames)
    means, breaks = None, None
    if prior_coefficients is not None:
        means = np.array([prior_coefficients[window == w].mean(axis=0) for w in range(int(window.max()) + 1)])
        # where the phase search changed activity, the style may jump: no smoothness across the change
        breaks = np.any(np.abs(np.diff(means, axis=0)) > 1e-9, axis=1)
    with SequenceProblem(body, model, clouds, window, priors=options.priors,
                         max_distance_m=options.max_distance_m, coefficient_means=means,
                         style_breaks=breaks, frame_weights=frame_weights, pool=pool, source=source,
                         outlines=outlines, sight_origin=sight_origin, range_noise_m=range_noise_m) as problem:
        coefficients = np.asarray(coefficients, dtype=float)
        if coefficients.ndim == 1:
            alpha_w = np.tile(coefficients, (problem.n_windows, 1))
        else:
            alpha_w = np.array([coefficients[window == w].mean(axis=0) for w in range(problem.n_windows)])
        x0 = problem.pack(global_poses, phases, alpha_w)
        problem.reattach(x0)
        result = levenberg_marquardt(problem.reduced_residuals, None, x0,
                                     normal_equations=problem.reduced_normal_equations,
                                     max_iterations=options.max_iterations, on_accept=problem.reattach,
                                     merit=problem.merit, extrapolate_from_last=True)
    g, mu, alpha_w = problem.unpack(result.x)
    return g.copy(), mu.copy(), alpha_w[window].copy(), result.iterations


def _chunks(t_count: int, size: int, overlap: int) -> list[tuple[int, int, int, int]]:
    """(start, stop, keep_from, keep_to) per chunk covering [0, T) with overlapping margins."""
    if t_count <= size:
        return [(0, t_count, 0, t_count)]
    out, start, step = [], 0, size - overlap
    while True:
        stop = min(start + size, t_count)
        keep_from = 0 if start == 0 else start + overlap // 2
        keep_to = t_count if stop == t_count else stop - overlap // 2
        out.append((start, stop, keep_from, keep_to))
        if stop == t_count:
            return out
        start += step


NOISE_SHARPNESS = 1.32        # field sharpness × range noise σ, once the noise exceeds the shape's own scale
MIN_SHARPNESS_PER_M = 25.0    # … and no softer than this


def field_sharpness_for(range_noise_m: float | None, shape: BodyShape | None = None) -> float:
    """The sharpness of Eq. 2's field (per metre: |∇f| ≈ C·sharpness at the skin) for clouds whose range noise
    is σ = ``range_noise_m``: the shape's own (60 /m: the field falls by e over 17 mm) while σ ≤ 22 mm, else
    ``NOISE_SHARPNESS``/σ, at least ``MIN_SHARPNESS_PER_M`` (beyond the paper, whose field parameters were set
    by hand for one rig).

    With noise well beyond the field's fall-off, most points lie where f − C is either flat (saturated, outside
    the skin) or steep (exponential, inside it), and the fit leans on the few points near the level set; a
    field that falls over about the noise (1/sharpness ≈ 0.76 σ) weighs the points by their distance in units
    of σ, and the data then weigh less against the priors. (Measured and not kept: a residual symmetric
    about the skin, C − C²/f inside, let the body swallow the points, 36 → 62 mm; C·ln(f/C) inside drew the
    body towards the sensor.) Over three seeds, lower-body MPJPE with the shape's 60 /m → this rule in steps
    2–3 and the sharp field in the refinement (:func:`_track_with_model`): 6 m away (σ 65 mm) 72.1 → 53.9 mm,
    320×240 images (43 mm) 67.8 → 57.1, the sample run (43 mm) 50.1 → 44.9, the capsule run (28 mm) 58.2 →
    50.7, walk → run 48.9 → 43.6, the 09_05 run 29.0 → 27.8; the clean sequences (σ ≤ 22 mm) are unchanged.
    A softer rule (1.0/σ), a sharper one (1.7/σ) or the field at 40 /m throughout did worse.
    """
    sharpness = (shape or BodyShape()).field_sharpness_per_m
    if range_noise_m is None or not range_noise_m > 0:
        return sharpness
    return float(min(sharpness, max(MIN_SHARPNESS_PER_M, NOISE_SHARPNESS / range_noise_m)))


def sight_origin_of(options: TrackerOptions) -> np.ndarray | None:
    """Where the clouds' ranges were measured from, for residuals along the lines of sight: the viewpoint,
    when it is known and ``residual_along_sight`` is on; None otherwise."""
    if not options.residual_along_sight or options.viewpoint is None:
        return None
    return np.asarray(options.viewpoint, dtype=float).reshape(3)


def outlines_of(options: TrackerOptions, t_count: int) -> Outlines | None:
    """``options.outline_rays`` as :class:`Outlines` from ``options.viewpoint``; None without them.
    InputError unless one (K_t, 3) array of finite directions per frame, and a viewpoint."""
    if options.outline_rays is None:
        return None
    if options.viewpoint is None:
        raise InputError("outline_rays: needs the viewpoint they start from (TrackerOptions.viewpoint)")
    if len(options.outline_rays) != t_count:
        raise InputError(f"outline_rays: expected {t_count} frames, found {len(options.outline_rays)}")
    rays = []
    for t, r in enumerate(options.outline_rays):
        r = np.asarray(r, dtype=float)
        if r.ndim != 2 or r.shape[1] != 3 or not np.all(np.isfinite(r)):
            raise InputError(f"outline_rays: frame {t}: expected finite (K, 3) directions, found shape {r.shape}")
        norm = np.linalg.norm(r, axis=1, keepdims=True)
        some = norm[:, 0] > 0
        rays.append(r[some] / norm[some])
    return Outlines(np.asarray(options.viewpoint, dtype=float), tuple(rays))


def prepare(clouds: list[np.ndarray], fps: float, model: MotionModel, options: TrackerOptions,
            pool: FramePool | None = None) -> tuple[list[np.ndarray], Initialisation, BodyModel, dict[str, float]]:
    """What every tracking method starts from: the seeded point subsets, the initialisation (step 1), the
    body dressed on its skeleton (its field as sharp as the clouds' noise allows, :func:`field_sharpness_for`;
    the initialisation's searches keep the shape's own), and the timings dict with the initialisation's
    seconds."""
    clock = time.perf_counter()
    clouds = subsample(clouds, options.max_points, options.seed)
    if pool is not None:
        pool.share(clouds)  # before the workers are forked: they inherit the clouds, nothing is copied
    init = initialise(clouds, fps, model, options, pool=pool)
    shape = BodyShape(field_sharpness_per_m=field_sharpness_for(options.range_noise_m))
    return clouds, init, BodyModel(init.skeleton, shape), {"initialise": time.perf_counter() - clock}


def track_sequence(clouds: list[np.ndarray], fps: float, model: MotionModel,
                   options: TrackerOptions | None = None, progress: ProgressCallback | None = None) -> Track:
    """Track a sequence of clouds (T × (N_t, 3) world metres) at ``fps`` Hz with the motion model (§4).

    BLAS runs single-threaded inside: every product and solve here is small (a few hundred unknowns at
    most), and on a shared 2-core machine threaded BLAS made the whole run 1.5× slower (measured:
    334 → 215 ms a frame on the sample walk with other work running). ``progress(stage, done, total)`` is
    called as each stage advances."""
    options = options or TrackerOptions()
    progress = progress or _no_progress
    with threadpool_limits(limits=1, user_api="blas"):
        if not options.use_motion_model:
            return track_without_model(clouds, fps, model, options, progress)
        with FramePool(options.workers) as pool:
            return _track_with_model(clouds, fps, model, options, progress, pool)


def _track_with_model(clouds: list[np.ndarray], fps: float, model: MotionModel, options: TrackerOptions,
                      progress: ProgressCallback, pool: FramePool) -> Track:
    """Steps 1–4 of the module docstring, the per-frame work shared out in ``pool``."""
    progress("initialisation", 0, 1)
    outlines = outlines_of(options, len(clouds))
    sight = sight_origin_of(options)
    clouds, init, body, timings = prepare(clouds, fps, model, options, pool)
    options = _with_range_weights(options, clouds, init.lost)
    noise = (None if options.viewpoint is None or options.range_noise_m is None
             else frame_range_noise(clouds, init.lost, np.asarray(options.viewpoint, dtype=float),
                                    options.range_noise_m))
    if outlines is not None:
        # none where the person was not found (a stray blob's outline); the batch fits' and the refinement's
        # blocks take their frames' rays from the shared copy
        outlines = Outlines(outlines.origin, tuple(r[:0] if lost else r
                                                   for r, lost in zip(outlines.rays, init.lost, strict=True)))
        pool.share(outlines)
    progress("initialisation", 1, 1)
    clock = time.perf_counter()
    g, it_recursive = recursive_global_pose(body, model, clouds, init, options, progress, "global pose", pool)
    # the phases again, now scored with the fitted G_t (root height, lean, heading of each frame): the cost
    # table is sharper with the body where it is. (Fitting G_t again from there changed nothing the batch
    # fit does not: mean lower-body MPJPE over seven sequences × three seeds 36.7 mm with it, 35.7 without.)
    progress("phase search again", 0, 1)
    speed = None if init.in_place else heading_from_track(g[:, :2], ~init.lost, fps)[1]
    path = _search_phases(body, model, clouds, g, g[:, :2], init.lost, fps, speed, options, pool)
    progress("phase search again", 1, 1)
    activities = model.activities or ("walk",)
    init = replace(init, phases=path.phases, global_poses=g,
                   coefficients=np.array([_activity_mean(model, activities[a]) for a in path.activity]))
    timings["recursive_global_pose"] = time.perf_counter() - clock
    clock = time.perf_counter()
    t_count = len(clouds)
    mu = init.phases.copy()
    alpha = np.broadcast_to(init.coefficients, (t_count, model.n_components)).copy()
    iterations = {"recursive": it_recursive, "steady": 0, "variable": 0}
    prior_alpha = alpha.copy()
    one_activity = len(set(model.classify(alpha))) == 1
    fit_shape = options.fit_proportions and options.skeleton is None
    # the knees (tracking.hinges), held on their axis in the proportions fit and the refinement: found once, they
    # depend on the skeleton's joints and Euler orders, not on the lengths the proportions fit changes
    hinges = _hinges(model, body.skeleton, options)
    if one_activity:
        g, mu, alpha = _batch_pass(body, model, clouds, g, mu, alpha, "steady", options, iterations,
                                   prior_coefficients=prior_alpha, progress=progress, pool=pool, outlines=outlines,
                                   sight_origin=sight, range_noise=noise)
    elif fit_shape and options.style == "variable":
        # the activity changes, so one α cannot hold the poses the proportions are fitted under: a variable pass
        # places them instead (with the phase search's poses alone, the walk → run's thighs came out 9–10 % short
        # and its pelvis up to 15 % narrow; two seeds, walk → run 36.6 / 37.9 → 33.9 / 33.9 mm, run → walk
        # 25.1 / 27.1 → 20.3 / 20.3, at 3 000 points a frame)
        g, mu, alpha = _batch_pass(body, model, clouds, g, mu, alpha, "variable", options, iterations,
                                   prior_coefficients=prior_alpha, progress=progress, pool=pool, outlines=outlines,
                                   sight_origin=sight, range_noise=noise)
    if fit_shape:
        clock_p = time.perf_counter()
        progress("proportions", 0, 1)
        angles = model.joint_angles(model.theta(mu, alpha), body.skeleton)
        skeleton, shape, log_scales, dz = fit_proportions(body.skeleton, body.shape,
                                                          subsample(clouds, PROPORTION_POINTS, options.seed + 5),
                                                          g, angles, max_distance_m=options.max_distance_m,
                                                          pool=pool, outlines=outlines, sight_origin=sight,
                                                          hinges=hinges)
        body = BodyModel(skeleton, shape)
        g = g.copy()
        g[:, 2] += dz[0]
        timings["proportions"] = time.perf_counter() - clock_p
        progress("proportions", 1, 1)
        log.info("segment scales %s", np.round(np.exp(log_scales), 3))
        if one_activity and options.style == "steady":
            g, mu, alpha = _batch_pass(body, model, clouds, g, mu, alpha, "steady", options, iterations,
                                       prior_coefficients=prior_alpha, progress=progress, pool=pool,
                                       outlines=outlines, sight_origin=sight, range_noise=noise)
    if options.style == "variable":
        g, mu, alpha = _batch_pass(body, model, clouds, g, mu, alpha, "variable", options, iterations,
                                   prior_coefficients=prior_alpha, progress=progress, pool=pool, outlines=outlines,
                                   sight_origin=sight, range_noise=noise)
    timings["batch"] = time.perf_counter() - clock
    theta = model.theta(mu, alpha)
    if options.refine_stiffness > 0:
        clock = time.perf_counter()
        if sight is not None and options.range_bias_by_obliquity:
            bias = sight_bias_of(body, clouds, g, model.joint_angles(theta, body.skeleton), init.lost, sight, options)
            body = body.with_sight_bias(bias)
            if bias is not None:
                log.info("range bias by obliquity: %s mm at cos %s", np.round(bias[1] * 1000, 1),
                         np.round(bias[0], 2))
        # the refinement with the shape's own sharpness: softened for noisy clouds, the batch fit is centred
        # in the noise; from there, the sharp field's pull on each angle (the corrections tied between
        # neighbouring frames) is worth more than its bias (three seeds: the sample run 47.1 → 44.9 mm,
        # 6 m away 56.4 → 53.9, 320×240 60.8 → 57.1, the capsule run 52.0 → 50.7, walk → run 45.7 → 43.6)
        body = body.resized(body.skeleton, replace(body.shape, field_sharpness_per_m=BodyShape().field_sharpness_per_m))
        g, theta, iterations["refine"] = refine_frames(body, model, clouds, g, theta, init.lost, options, progress,
                                                       pool, outlines, sight, noise, hinges)
        timings["refine"] = time.perf_counter() - clock
    angles = model.joint_angles(theta, body.skeleton)
    activity = tuple(str(a) for a in model.classify(_style_between_windows(alpha, options)))
    return assemble_track(body, clouds, g, mu, alpha, activity, angles, init.lost, "deterministic-" + options.style,
                          iterations, timings, options, fps, init)


def sight_bias_of(body: BodyModel, clouds: list[np.ndarray], global_poses: np.ndarray, joint_angles: np.ndarray,
                  lost: np.ndarray, sight: np.ndarray, options: TrackerOptions) -> tuple[np.ndarray, np.ndarray] | None:
    """The clouds' range bias by the skin's obliquity to the line of sight (:func:`tracking.body.fit_sight_bias`)
    from their residuals along the sight from ``sight`` (3,) at a fit's poses (G (T, 6), Θ (T, J, 3)): the
    frames found, :data:`PROPORTION_POINTS` points of each, attached as the batch fits attach them; None when
    too few points cross the skin cleanly.

    Beyond the paper. Stereo ranges skin seen obliquely too far: on the sample walk the points on skin at
    |cos| 0.3–0.6 to the ray lie 10 mm behind it and those facing the camera 3 mm in front
    (``benchmarks/depth_bias.py``), and the tracked body cannot follow (the treadmill's residuals after the
    batch fit: +17 mm at cos 0.35, +8 mm at 0.65; the truth's +20 at 0.2–0.4, +4 at 0.6–0.8). Found from the
    sequence itself, so another rig's or matcher's bias (or none) is found as it is."""
    found = np.flatnonzero(_found(clouds, lost))
    if not len(found):
        return None
    frames = FramePoints.of(subsample([clouds[t] for t in found], PROPORTION_POINTS, options.seed + 9, found))
    g, angles = global_poses[found], joint_angles[found]
    attachment = body.attach_frames(g, angles, frames, max_distance_m=options.max_distance_m, prefer_inside=True)
    return fit_sight_bias(*body.sight_residuals_frames(g, angles, frames, attachment, sight))


def _style_between_windows(alpha: np.ndarray, options: TrackerOptions) -> np.ndarray:
    """α (T, m) per frame, linear between the centres of the variable style's windows (the runs of frames
    that share one α, however the chunks cut them; constant beyond the first and last centre), so that the
    activity read from it changes at the frame where the style crosses between activities, not only at a
    window's edge. Steady style: unchanged."""
    if options.style != "variable" or len(alpha) < 2:
        return alpha
    starts = np.concatenate([[0], np.flatnonzero(np.any(np.diff(alpha, axis=0) != 0, axis=1)) + 1])
    stops = np.append(starts[1:], len(alpha))
    centres = 0.5 * (starts + stops - 1)
    frames = np.arange(len(alpha))
    return np.stack([np.interp(frames, centres, alpha[starts, k]) for k in range(alpha.shape[1])], axis=1)


RANGE_WEIGHT_SPAN = 4.0  # range_weights stay within [1/4, 4] of their mean


def _frame_ranges(clouds: list[np.ndarray], found: np.ndarray, viewpoint: np.ndarray) -> np.ndarray:
    """The median distance from ``viewpoint`` (3,) of each found frame's points (found (T,) bool)."""
    return np.array([np.median(np.linalg.norm(np.asarray(clouds[t]) - viewpoint, axis=1))
                     for t in np.flatnonzero(found)])


def _found(clouds: list[np.ndarray], lost: np.ndarray) -> np.ndarray:
    """(T,) bool: the frames found (not lost) with points."""
    return np.array([not lost[t] and len(clouds[t]) > 0 for t in range(len(clouds))], dtype=bool)


def range_weights(clouds: list[np.ndarray], lost: np.ndarray, viewpoint: np.ndarray, power: float) -> np.ndarray:
    """(T,) weights of the frames' points by their range from the sensor (``TrackerOptions.range_weight_power``):
    (r̄/r_t)^power, r_t the median distance of frame t's points from ``viewpoint`` (3,), normalised to mean 1
    over the frames found and held within [1/4, 4] of it (a walk from 10 m to 1.5 m would otherwise give its
    nearest frame 44 times its farthest one's weight; the benchmark's sequences, 7 → 3 m, stay inside);
    1 on frames lost or empty."""
    found = _found(clouds, lost)
    weights = np.ones(len(clouds))
    if not found.any() or power == 0:
        return weights
    ranges = _frame_ranges(clouds, found, viewpoint)
    w = (ranges.mean() / np.maximum(ranges, 1e-6)) ** power
    w = np.clip(w / w.mean(), 1.0 / RANGE_WEIGHT_SPAN, RANGE_WEIGHT_SPAN)
    weights[found] = w / w.mean()
    return weights


def frame_range_noise(clouds: list[np.ndarray], lost: np.ndarray, viewpoint: np.ndarray,
                      range_noise_m: float) -> np.ndarray:
    """(T,) each frame's range noise σ_t = σ·(r_t / r̃)² (m), σ = ``range_noise_m`` the stereo's at the person's
    median distance r̃ (``TrackerOptions.range_noise_m``; :func:`stereo.triangulate.person_range_noise`, σ ∝
    r²), r_t the median distance of frame t's points from ``viewpoint`` (3,) and r̃ their median over the
    frames found; σ on frames lost or empty. For the along-sight prior of the batch fits and the refinement
    (:class:`tracking.problem.PriorWeights`, ``sight_acceleration``)."""
    found = _found(clouds, lost)
    noise = np.full(len(clouds), float(range_noise_m))
    if found.any():
        ranges = _frame_ranges(clouds, found, viewpoint)
        noise[found] *= (ranges / max(float(np.median(ranges)), 1e-6)) ** 2
    return noise


def _with_range_weights(options: TrackerOptions, clouds: list[np.ndarray], lost: np.ndarray) -> TrackerOptions:
    """``options`` with ``frame_weights`` times :func:`range_weights` (unchanged without a viewpoint or with
    ``range_weight_power`` 0); InputError on ``frame_weights`` that are not one positive weight per frame."""
    if options.viewpoint is None or options.range_weight_power == 0:
        return options
    given = _frame_weights(options, len(clouds), slice(None))
    w = range_weights(clouds, lost, np.asarray(options.viewpoint, dtype=float), options.range_weight_power)
    return replace(options, frame_weights=tuple(float(v) for v in (w if given is None else given * w)))


def _frame_weights(options: TrackerOptions, t_count: int, frames: slice) -> np.ndarray | None:
    """``options.frame_weights`` of ``frames`` (None when not given); InputError unless one per frame."""
    if options.frame_weights is None:
        return None
    w = np.asarray(options.frame_weights, dtype=float)
    if w.shape != (t_count,) or not np.all(np.isfinite(w) & (w > 0)):
        raise InputError(f"frame_weights: expected {t_count} positive weights, found shape {w.shape}")
    return w[frames]


def _batch_pass(body: BodyModel, model: MotionModel, clouds: list[np.ndarray], g: np.ndarray, mu: np.ndarray,
                alpha: np.ndarray, style: str, options: TrackerOptions, iterations: dict[str, int],
                prior_coefficients: np.ndarray | None = None, progress: ProgressCallback = _no_progress,
                pool: FramePool | None = None, outlines: Outlines | None = None,
                sight_origin: np.ndarray | None = None, range_noise: np.ndarray | None = None
                ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """One batch fit of Eq. 7 in ``style`` over the sequence, chunk by chunk; returns new G, μ, α (T, m).
    prior_coefficients (T, m): see :func:`batch_fit`; ``pool``: each chunk's data terms shared out in it,
    its workers taking their frames from ``clouds`` (shared in it by :func:`prepare`); ``outlines``: the
    sequence's outline rays (shared there too), or None; ``sight_origin``: see :func:`batch_fit`;
    ``range_noise`` (T,): the frames' range noise (:func:`frame_range_noise`), or None."""
    progress(f"batch {style}", 0, len(clouds))
    g, mu, alpha = g.copy(), mu.copy(), alpha.copy()
    for start, stop, keep_from, keep_to in _chunks(len(clouds), options.chunk_frames, options.chunk_overlap):
        sl = slice(start, stop)
        g_c, mu_c, a_c, its = batch_fit(body, model, clouds[sl], g[sl], mu[sl], alpha[sl], style, options,
                                        None if prior_coefficients is None else prior_coefficients[sl],
                                        _frame_weights(options, len(clouds), sl), pool,
                                        SequenceSlice(clouds, start, outlines),
                                        None if outlines is None else outlines.frames(sl), sight_origin,
                                        None if range_noise is None else range_noise[sl])
        keep = slice(keep_from - start, keep_to - start)
        g[keep_from:keep_to], alpha[keep_from:keep_to] = g_c[keep], a_c[keep]
        # keep phases continuous across chunks: shift the chunk by whole cycles to match
        shift = 0.0 if keep_from == 0 else np.round(mu[keep_from] - mu_c[keep_from - start])
        mu[keep_from:keep_to] = mu_c[keep] + shift
        iterations[style] = max(iterations[style], its)
        progress(f"batch {style}", keep_to, len(clouds))
    return g, mu, alpha


def _hinges(model: MotionModel, skeleton: Skeleton, options: TrackerOptions) -> tuple[Hinge, ...]:
    """The model's hinge joints (tracking.hinges) when ``options.hinge_weight`` holds them, else none."""
    return model_hinges(model, skeleton) if options.hinge_weight > 0 else ()


def refine_frames(body: BodyModel, model: MotionModel, clouds: list[np.ndarray], g: np.ndarray, theta: np.ndarray,
                  lost: np.ndarray, options: TrackerOptions, progress: ProgressCallback = _no_progress,
                  pool: FramePool | None = None, outlines: Outlines | None = None,
                  sight_origin: np.ndarray | None = None, range_noise: np.ndarray | None = None,
                  hinges: tuple[Hinge, ...] | None = None) -> tuple[np.ndarray, np.ndarray, int]:
    """Step 4 (beyond the paper): every frame's G_t and every model DOF refined about the motion model's pose.

    Minimises Σ_t F_t + κ‖θ_t − Θ_t‖² + λ‖δ_{t+1} − δ_t‖² (δ_t = θ_t − Θ_t, Θ_t = Θ(μ_t, α_t) held; κ =
    ``refine_stiffness``², λ = ``refine_smoothness``², ``refine_hinge_smoothness``² for the hinge joints' DOFs,
    per radian²) over chunks of frames
    (:class:`SequenceRefineProblem`), started from the batch solution, so the PCA space no longer caps the
    accuracy (e.g. ankle flexion, style details) while the motion model still holds the legs where the data
    is ambiguous and the corrections change smoothly from frame to frame. Returns G (T, 6), θ (T, ndof),
    the largest iteration count. ``pool``, ``outlines``, ``sight_origin``, ``range_noise``: as in
    :func:`_batch_pass` (the same result without the pool). ``hinges``: the joints held on their axis at
    ``options.hinge_weight`` (None: the model's, :func:`_hinges`).
    """
    hinges = _hinges(model, body.skeleton, options) if hinges is None else hinges
    progress("refinement", 0, len(clouds))
    g, theta = g.copy(), theta.copy()
    sequence = clouds
    clouds = [c if not bad else c[:0] for c, bad in zip(clouds, lost, strict=True)]
    most = 0
    for start, stop, keep_from, keep_to in _chunks(len(clouds), options.chunk_frames, options.chunk_overlap):
        sl = slice(start, stop)
        with SequenceRefineProblem(body, model, clouds[sl], theta[sl], stiffness=options.refine_stiffness,
                                   smoothness=options.refine_smoothness, priors=options.priors,
                                   hinges=hinges, hinge_weight=options.hinge_weight,
                                   hinge_smoothness=options.refine_hinge_smoothness,
                                   max_distance_m=options.max_distance_m,
                                   frame_weights=_frame_weights(options, len(clouds), sl), pool=pool,
                                   source=SequenceSlice(sequence, start, outlines),
                                   outlines=None if outlines is None else outlines.frames(sl),
                                   sight_origin=sight_origin,
                                   range_noise_m=None if range_noise is None else range_noise[sl]) as problem:
            x = problem.pack(g[sl], theta[sl])
            problem.reattach(x)
            result = levenberg_marquardt(problem.reduced_residuals, None, x,
                                         normal_equations=problem.reduced_normal_equations,
                                         max_iterations=options.max_iterations, ftol=REFINE_FTOL,
                                         on_accept=problem.reattach, merit=problem.merit,
                                         extrapolate_from_last=True, band_order=problem.band_order)
            g_c, theta_c = problem.unpack(result.x)
        keep = slice(keep_from - start, keep_to - start)
        g[keep_from:keep_to], theta[keep_from:keep_to] = g_c[keep], theta_c[keep]
        most = max(most, result.iterations)
        progress("refinement", keep_to, len(clouds))
    return g, theta, most


def track_without_model(clouds: list[np.ndarray], fps: float, model: MotionModel,
                        options: TrackerOptions, progress: ProgressCallback = _no_progress) -> Track:
    """The §4.1 baseline: each frame fitted over G_t and all joint angles from frame t−1's result."""
    progress("initialisation", 0, 1)
    clouds, init, body, timings = prepare(clouds, fps, model, options)
    progress("initialisation", 1, 1)
    clock = time.perf_counter()
    t_count = len(clouds)
    theta0 = model.theta(init.phases[:1], init.coefficients[:1])[0]
    x = np.concatenate([init.global_poses[0], theta0])
    thetas = np.zeros((t_count, model.n_dofs))
    g = init.global_poses.copy()
    total_iterations = 0
    previous_centre = init.global_poses[0, :2].copy()
    progress("per-frame fit", 0, t_count)
    for t in range(t_count):
        if not init.lost[t]:
            x[:2] += init.global_poses[t, :2] - previous_centre
            previous_centre = init.global_poses[t, :2].copy()
            problem = FramePoseProblem(body, model, clouds[t], x[6:], max_distance_m=options.max_distance_m)
            problem.reattach(x)
            result = levenberg_marquardt(problem.residuals, problem.residuals_and_jacobian, x,
                                         max_iterations=options.max_iterations, on_accept=problem.reattach,
                                         merit=problem.merit)
            x = result.x
            total_iterations = max(total_iterations, result.iterations)
        g[t], thetas[t] = x[:6], x[6:]
        progress("per-frame fit", t + 1, t_count)
    timings["per_frame_fit"] = time.perf_counter() - clock
    angles = model.joint_angles(thetas, body.skeleton)
    return assemble_track(body, clouds, g, np.full(t_count, np.nan), np.full((t_count, model.n_components), np.nan),
                          ("unknown",) * t_count, angles, init.lost, "no-motion-model",
                          {"per_frame": total_iterations}, timings, options, fps, init)


def assemble_track(body, clouds, g, mu, alpha, activity, angles, lost, method, iterations, timings, options,
                   fps, init: Initialisation | None = None) -> Track:
    """A :class:`Track` from per-frame estimates, with residuals, attached points and flags measured;
    ``init``'s findings (stature, heading and where it came from, gait frequency) go into the settings."""
    t_count = len(clouds)
    _, positions = forward_kinematics(body.skeleton, g, angles)
    rms = np.full(t_count, np.nan)
    attached = np.zeros(t_count, dtype=int)
    flags: list[tuple[str, ...]] = []
    for t in range(t_count):
        f: list[str] = []
        if lost[t]:
            f.append("lost")
        elif len(clouds[t]):
            _, r = body.attach_and_residuals(g[t], angles[t], clouds[t], max_distance_m=options.max_distance_m)
            attached[t] = len(r)
            # near the skin (f − C)/(C·sharpness) is the distance in metres (tracking.body)
            to_m = 1.0 / (body.level * body.shape.field_sharpness_per_m)
            rms[t] = float(np.sqrt(np.mean(r**2))) * to_m if len(r) else np.nan
            if not (rms[t] <= options.divergence_m) or attached[t] < options.min_inlier_ratio * len(clouds[t]):
                f.append("diverged")
        flags.append(tuple(f))
    settings = {k: v for k, v in options.__dict__.items() if k not in ("priors", "skeleton", "outline_rays")}
    # the outline rays by their count per frame (the batch fits' and the refinement's; None: none given)
    settings["outline_rays_per_frame"] = (None if options.outline_rays is None
                                          else [len(r) for r in options.outline_rays])
    settings["skeleton"] = "given" if options.skeleton is not None else "generic, scaled to the stature"
    settings["priors"] = dict(options.priors.__dict__)
    settings["field_sharpness_per_m"] = round(field_sharpness_for(options.range_noise_m), 3)  # the batch fit's
    # the range bias by obliquity the refinement took out (sight_bias_of), or None (none found, or no refinement)
    settings["range_bias_found"] = (None if body.sight_bias is None else
                                    {"cosine": [round(float(c), 3) for c in body.sight_bias[0]],
                                     "offset_mm": [round(float(v) * 1000, 1) for v in body.sight_bias[1]]})
    if init is not None:
        settings["initialisation"] = {
            "stature_m": round(float(init.height_m), 4),
            "heading_rad": round(float(init.global_poses[0, 5]), 4),
            "heading_from": ("given (--heading)" if options.heading is not None else
                             "searched: the person stays in place" if init.in_place else "the direction of travel"),
            "gait_frequency_hz": round(float(init.frequency_hz), 3), "main_activity": init.activity}
    return Track(
        skeleton=body.skeleton, times_s=np.arange(t_count) / fps, global_poses=g, phases=mu, coefficients=alpha,
        activity=tuple(activity), joint_angles=angles, joint_positions=positions, residual_rms=rms,
        points_used=np.array([len(c) for c in clouds]), points_attached=attached, flags=tuple(flags),
        method=method, iterations=iterations, timings_s=timings, settings=settings,
    )


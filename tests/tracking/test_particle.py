"""The particle-filter baselines (tracking.particle) on clouds sampled from a posed body (no stereo).

The truth is 8 frames of CMU 07_03 (walking) at 14 Hz dressed in the soft-object body with the subject's
skeleton; points are sampled on the half of the skin that faces a sensor, with 1 cm noise. Each filter
starts from the tracker's initialisation, so "its initial guess" is that initialisation propagated (G_t
from the cloud's median, Θ(μ_t, ᾱ_t) from the phase search); the annealed filter starts with μ_1 set
0.15 cycle off (from the phase search's start it has nothing to correct). A filter must beat its start
clearly in lower-body MPJPE and in the mean objective F_t; the same filter with uniform weights
(survival = 1: the data ignored) must not, so the property fails for a filter whose weighting is broken.
"""

from dataclasses import replace

import body_clouds
import numpy as np
import pytest

from stereo.errors import InputError
from tracking.body import BodyModel
from tracking.metrics import evaluate
from tracking.motion_model import load_motion_model
from tracking.particle import (
    FrameObjective,
    angle_limits,
    per_frame_motion,
    systematic_resample,
    temperature_weights,
    track_annealed,
    track_condensation,
)
from tracking.skeleton import forward_kinematics
from tracking.tracker import TrackerOptions, initialise, subsample

VIEWPOINT = np.array([2.0, -3.5, 1.3])
FPS = 14.0
OPTIONS = TrackerOptions(viewpoint=tuple(VIEWPOINT), max_points=300, seed=3)


@pytest.fixture(scope="module")
def model():
    return load_motion_model("multi")


@pytest.fixture(scope="module")
def walk(model):
    """Clouds, true joints, joint names, and the initial guess: its joints and mean F_t."""
    clouds, truth, names, _ = body_clouds.sampled_walk(8, VIEWPOINT, n=600, fps=FPS)
    return (clouds, truth, names) + initial_guess(clouds, model, OPTIONS)[1:]


def initial_guess(clouds, model, options):
    """The initialisation under ``options``: (its μ_1, its joints, joint names, its mean F_t)."""
    small = subsample(clouds, options.max_points, options.seed)
    init = initialise(small, FPS, model, options)
    init_angles = model.joint_angles(model.theta(init.phases, init.coefficients), init.skeleton)
    _, init_joints = forward_kinematics(init.skeleton, init.global_poses, init_angles)
    init_cost = mean_cost(init.skeleton, init.global_poses, init_angles, small)
    return float(init.phases[0]), init_joints, init.skeleton.names, init_cost


@pytest.fixture(scope="module")
def walk_off_phase(walk, model):
    """The same clouds with the initial phase set 0.15 cycles off the one the tracker finds: a start the
    annealed filter (which fits the joint angles freely, not along the motion model) has to correct."""
    found = initial_guess(walk[0], model, OPTIONS)[0]
    options = replace(OPTIONS, init_phase=found + 0.15)
    return options, walk[:3] + initial_guess(walk[0], model, options)[1:]


def mean_cost(skeleton, global_poses, angles, clouds):
    objective = FrameObjective(BodyModel(skeleton), OPTIONS.max_distance_m)
    return float(np.mean([objective(global_poses[t], angles[t], c) for t, c in enumerate(clouds)]))


def improvement(track, walk):
    """(filter MPJPE / initial MPJPE, filter mean F_t / initial mean F_t)."""
    clouds, truth, names, init_joints, init_names, init_cost = walk
    filtered = evaluate(track.joint_positions, track.skeleton.names, truth, names).mpjpe_lower
    initial = evaluate(init_joints, init_names, truth, names).mpjpe_lower
    cost = mean_cost(track.skeleton, track.global_poses, track.joint_angles, subsample(clouds, OPTIONS.max_points,
                                                                                        OPTIONS.seed))
    return filtered / initial, cost / init_cost


def improves(track, walk) -> bool:
    error_ratio, cost_ratio = improvement(track, walk)
    return error_ratio < 0.85 and cost_ratio < 0.95


# ------------------------------------------------------------------ the filters
def test_condensation_improves_on_its_initial_guess(walk, model):
    track = track_condensation(walk[0], FPS, model, OPTIONS, particles=150)
    assert improves(track, walk), improvement(track, walk)
    assert track.iterations["evaluations"] == 150 * 8
    assert track.method == "condensation-150"
    assert track.phases[-1] - track.phases[0] > 0.15  # the phase advances (about 0.06 cycles a frame)
    assert set(track.activity) == {"walk"}


def test_annealed_improves_on_its_initial_guess(walk_off_phase, model):
    options, walk = walk_off_phase
    track = track_annealed(walk[0], FPS, model, options, particles=40, layers=4)
    assert improves(track, walk), improvement(track, walk)
    assert track.iterations["evaluations"] == 40 * 4 * 8
    assert track.method == "annealed-40x4"


@pytest.mark.parametrize("method", ["condensation", "annealed"])
def test_uniform_weights_do_not_improve(walk, walk_off_phase, model, method):
    """The control: survival = 1 makes every weight 1/P, so the filter ignores the data and fails."""
    if method == "condensation":
        track = track_condensation(walk[0], FPS, model, OPTIONS, particles=150, survival=1.0)
        assert not improves(track, walk), improvement(track, walk)
    else:
        options, walk = walk_off_phase
        track = track_annealed(walk[0], FPS, model, options, particles=40, layers=4, survival=1.0)
        assert not improves(track, walk), improvement(track, walk)


@pytest.mark.parametrize("method", ["condensation", "annealed"])
def test_seeded_runs_repeat(walk, model, method):
    clouds = walk[0][:4]

    def run(seed):
        options = TrackerOptions(viewpoint=tuple(VIEWPOINT), max_points=200, seed=seed)
        if method == "condensation":
            return track_condensation(clouds, FPS, model, options, particles=20)
        return track_annealed(clouds, FPS, model, options, particles=8, layers=2)

    a, b, c = run(5), run(5), run(6)
    np.testing.assert_array_equal(a.joint_positions, b.joint_positions)
    np.testing.assert_array_equal(a.global_poses, b.global_poses)
    assert not np.array_equal(a.joint_positions, c.joint_positions)


def test_lost_frames_are_bridged(walk, model):
    holed = [c if t != 3 else c[:0] for t, c in enumerate(walk[0][:5])]
    options = TrackerOptions(viewpoint=tuple(VIEWPOINT), max_points=200)
    track = track_condensation(holed, FPS, model, options, particles=10)
    assert "lost" in track.flags[3]
    assert track.iterations["evaluations"] == 10 * 4
    assert np.all(np.isfinite(track.joint_positions))


@pytest.mark.parametrize("kwargs", [{"particles": 1}, {"survival": 0.0}, {"survival": 1.5}, {"layers": 0}])
def test_bad_settings_are_input_errors(walk, model, kwargs):
    with pytest.raises(InputError):
        track_annealed(walk[0][:2], FPS, model, OPTIONS, **kwargs)


# ------------------------------------------------------------------ the pieces
@pytest.mark.parametrize("survival", [0.05, 0.2, 0.5, 0.9])
def test_temperature_gives_the_survival_rate(survival):
    costs = np.random.default_rng(0).gamma(2.0, 0.1, size=400) + 0.3
    w, beta = temperature_weights(costs, survival)
    assert w.shape == (400,) and np.isclose(w.sum(), 1.0) and beta > 0
    assert 1.0 / np.sum(w**2) == pytest.approx(survival * 400, rel=0.02)
    # lower cost, higher weight; and the weights are exp(−β F) normalised
    order = np.argsort(costs)
    assert np.all(np.diff(w[order]) <= 1e-15)
    np.testing.assert_allclose(w, np.exp(-beta * costs) / np.exp(-beta * costs).sum(), rtol=1e-9)


def test_temperature_uniform_cases():
    w, beta = temperature_weights(np.array([1.0, 2.0, 3.0]), 1.0)
    np.testing.assert_array_equal(w, np.full(3, 1 / 3))
    assert beta == 0.0
    w, beta = temperature_weights(np.full(5, 0.7), 0.5)
    np.testing.assert_array_equal(w, np.full(5, 0.2))


def test_systematic_resampling_counts():
    """Each index is drawn ⌊P·w⌋ or ⌈P·w⌉ times (the systematic scheme's low variance)."""
    rng = np.random.default_rng(1)
    w = rng.random(50)
    w /= w.sum()
    for _ in range(20):
        idx = systematic_resample(rng, w)
        counts = np.bincount(idx, minlength=50)
        assert idx.shape == (50,) and np.all(np.diff(idx) >= 0)
        assert np.all(counts >= np.floor(50 * w) - 1e-9) and np.all(counts <= np.ceil(50 * w) + 1e-9)


def test_per_frame_motion_and_limits(model):
    motion = per_frame_motion(model, 1.0 / FPS)
    assert motion.shape == (model.n_dofs,) and np.all(motion >= 0)
    knee, neck = model.dof_names.index("LeftLeg.X"), model.dof_names.index("Neck1.X")
    assert motion[knee] > 3 * motion[neck]  # the knee moves, the neck hardly
    np.testing.assert_allclose(per_frame_motion(model, 2.0 / FPS), 2 * motion)
    low, high = angle_limits(model)
    cycles = model.reconstruct(model.cycle_coefficients)
    assert np.all(cycles >= low) and np.all(cycles <= high)


def test_frame_objective_charges_outliers(walk, model):
    clouds = walk[0]
    init = initialise(subsample(clouds, 200, 0), FPS, model, OPTIONS)
    body = BodyModel(init.skeleton)
    angles = model.joint_angles(model.theta(init.phases[:1], init.coefficients[:1]), init.skeleton)[0]
    objective = FrameObjective(body, 0.1)
    near = objective(init.global_poses[0], angles, clouds[0])
    far = init.global_poses[0].copy()
    far[:2] += 5.0  # every point an outlier: each costs C² = 1
    assert objective(far, angles, clouds[0]) == pytest.approx(1.0)
    assert near < 1.0
    assert objective.evaluations == 2
    assert objective(far, angles, clouds[0][:0]) == 0.0

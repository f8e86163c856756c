"""The motion model's hinge joints (the knees) and the refinement's rows that keep them on their axis."""

import body_clouds
import numpy as np
import pytest

from tracking.hinges import _model_poses, hinge_rows, model_hinges
from tracking.metrics import evaluate
from tracking.motion_model import load_motion_model
from tracking.rotations import euler_to_matrix
from tracking.skeleton import generic_skeleton
from tracking.tracker import TrackerOptions, track_sequence

VIEWPOINT = np.array([2.0, -3.5, 1.3])


def _off_axis(hinge, theta: np.ndarray) -> np.ndarray:
    """|R h − h| (n,) of the hinge joint at θ (n, ndof): the angle off its axis, radians (to first order)."""
    return np.linalg.norm(hinge.off_axis(theta[:, hinge.columns]), axis=1)


def test_the_model_knees_are_its_hinges():
    model = load_motion_model("multi")
    hinges = model_hinges(model, generic_skeleton(1.75))
    assert sorted(h.joint for h in hinges) == ["LeftLeg", "RightLeg"]   # not the hips, ankles, elbows or spine
    theta = _model_poses(model)
    for hinge in hinges:
        assert np.linalg.norm(hinge.axis) == pytest.approx(1.0)
        off = _off_axis(hinge, theta)
        assert np.sqrt(np.mean(off ** 2)) < np.deg2rad(0.5)              # 0.2° when written
    # the two knees mirror each other: the same axis, its sideways component flipped (not one axis for both)
    left, right = sorted(hinges, key=lambda h: h.joint)
    np.testing.assert_allclose(np.abs(left.axis), np.abs(right.axis), atol=0.01)
    assert abs(left.axis @ right.axis) < 0.9


def test_hinge_rows_are_the_off_axis_linearised():
    # P θ − b = w (c(Θ_t) + D_t (θ_t − Θ_t)), c = R h − h: exact at Θ, and within O(δ²) of c(θ) a step away
    model = load_motion_model("multi")
    hinges = model_hinges(model, generic_skeleton(1.75))
    rng = np.random.default_rng(2)
    held = _model_poses(model)[rng.choice(500, 5, replace=False)]
    held += rng.normal(scale=0.05, size=held.shape)                   # off the axis already
    t_count, k = held.shape
    weight = 3.0
    matrix, offset = hinge_rows(hinges, held, weight)
    assert matrix.shape == (3 * len(hinges) * t_count, t_count * k)
    exact = np.concatenate([weight * (euler_to_matrix(held[:, h.columns], h.order) @ h.axis - h.axis).ravel()
                            for h in hinges])
    np.testing.assert_allclose(matrix @ held.ravel() - offset, exact, atol=1e-12)
    for step in (1e-3, 1e-4):
        moved = held + rng.normal(scale=step, size=held.shape)
        target = np.concatenate([weight * (euler_to_matrix(moved[:, h.columns], h.order) @ h.axis - h.axis).ravel()
                                 for h in hinges])
        err = np.abs(matrix @ moved.ravel() - offset - target).max()
        assert err < 10 * weight * step ** 2, (step, err)              # a wrong D_t leaves O(step)


def test_refinement_keeps_the_knees_on_their_axis():
    # 3 cm of range noise along the sensor's rays: without the hinge rows the refinement's corrections turn the
    # knees off their axis (which the knee flexion, the angle between thigh and shank, reads as flexion)
    clouds, truth, names, _ = body_clouds.sampled_walk(12, VIEWPOINT, n=2000)
    rng = np.random.default_rng(5)
    noisy = []
    for c in clouds:
        ray = (c - VIEWPOINT) / np.linalg.norm(c - VIEWPOINT, axis=1, keepdims=True)
        noisy.append(c + ray * rng.normal(scale=0.03, size=(len(c), 1)))
    model = load_motion_model("multi")
    off, lower = {}, {}
    for weight in (0.0, 3.0):
        track = track_sequence(noisy, 14.0, model, TrackerOptions(viewpoint=tuple(VIEWPOINT), range_noise_m=0.03,
                                                                 hinge_weight=weight))
        assert track.settings["hinge_weight"] == weight
        theta = np.zeros((track.n_frames, model.n_dofs))
        for i, (joint, axis) in enumerate(zip(model.dof_joints, model.dof_axes, strict=True)):
            j = track.skeleton.index(joint)
            theta[:, i] = track.joint_angles[:, j, track.skeleton.orders[j].index(axis)]
        hinges = model_hinges(model, track.skeleton)
        off[weight] = np.rad2deg(np.sqrt(np.mean(np.concatenate([_off_axis(h, theta) for h in hinges]) ** 2)))
        lower[weight] = evaluate(track.joint_positions, track.skeleton.names, truth, names).mpjpe_lower
    assert off[3.0] < 0.5 < off[0.0], off          # 0.14° against 3.16° when written
    assert lower[3.0] < lower[0.0] + 0.002, lower  # 12.7 against 12.5 mm


def test_the_refinement_smooths_the_hinges_corrections_at_their_own_weight():
    # the knees' corrections θ_t − Θ_t are tied between neighbouring frames at hinge_smoothness, the others at
    # smoothness: the prior matrix's entries in a knee column and in a hip column of an inner frame
    from tracking.body import BodyModel
    from tracking.problem import SequenceRefineProblem

    model = load_motion_model("multi")
    skeleton = generic_skeleton(1.75)
    hinges = model_hinges(model, skeleton)
    t = 4
    theta = model.theta(np.linspace(0.0, 0.3, t), np.zeros((t, model.n_components)))
    clouds = [np.zeros((0, 3))] * t
    problem = SequenceRefineProblem(BodyModel(skeleton), model, clouds, theta, stiffness=0.1, smoothness=0.5,
                                    hinges=hinges, hinge_weight=3.0, hinge_smoothness=0.2)
    knee = int(hinges[0].columns[0])
    hip = next(i for i, j in enumerate(model.dof_joints) if j == "LeftUpLeg")
    k = model.n_dofs
    prior = problem._prior_matrix.tocsc()

    def smoothness_entries(column):
        # the smoothness rows follow the stiffness rows (t·k of them); frame 1 has two neighbours
        values = prior[t * k:t * k + (t - 1) * k, 6 * t + k + column].toarray().ravel()
        return sorted(float(v) for v in np.round(values[values != 0.0], 9))

    assert smoothness_entries(knee) == [-0.2, 0.2]
    assert smoothness_entries(hip) == [-0.5, 0.5]
    problem.close()

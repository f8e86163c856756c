"""Jacobians of the tracking problems against central finite differences (Eq. 4, 7–10 with Eq. 9)."""

import numpy as np
import pytest

from tracking.body import BodyModel
from tracking.motion_model import load_motion_model
from tracking.problem import FramePoseProblem, GlobalPoseProblem, SequenceProblem
from tracking.skeleton import generic_skeleton


@pytest.fixture(scope="module")
def setup():
    model = load_motion_model("multi")
    skeleton = generic_skeleton(1.45)
    body = BodyModel(skeleton)
    rng = np.random.default_rng(3)
    t_count = 4
    g = np.zeros((t_count, 6))
    g[:, 0] = np.linspace(0, 0.4, t_count)
    g[:, 2] = 0.9
    g[:, 5] = 0.3
    mu = 0.1 + 0.06 * np.arange(t_count)
    alpha = model.cycle_coefficients[:2].mean(axis=0)
    angles = model.joint_angles(model.theta(mu, alpha), skeleton)
    clouds = []
    for t in range(t_count):
        pts, _ = body.sample_skin(g[t], angles[t], 300, rng)
        clouds.append(pts + rng.normal(scale=0.01, size=pts.shape))
    return model, body, clouds, g, mu, alpha


def _fd(fun, x, h=1e-6):
    cols = []
    for i in range(len(x)):
        xp, xm = x.copy(), x.copy()
        xp[i] += h
        xm[i] -= h
        cols.append((fun(xp) - fun(xm)) / (2 * h))
    return np.stack(cols, axis=1)


def _close(analytic, numeric):
    scale = np.maximum(np.abs(numeric).max(axis=0), 1e-3)
    assert np.max(np.abs(analytic - numeric) / scale) < 1e-5


@pytest.mark.parametrize("style", ["steady", "variable"])
def test_sequence_jacobian_matches_finite_differences(setup, style):
    model, body, clouds, g, mu, alpha = setup
    window = np.zeros(len(clouds), int) if style == "steady" else np.array([0, 0, 1, 1])
    problem = SequenceProblem(body, model, clouds, window)
    x = problem.pack(g + 0.01, mu + 0.02, np.tile(alpha, (problem.n_windows, 1)) * 1.1)
    problem.reattach(x)
    r, jac = problem.residuals_and_jacobian(x)
    np.testing.assert_allclose(r, problem.residuals(x))
    _close(jac.toarray(), _fd(problem.residuals, x))


def test_sequence_block_structure(setup):
    """Frame t's point rows touch only G_t, μ_t and its window's α (the sparsity the solver relies on)."""
    model, body, clouds, g, mu, alpha = setup
    problem = SequenceProblem(body, model, clouds, np.array([0, 0, 1, 1]))
    x = problem.pack(g, mu, np.tile(alpha, (2, 1)))
    problem.reattach(x)
    _, jac = problem.residuals_and_jacobian(x)
    n0 = int(np.count_nonzero(problem.attachments[0] >= 0))
    cols = np.unique(jac[:n0].nonzero()[1])
    t = len(clouds)
    allowed = set(range(6)) | {6 * t} | set(range(7 * t, 7 * t + problem.m))
    assert set(cols) <= allowed


def test_global_pose_jacobian(setup):
    model, body, clouds, g, mu, alpha = setup
    angles = model.joint_angles(model.theta(mu[:1], alpha), body.skeleton)[0]
    problem = GlobalPoseProblem(body, clouds[0], angles)
    x = g[0] + 0.02
    problem.reattach(x)
    _, jac = problem.residuals_and_jacobian(x)
    _close(jac, _fd(problem.residuals, x))


def test_frame_pose_jacobian(setup):
    model, body, clouds, g, mu, alpha = setup
    theta = model.theta(mu[:1], alpha)[0]
    problem = FramePoseProblem(body, model, clouds[0], theta)
    x = np.concatenate([g[0], theta + 0.03])
    problem.reattach(x)
    _, jac = problem.residuals_and_jacobian(x)
    _close(jac, _fd(problem.residuals, x))


def test_normal_equations_match_the_jacobian(setup):
    model, body, clouds, g, mu, alpha = setup
    problem = SequenceProblem(body, model, clouds, np.array([0, 0, 1, 1]))
    x = problem.pack(g, mu, np.tile(alpha, (2, 1)))
    problem.reattach(x)
    r, jac = problem.residuals_and_jacobian(x)
    r2, jtj, jtr = problem.normal_equations(x)
    np.testing.assert_allclose(r2, r)
    np.testing.assert_allclose(jtj, (jac.T @ jac).toarray(), atol=1e-9)
    np.testing.assert_allclose(jtr, jac.T @ r, atol=1e-9)

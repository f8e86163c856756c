"""Jacobians of the tracking problems against central finite differences (Eq. 4, 7–10 with Eq. 9)."""

import body_clouds
import numpy as np
import pytest

from tracking.problem import (
    FramePoseProblem,
    GlobalPoseProblem,
    PriorWeights,
    SequenceProblem,
    SequenceRefineProblem,
)


@pytest.fixture(scope="module")
def setup():
    return body_clouds.model_sequence([300] * 4, height_m=1.45, seed=3, travel_m=0.4, root_z_m=0.9, heading=0.3,
                                      phase0=0.1, phase_step=0.06)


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


def _refine_problem(setup, **kwargs):
    model, body, clouds, g, mu, alpha = setup
    theta_model = model.theta(mu, alpha)
    options = {"stiffness": 0.1, "smoothness": 0.5} | kwargs
    return SequenceRefineProblem(body, model, clouds, theta_model, **options), g, theta_model


def test_refine_normal_equations_match_finite_differences(setup):
    problem, g, theta_model = _refine_problem(setup)
    x = problem.pack(g + 0.01, theta_model + 0.02 * np.sin(np.arange(theta_model.size)).reshape(theta_model.shape))
    problem.reattach(x)
    r, jtj, jtr = problem.normal_equations(x)
    np.testing.assert_allclose(r, problem.residuals(x))
    jac = _fd(problem.residuals, x)
    scale = np.abs(jac.T @ jac).max()
    assert np.abs(jtj.toarray() - jac.T @ jac).max() < 1e-5 * scale
    assert np.abs(jtr - jac.T @ r).max() < 1e-5 * np.abs(jac.T @ r).max()


def test_refine_priors_charge_corrections_and_their_changes(setup):
    """θ = Θ costs no prior; a constant correction costs only the stiffness; one that alternates from
    frame to frame also costs the smoothness (per pair of neighbours)."""
    problem, g, theta_model = _refine_problem(setup)

    def prior_cost(theta):
        x = problem.pack(g, theta)
        problem.reattach(x)
        n_data = sum(int(np.count_nonzero(a >= 0)) for a in problem.attachments)
        p = problem.residuals(x)[n_data:]
        return float(p @ p)

    zero = prior_cost(theta_model)
    k = theta_model.shape[1]
    constant = prior_cost(theta_model + 0.1)
    signs = np.where(np.arange(len(theta_model)) % 2 == 0, 1.0, -1.0)[:, None]
    alternating = prior_cost(theta_model + 0.1 * signs)
    t = len(theta_model)
    assert zero == pytest.approx(0.0, abs=1e-12)
    assert constant == pytest.approx(0.1**2 * t * k * 0.1**2, rel=1e-9)
    assert alternating == pytest.approx(constant + (t - 1) * k * (0.2 * 0.5) ** 2, rel=1e-9)


def test_coefficient_prior_centred_on_given_means(setup):
    model, body, clouds, g, mu, alpha = setup
    plain = SequenceProblem(body, model, clouds, np.zeros(len(clouds), int))
    centred = SequenceProblem(body, model, clouds, np.zeros(len(clouds), int), coefficient_means=alpha[None])
    x = plain.pack(g, mu, alpha[None])
    m = model.n_components
    prior_rows = slice(-plain._prior_matrix.shape[0], -plain._prior_matrix.shape[0] + m)
    for problem in (plain, centred):
        problem.reattach(x)
    assert np.abs(centred.residuals(x)[prior_rows]).max() < 1e-12
    assert np.abs(plain.residuals(x)[prior_rows]).max() > 1e-3


def test_merits_charge_outliers_and_hand_their_attachment_to_reattach(setup):
    model, body, clouds, g, mu, alpha = setup
    angles = model.joint_angles(model.theta(mu, alpha), body.skeleton)
    points = np.vstack([clouds[0], clouds[0][:50] + [0.0, 0.0, 3.0]])   # 50 points far above the body
    problem = GlobalPoseProblem(body, points, angles[0])
    cost = problem.merit(g[0])
    attachment = body.attach(g[0], angles[0], points)
    assert np.all(attachment[-50:] == -1)
    r = body.residuals(g[0], angles[0], points, attachment)
    assert cost == pytest.approx(0.5 * (r @ r + 50 * body.level**2) / len(points))
    problem.attachment[:] = -1
    problem.reattach(g[0])   # from the merit's cache: the same attachment
    np.testing.assert_array_equal(problem.attachment, attachment)
    sequence = SequenceProblem(body, model, clouds, np.zeros(len(clouds), dtype=int))
    x = sequence.pack(g, mu, alpha[None])
    prior = sequence._prior_matrix @ x - sequence._prior_offset
    frames = [GlobalPoseProblem(body, clouds[t], angles[t]).merit(g[t]) for t in range(len(clouds))]
    # float32 attachment fields, the frame merits in the body's G = 0 frame: equal to ~1e-6
    assert sequence.merit(x) == pytest.approx(sum(frames) + 0.5 * prior @ prior, rel=1e-5)
    sequence.reattach(x)
    for t in range(len(clouds)):
        np.testing.assert_array_equal(sequence.attachments[t], body.attach(g[t], angles[t], clouds[t]))


def test_style_breaks_free_the_style_between_two_windows(setup):
    model, body, clouds, g, mu, alpha = setup
    window = np.array([0, 1, 2, 3])
    m = model.n_components
    styles = np.tile(alpha, (4, 1))
    styles[2:] += 0.5 * np.sqrt(model.eigenvalues[:m])   # the style changes between windows 1 and 2 only
    costs = []
    for breaks in (None, np.array([False, True, False])):
        problem = SequenceProblem(body, model, clouds, window, style_breaks=breaks)
        x = problem.pack(g, mu, styles)
        prior = problem._prior_matrix @ x - problem._prior_offset
        costs.append(float(prior @ prior))
    # style_smoothness · m components · (half a standard deviation)², charged only without the break
    assert costs[0] - costs[1] == pytest.approx(PriorWeights().style_smoothness * m * 0.25, rel=1e-9)


def test_frame_weights_scale_a_frames_rows_and_its_merit(setup):
    model, body, clouds, g, mu, alpha = setup
    window = np.zeros(len(clouds), dtype=int)
    plain = SequenceProblem(body, model, clouds, window)
    weights = np.array([1.0, 0.1, 1.0, 1.0])
    weighted = SequenceProblem(body, model, clouds, window, frame_weights=weights)
    x = plain.pack(g, mu, alpha[None])
    for p in (plain, weighted):
        p.reattach(x)
    n = [int(np.count_nonzero(a >= 0)) for a in plain.attachments]
    r0, r1 = plain.residuals(x), weighted.residuals(x)
    frame1 = slice(n[0], n[0] + n[1])
    np.testing.assert_allclose(r1[frame1], np.sqrt(0.1) * r0[frame1])
    np.testing.assert_allclose(np.delete(r1, np.arange(n[0], n[0] + n[1])), np.delete(r0, np.arange(n[0], n[0] + n[1])))
    frames = [GlobalPoseProblem(body, clouds[t], model.joint_angles(model.theta(mu, alpha), body.skeleton)[t])
              for t in range(len(clouds))]
    costs = np.array([2 * f.merit(g[t]) for t, f in enumerate(frames)])
    prior = plain._prior_matrix @ x - plain._prior_offset
    assert weighted.merit(x) == pytest.approx(0.5 * (costs @ weights + prior @ prior), rel=1e-5)
    refine = SequenceRefineProblem(body, model, clouds, model.theta(mu, alpha), stiffness=0.1, smoothness=0.5,
                                   frame_weights=weights)
    xr = refine.pack(g, model.theta(mu, alpha))
    refine.reattach(xr)
    _, jtj, _ = refine.normal_equations(xr)
    unweighted = SequenceRefineProblem(body, model, clouds, model.theta(mu, alpha), stiffness=0.1, smoothness=0.5)
    unweighted.reattach(xr)
    _, jtj0, _ = unweighted.normal_equations(xr)
    d, d0 = jtj.diagonal(), jtj0.diagonal()
    assert np.all(d[6:12] < d0[6:12])     # frame 1's G block carries a tenth of its data
    np.testing.assert_allclose(d[:6], d0[:6])


@pytest.mark.parametrize("kind", ["batch", "refine"])
def test_root_acceleration_prior_is_stiffer_along_the_line_of_sight(setup, kind):
    """The second differences of the root position cost translation_acceleration per m² in every direction,
    and along the line of sight of the triple's middle frame sight_acceleration·(σ_t / 3 cm)² more (σ_t its
    range noise); without a sight origin or the noise, the same in every direction."""
    from tracking.problem import SIGHT_NOISE_REFERENCE_M

    model, body, clouds, g, mu, alpha = setup
    origin, noise = np.array([0.5, -4.0, 1.2]), np.array([0.02, 0.045, 0.03, 0.025])
    priors = PriorWeights(translation_acceleration=5.0, sight_acceleration=20.0)

    def prior_rows(**kwargs):
        if kind == "batch":
            problem = SequenceProblem(body, model, clouds, np.zeros(len(clouds), int), priors=priors, **kwargs)
        else:
            problem = SequenceRefineProblem(body, model, clouds, model.theta(mu, alpha), stiffness=0.1,
                                            smoothness=0.5, priors=priors, **kwargs)
        return problem._prior_matrix  # x starts with G (T·6) in both

    sight = clouds[1].mean(axis=0) - origin
    sight /= np.linalg.norm(sight)
    across = np.cross(sight, [0.0, 0.0, 1.0])
    across /= np.linalg.norm(across)

    def cost(matrix, direction):
        # frame 0's root moved by 1 cm: it enters only the second difference centred on frame 1
        e = np.zeros(matrix.shape[1])
        e[:3] = 0.01 * direction
        r = matrix @ e
        return float(r @ r)

    sighted = prior_rows(sight_origin=origin, range_noise_m=noise)
    expected_b = 20.0 * (noise[1] / SIGHT_NOISE_REFERENCE_M) ** 2
    assert cost(sighted, sight) == pytest.approx(1e-4 * (5.0 + expected_b), rel=1e-9)
    assert cost(sighted, across) == pytest.approx(1e-4 * 5.0, rel=1e-9)
    for plain in (prior_rows(), prior_rows(sight_origin=origin), prior_rows(range_noise_m=noise)):
        assert cost(plain, sight) == pytest.approx(1e-4 * 5.0, rel=1e-9)

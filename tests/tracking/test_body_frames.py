"""The frame-batched evaluations (all frames of a sequence at once) against one call per frame: attachment
(Eq. 3, exactly equal), attached costs, residuals (Eq. 4), normal statistics, and the sequence problems'
normal equations (Eq. 7–10 with the chain rule of Eq. 9) against a reference assembled frame by frame."""

import body_clouds
import numpy as np
import pytest

from tracking.body import BodyModel, FramePoints
from tracking.bvh import read_bvh
from tracking.model_files import MOCAP_DIR
from tracking.problem import SequenceProblem, SequenceRefineProblem, model_dofs


@pytest.fixture(scope="module")
def walk():
    motion = read_bvh(MOCAP_DIR / "07" / "07_01.bvh")
    return motion, BodyModel(motion.skeleton)


def _frames(motion, body, rng, sizes):
    """Poses (T, 6), (T, J, 3) and clouds of the given sizes: noisy skin points with 15 % strays; a size of 0
    gives an empty frame, a negative size −n a frame of n points all far from the body (all outliers)."""
    t_all = rng.integers(len(motion.rotations), size=len(sizes))
    g = motion.global_poses()[t_all].copy()
    g[:, :3] += rng.uniform(-2.0, 2.0, size=(len(sizes), 3))
    a = motion.rotations[t_all] + rng.normal(scale=0.1, size=motion.rotations[t_all].shape)
    clouds = []
    for t, n in enumerate(sizes):
        if n <= 0:
            clouds.append(g[t, :3] + rng.uniform(3.0, 4.0, size=(-n, 3)))
            continue
        skin, _ = body.sample_skin(g[t], a[t], n - n // 7, rng)
        cloud = skin + rng.normal(scale=rng.choice([0.003, 0.02]), size=skin.shape)
        clouds.append(np.vstack([cloud, skin[: n // 7] + rng.normal(scale=0.2, size=(n // 7, 3))]))
    return g, a, clouds


# float32 from 512 points a frame, float64 below; an empty frame; a frame of outliers only
SIZES = [700, 300, 0, 2600, -40, 515, 5, 1]


@pytest.mark.parametrize("seed", range(3))
def test_attach_frames_equals_one_frame_at_a_time(walk, seed):
    motion, body = walk
    rng = np.random.default_rng(40 + seed)
    g, a, clouds = _frames(motion, body, rng, SIZES)
    frames = FramePoints.of(clouds)
    max_distance_m = [0.05, 0.1, 0.2][seed]
    att = frames.split(body.attach_frames(g, a, frames, max_distance_m=max_distance_m))
    fresh = BodyModel(motion.skeleton)  # kinematics of its own, one pose at a time
    for t in range(len(clouds)):
        np.testing.assert_array_equal(att[t], fresh.attach(g[t], a[t], clouds[t], max_distance_m=max_distance_m))
    assert np.all(att[4] == -1) and len(att[2]) == 0
    assert 0 < np.count_nonzero(att[3] < 0) < len(att[3])


def test_attach_blocks_do_not_change_the_arithmetic(walk):
    """A frame's points are the same blocks whatever the other frames: its attachment and fields are equal
    bit for bit alone, with other frames, and in other chunk sizes."""
    motion, body = walk
    rng = np.random.default_rng(44)
    g, a, clouds = _frames(motion, body, rng, [900, 2100, 640])
    rot, pos, _, _ = body._kinematics_many(g, a)
    form = body._attach_form(rot, pos, 0.1)
    frames = FramePoints.of(clouds)
    part, f = body._attach_segments(frames.points, frames.counts, form, 0.1)
    for t in range(3):
        one = (form[0][t:t + 1], form[1], form[2][t:t + 1], form[3][t:t + 1])
        for chunk in (256, 2048, 4096):
            p1, f1 = body._attach_segments(clouds[t], np.array([len(clouds[t])]), one, 0.1, chunk=chunk)
            np.testing.assert_array_equal(p1, frames.split(part)[t])
            np.testing.assert_array_equal(f1, frames.split(f)[t])


def test_attached_costs_of_frame_points_equal_one_cost_each(walk):
    motion, body = walk
    rng = np.random.default_rng(45)
    g, a, clouds = _frames(motion, body, rng, SIZES)
    costs, attachments = body.attached_costs(g, a, FramePoints.of(clouds), 0.1)
    assert costs[2] == 0.0 and costs[4] == pytest.approx(body.level**2)
    for t in range(len(clouds)):
        cost, att = body.attached_cost(g[t], a[t], clouds[t], 0.1)
        np.testing.assert_array_equal(attachments[t], att)
        assert costs[t] == pytest.approx(cost, rel=1e-12, abs=1e-15)


def test_cost_table_equals_the_frames_attached_one_pair_at_a_time(walk):
    """The phase search's table: every (frame, angle set) pair equals its own one-segment attachment of the
    same points moved into the body's G = 0 frame (and the posed body's cost to float32 rounding)."""
    motion, body = walk
    rng = np.random.default_rng(46)
    g, _, clouds = _frames(motion, body, rng, [200, 0, 200, 150])
    angles = motion.rotations[[5, 40, 90]]
    table = body.attached_cost_table(g, angles, clouds, 0.2)
    assert table.shape == (4, 3) and np.all(table[1] == 0.0)
    for t in (0, 2, 3):
        for k in range(3):
            assert table[t, k] == pytest.approx(body.attached_cost(g[t], angles[k], clouds[t], 0.2)[0],
                                                rel=1e-5, abs=1e-12)


def test_residuals_and_normal_statistics_of_frames_equal_one_frame_each(walk):
    motion, body = walk
    rng = np.random.default_rng(47)
    g, a, clouds = _frames(motion, body, rng, SIZES)
    frames = FramePoints.of(clouds)
    attachment = body.attach_frames(g, a, frames)
    dofs = body.relevant_dofs()
    r_all = body.residuals_frames(g, a, frames, attachment)
    r_ns, twists, moments, weighted = body.normal_statistics_frames(g, a, frames, attachment, dofs)
    assert twists.shape == (len(clouds), len(body.part_names), 6, 6 + len(dofs))
    np.testing.assert_array_equal(r_ns, r_all)
    offset = 0
    for t, att in enumerate(frames.split(attachment)):
        r, e, h, s = body.normal_statistics(g[t], a[t], clouds[t], att, dofs)
        np.testing.assert_array_equal(body.residuals(g[t], a[t], clouds[t], att), r)
        np.testing.assert_allclose(r_all[offset:offset + len(r)], r, rtol=1e-10, atol=0)
        offset += len(r)
        for batched, one in ((twists[t], e), (moments[t], h), (weighted[t], s)):
            np.testing.assert_allclose(batched, one, rtol=0, atol=1e-10 * max(np.abs(one).max(), 1e-300))
        if len(r) == 0:
            assert not moments[t].any() and not weighted[t].any()
    assert offset == len(r_all)


@pytest.fixture(scope="module")
def sequence():
    """Six frames on the generic body with the motion model: one empty, one whose points are all outliers."""
    return body_clouds.model_sequence([600, 250, 0, 800, -30, 300], height_m=1.45, seed=48, travel_m=0.6,
                                      root_z_m=0.9, heading=0.3, phase0=0.1, phase_step=0.05)


def _frame_by_frame_normal(body, g, angles, clouds, attachments, dofs, scales, blocks):
    """Σ_t s_t² (J_tᵀJ_t, J_tᵀr_t) with J_t = [J_global, J_dofs] @ blocks[t] from residuals_and_jacobian,
    each frame's columns given by blocks[t] = (columns (q,), map (6 + K, q))."""
    pieces = []
    for t in range(len(clouds)):
        r, jg, jd = body.residuals_and_jacobian(g[t], angles[t], clouds[t], attachments[t], dofs)
        columns, chain = blocks[t]
        jac = np.hstack([jg, jd]) @ chain * scales[t]
        pieces.append((columns, jac.T @ jac, jac.T @ (r * scales[t])))
    return pieces


def test_sequence_normal_equations_equal_a_frame_by_frame_assembly(sequence):
    model, body, clouds, g, mu, alpha = sequence
    window = np.array([0, 0, 0, 1, 1, 1])
    problem = SequenceProblem(body, model, clouds, window)
    x = problem.pack(g + 0.01, mu + 0.01, np.tile(alpha, (2, 1)))
    problem.reattach(x)
    assert np.all(problem.attachments[4] == -1) and len(problem.attachments[2]) == 0
    r, jtj, jtr = problem.normal_equations(x)
    np.testing.assert_allclose(r, problem.residuals(x), rtol=1e-12, atol=0)
    _, jac = problem.residuals_and_jacobian(x)
    rj, _ = problem.residuals_and_jacobian(x)
    np.testing.assert_allclose(jtj, (jac.T @ jac).toarray(), rtol=0, atol=1e-10 * np.abs(jtj).max())
    np.testing.assert_allclose(jtr, jac.T @ rj, rtol=0, atol=1e-10 * np.abs(jtr).max())
    # and assembled by hand: E ∂θ/∂(μ, α) per frame, scattered into the columns of G_t, μ_t, α^{w(t)}
    t_count, m = len(clouds), model.n_components
    _, _, alpha_t, angles = problem.frame_angles(x)
    dmu = model.dtheta_dphase(problem.unpack(x)[1], alpha_t)
    dalpha = model.dtheta_dcoefficients(problem.unpack(x)[1])
    n_dofs = len(problem.dofs)
    blocks = []
    for t in range(t_count):
        chain = np.zeros((6 + n_dofs, 7 + m))
        chain[:6, :6] = np.eye(6)
        chain[6:, 6] = dmu[t]
        chain[6:, 7:] = dalpha[t]
        blocks.append((np.concatenate([6 * t + np.arange(6), [6 * t_count + t],
                                       7 * t_count + window[t] * m + np.arange(m)]), chain))
    ref_jtj = problem._prior_normal.copy()
    prior_r = problem._prior_matrix @ x - problem._prior_offset
    ref_jtr = problem._prior_matrix.T @ prior_r
    g_t = problem.unpack(x)[0]
    for columns, a_t, v_t in _frame_by_frame_normal(body, g_t, angles, clouds, problem.attachments, problem.dofs,
                                                    problem._scales(), blocks):
        ref_jtj[np.ix_(columns, columns)] += a_t
        ref_jtr[columns] += v_t
    np.testing.assert_allclose(jtj, ref_jtj, rtol=0, atol=1e-10 * np.abs(ref_jtj).max())
    np.testing.assert_allclose(jtr, ref_jtr, rtol=0, atol=1e-10 * np.abs(ref_jtr).max())
    costs = problem.frame_costs(x)
    for t in range(t_count):
        rt = body.residuals(g_t[t], angles[t], clouds[t], problem.attachments[t])
        assert costs[t] == pytest.approx(float(rt @ rt) / max(len(rt), 1), rel=1e-12, abs=1e-300)


def test_refine_normal_equations_equal_a_frame_by_frame_assembly(sequence):
    model, body, clouds, g, mu, alpha = sequence
    theta_model = model.theta(mu, alpha)
    weights = np.array([1.0, 0.1, 1.0, 1.0, 1.0, 0.5])
    problem = SequenceRefineProblem(body, model, clouds, theta_model, stiffness=0.1, smoothness=0.5,
                                    frame_weights=weights)
    x = problem.pack(g + 0.01, theta_model + 0.02)
    problem.reattach(x)
    r, jtj, jtr = problem.normal_equations(x)
    np.testing.assert_allclose(r, problem.residuals(x), rtol=1e-12, atol=0)
    t_count, k = len(clouds), problem.n_dofs
    _, _, angles = problem.frame_angles(x)
    blocks = [(np.concatenate([6 * t + np.arange(6), 6 * t_count + k * t + np.arange(k)]), np.eye(6 + k))
              for t in range(t_count)]
    prior_r = problem._prior_matrix @ x - problem._prior_offset
    ref_jtj = problem._prior_normal.toarray()
    ref_jtr = problem._prior_matrix.T @ prior_r
    for columns, a_t, v_t in _frame_by_frame_normal(body, problem.unpack(x)[0], angles, clouds, problem.attachments,
                                                    model_dofs(model, body.skeleton), problem._scales(), blocks):
        ref_jtj[np.ix_(columns, columns)] += a_t
        ref_jtr[columns] += v_t
    np.testing.assert_allclose(jtj.toarray(), ref_jtj, rtol=0, atol=1e-10 * np.abs(ref_jtj).max())
    np.testing.assert_allclose(jtr, ref_jtr, rtol=0, atol=1e-10 * np.abs(ref_jtr).max())


def test_reattach_redoes_only_the_frames_that_moved(sequence):
    model, body, clouds, g, mu, alpha = sequence
    problem = SequenceProblem(body, model, clouds, np.zeros(len(clouds), dtype=int))
    x = problem.pack(g, mu, alpha[None])
    problem.reattach(x)
    _, _, _, angles = problem.frame_angles(x)
    for t in range(len(clouds)):
        np.testing.assert_array_equal(problem.attachments[t], body.attach(g[t], angles[t], clouds[t]))
    moved = g.copy()
    moved[3, 0] += 0.05  # frame 3 moves 5 cm, the others not at all
    x2 = problem.pack(moved, mu, alpha[None])
    stale = [a.copy() for a in problem.attachments]
    problem.attachments[0][:] = 7  # a frame that did not move keeps whatever it holds
    problem.reattach(x2)
    assert np.all(problem.attachments[0] == 7)
    np.testing.assert_array_equal(problem.attachments[3], body.attach(moved[3], angles[3], clouds[3]))
    assert not np.array_equal(problem.attachments[3], stale[3])
    for t in (1, 2, 4, 5):
        np.testing.assert_array_equal(problem.attachments[t], stale[t])

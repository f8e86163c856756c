"""tracking.frame_terms: the sequence problems' data terms kept block by block in the pool's processes give
the one-process problem's merits, attachments and normal equations, bit for bit; releasing them frees the
workers' stores."""

import pickle

import body_clouds
import numpy as np
import pytest

from tracking.frame_terms import FrameBlocks, Outlines, SequenceSlice
from tracking.parallel import FramePool, Shared
from tracking.problem import SequenceProblem, SequenceRefineProblem, model_dofs


@pytest.fixture(scope="module")
def walk():
    return body_clouds.model_sequence([250 + 40 * t for t in range(7)], height_m=1.6, seed=5, travel_m=0.6,
                                      root_z_m=0.95, heading=-0.2, phase0=0.05, phase_step=0.07)


@pytest.fixture(scope="module")
def pool():
    with FramePool(workers=1) as p:
        if p.workers == 0:
            pytest.skip("no fork on this platform")
        yield p


def _evaluations(problem, xs):
    """merit, reattach and both reduced evaluations along a few points, as the solver calls them."""
    out = []
    for x in xs:
        out.append(problem.merit(x))
        problem.reattach(x)  # at a merit's x: that merit's attachment
        out.extend(problem.reduced_normal_equations(x))
        out.append(problem.reduced_residuals(x + 1e-3))
        out.append(np.concatenate(problem.attachments))
    moved = xs[-1] + 2e-2
    problem.reattach(moved)  # not a merit's x: the frames that moved are attached again
    out.append(np.concatenate(problem.attachments))
    out.append(problem.frame_costs(moved) if hasattr(problem, "frame_costs") else problem.reduced_residuals(moved))
    return out


def _assert_same(a, b):
    assert len(a) == len(b)
    for u, v in zip(a, b, strict=True):
        u = u.toarray() if hasattr(u, "toarray") else np.asarray(u)
        v = v.toarray() if hasattr(v, "toarray") else np.asarray(v)
        np.testing.assert_array_equal(u, v)


def test_batch_problem_in_two_processes_is_the_one_process_problem(walk, pool):
    model, body, clouds, g, mu, alpha = walk
    window = np.array([0, 0, 0, 1, 1, 1, 1])
    weights = np.linspace(0.5, 1.0, len(clouds))
    results = []
    for p in (None, pool):
        with SequenceProblem(body, model, clouds, window, frame_weights=weights, pool=p) as problem:
            x = problem.pack(g, mu, np.stack([alpha, alpha + 0.1]))
            problem.reattach(x)
            if p is not None:
                assert len(problem._terms.blocks) == 2
            results.append(_evaluations(problem, [x, x + 1e-3, x - 2e-3]))
    _assert_same(*results)


def test_refine_problem_in_two_processes_is_the_one_process_problem(walk, pool):
    model, body, clouds, g, mu, alpha = walk
    theta = model.theta(mu, alpha)
    lost = [c if t != 2 else c[:0] for t, c in enumerate(clouds)]  # a lost frame: no points, no block
    pool.share(clouds)
    results = []
    for p in (None, pool):
        with SequenceRefineProblem(body, model, lost, theta, stiffness=0.1, smoothness=0.5, pool=p,
                                   source=SequenceSlice(clouds, 0)) as problem:
            x = problem.pack(g, theta + 0.01)
            problem.reattach(x)
            results.append(_evaluations(problem, [x, x + 1e-3]))
    _assert_same(*results)


@pytest.mark.parametrize("along_sight", [False, True])
def test_reduced_evaluations_have_the_norm_of_the_point_residuals(walk, pool, along_sight):
    # the point residuals (for checks) are what the blocks sum, also measured along the lines of sight
    model, body, clouds, g, mu, alpha = walk
    sight_origin = g[0, :3] + np.array([0.3, -4.0, 0.2]) if along_sight else None
    problem = SequenceProblem(body, model, clouds, np.zeros(len(clouds), dtype=int), pool=pool,
                              sight_origin=sight_origin)
    x = problem.pack(g, mu, alpha[None])
    problem.reattach(x)
    r, jtj, jtr = problem.normal_equations(x)
    short, jtj2, jtr2 = problem.reduced_normal_equations(x)
    assert len(short) < len(r)
    np.testing.assert_allclose(short @ short, r @ r, rtol=1e-12)
    np.testing.assert_array_equal(jtj, jtj2)
    np.testing.assert_array_equal(jtr, jtr2)
    np.testing.assert_allclose(problem.reduced_residuals(x) @ problem.reduced_residuals(x), r @ r, rtol=1e-12)
    problem.close()


def test_blocks_from_the_shared_clouds_and_their_release(walk, pool):
    model, body, clouds, g, mu, alpha = walk
    pool.share(clouds)
    before = pool.worker_keys()
    dofs = model_dofs(model, body.skeleton)
    for start in range(3):  # chunks of a sequence, one problem after another: the workers' stores do not grow
        chunk = clouds[start:start + 4]
        with FrameBlocks(body, chunk, max_distance_m=0.1, tolerance_m=0.003, dofs=dofs, pool=pool,
                         source=SequenceSlice(clouds, start)) as blocks:
            assert [len(k) for k in pool.worker_keys()] == [len(k) + 1 for k in before]
            angles = model.joint_angles(model.theta(mu[start:start + 4], alpha), body.skeleton)
            blocks.reattach(g[start:start + 4], angles)
            expected = np.concatenate([body.attach(g[start + t], angles[t], chunk[t]) for t in range(4)])
            np.testing.assert_array_equal(blocks.attachment(), expected)
        assert pool.worker_keys() == before
    with pytest.raises(ValueError, match="not the problem's"):  # a source that does not hold the chunk's clouds
        FrameBlocks(body, clouds[:4], max_distance_m=0.1, tolerance_m=0.003, dofs=dofs, pool=pool,
                    source=SequenceSlice(clouds, 2))
    assert pool.worker_keys() == before  # nothing half-built left


def test_a_handle_crosses_the_pipe_as_its_key():
    handle = Shared(7, np.zeros(100_000))
    assert len(pickle.dumps(handle)) < 200 and pickle.loads(pickle.dumps(handle)).key == 7


def test_a_released_share_is_forgotten_here_and_in_the_workers(pool):
    data = [np.arange(5.0), np.arange(3.0)]
    before = pool.worker_keys()
    handle = pool.share(data)
    assert pool.is_shared(data) and [len(k) for k in pool.worker_keys()] == [len(k) + 1 for k in before]
    pool.release(handle)
    assert not pool.is_shared(data) and pool.worker_keys() == before


ORIGIN = np.array([3.0, -2.0, 1.2])


def _outlines(clouds, seed=9):
    """Rays from ORIGIN past some of each frame's points (a few centimetres aside): T × (K_t, 3)."""
    rng = np.random.default_rng(seed)
    rays = []
    for c in clouds:
        aim = c[rng.choice(len(c), 40)] + rng.normal(scale=0.03, size=(40, 3))
        rays.append((aim - ORIGIN) / np.linalg.norm(aim - ORIGIN, axis=1, keepdims=True))
    return Outlines(ORIGIN, tuple(rays))


def test_outline_rays_in_two_processes_are_the_one_process_problem(walk, pool):
    # a chunk from frame 2 on, its blocks built from the shared sequence and its shared outlines in the worker
    model, body, clouds, g, mu, alpha = walk
    outlines = _outlines(clouds)
    pool.share(clouds)
    pool.share(outlines)
    chunk = slice(2, 7)
    results = []
    for p in (None, pool):
        with SequenceProblem(body, model, clouds[chunk], np.array([0, 0, 1, 1, 1]), pool=p,
                             source=SequenceSlice(clouds, 2, outlines), outlines=outlines.frames(chunk)) as problem:
            x = problem.pack(g[chunk], mu[chunk], np.stack([alpha, alpha + 0.1]))
            problem.reattach(x)
            results.append(_evaluations(problem, [x, x + 1e-3, x - 2e-3]))
            # the attachments gathered line up with the clouds (the outline points are the blocks' own)
            assert [len(a) for a in problem.attachments] == [len(c) for c in clouds[chunk]]
    _assert_same(*results)
    with SequenceProblem(body, model, clouds, np.zeros(7, dtype=int)) as plain:
        x = plain.pack(g, mu, alpha[None])
        plain.reattach(x)
        without = plain.reduced_residuals(x)
    with SequenceProblem(body, model, clouds, np.zeros(7, dtype=int), outlines=outlines) as held:
        held.reattach(x)
        assert not np.allclose(held.reduced_residuals(x)[:7], without[:7])  # the rays count


def test_outline_points_ride_their_rays_to_where_they_pass_the_body(walk):
    model, body, clouds, g, mu, alpha = walk
    outlines = _outlines(clouds[:3])
    dofs = model_dofs(model, body.skeleton)
    angles = model.joint_angles(model.theta(mu[:3], alpha), body.skeleton)
    with FrameBlocks(body, clouds[:3], max_distance_m=0.1, tolerance_m=0.003, dofs=dofs, outlines=outlines) as blocks:
        for shift in (0.0, 0.05):  # placed again at every re-attachment, wherever the body went
            moved = g[:3] + [shift, 0, 0, 0, 0, 0]
            blocks.reattach(moved, angles)
            blocks.sums(moved, angles)  # the pending re-attachment done
            terms = blocks.here
            held = terms.frames.points[terms._outline.rows]
            rays = np.concatenate(outlines.rays)
            np.testing.assert_allclose(np.cross(held - ORIGIN, rays), 0.0, atol=1e-9)
            frame = np.repeat(np.arange(3), [len(r) for r in outlines.rays])
            np.testing.assert_allclose(held, body.closest_on_rays(moved, angles, ORIGIN, rays, frame))
            expected = np.concatenate([body.attach(moved[t], angles[t], held[frame == t]) for t in range(3)])
            np.testing.assert_array_equal(terms.attachment[terms._outline.rows], expected)
    with pytest.raises(ValueError, match="outline rays"):
        FrameBlocks(body, clouds[:3], max_distance_m=0.1, tolerance_m=0.003, dofs=dofs, outlines=_outlines(clouds))

"""Phase search: the cost table finds the sampled phase; the dynamic programme recovers known paths."""

import numpy as np
import pytest

from tracking.body import BodyModel
from tracking.motion_model import load_motion_model
from tracking.phase_search import best_phase_path, phase_cost_table
from tracking.skeleton import generic_skeleton


@pytest.fixture(scope="module")
def setting():
    skeleton = generic_skeleton(1.0)
    return BodyModel(skeleton), load_motion_model("multi")


def test_table_prefers_the_sampled_phase(setting):
    body, model = setting
    rng = np.random.default_rng(4)
    alpha = [model.cycle_coefficients[np.array(model.cycle_activity) == a].mean(axis=0) for a in model.activities]
    true_phase = np.array([0.1, 0.35, 0.6, 0.85])
    angles = model.joint_angles(model.theta(true_phase, alpha[0]), body.skeleton)
    g = np.tile([0.0, 0.0, 0.95, 0.0, 0.0, 0.0], (4, 1))
    clouds = [body.sample_skin(g[t], angles[t], 250, rng)[0] for t in range(4)]
    table = phase_cost_table(body, model, clouds, g, np.zeros(4, dtype=bool), alpha, 20, 0.2)
    assert table.shape == (len(alpha), 4, 20)
    best = np.argmin(table[0], axis=1) / 20
    error = np.abs((best - true_phase + 0.5) % 1.0 - 0.5)
    assert np.all(error <= 0.05 + 1e-9)


def _table_for(phases, activity, n_act=2, k=24, noise=0.02, seed=0):
    """A synthetic cost table: squared periodic phase distance to the truth, lower for the true activity."""
    rng = np.random.default_rng(seed)
    grid = np.arange(k) / k
    d = (grid[None, :] - (phases % 1.0)[:, None] + 0.5) % 1.0 - 0.5
    table = np.empty((n_act, len(phases), k))
    for a in range(n_act):
        table[a] = 20 * d**2 + np.where(activity == a, 0.0, 0.15)[:, None]
    return table + rng.normal(0, noise, table.shape)


def test_dynamic_programme_recovers_a_walk_to_run_path():
    t = np.arange(30)
    activity = (t >= 14).astype(int)
    rate = np.where(activity == 0, 0.07, 0.1)
    phases = 0.3 + np.concatenate([[0.0], np.cumsum(rate[1:])])
    table = _table_for(phases, activity)
    path = best_phase_path(table, [(0.05, 0.09), (0.08, 0.13)], rate_penalty=0.01, switch_penalty=0.3)
    assert np.array_equal(path.activity, activity)
    error = np.abs((path.phases - phases + 0.5) % 1.0 - 0.5)
    assert error.max() < 0.03
    assert np.all(np.diff(path.phases) > 0)


def test_dynamic_programme_ignores_lost_frames_and_honours_a_given_first_phase():
    t = np.arange(20)
    phases = 0.8 + 0.075 * t
    table = _table_for(phases, np.zeros(20, dtype=int), n_act=1)
    table[:, 6:10] = np.nan   # lost frames: no evidence, the path continues through them
    path = best_phase_path(table, [(0.05, 0.1)], rate_penalty=0.01, switch_penalty=1.0)
    assert np.abs((path.phases - phases + 0.5) % 1.0 - 0.5).max() < 0.03
    forced = best_phase_path(table, [(0.05, 0.1)], rate_penalty=0.01, switch_penalty=1.0, first_phase=0.3)
    assert abs(forced.phases[0] % 1.0 - 0.3) < 1e-9


def test_one_sided_speeds_do_not_straddle_a_change_of_pace():
    # a root track running at 3.5 m/s for 9 frames, then walking at 1.5 m/s (14 fps): the centred window mixes
    # the two paces about the change; the half-windows before and after each frame see each pace alone
    from tracking.tracker import _local_speed

    fps, t = 14.0, np.arange(18)
    x = np.where(t < 9, 3.5 * t / fps, 3.5 * 8 / fps + 1.5 * (t - 8) / fps)
    centres, valid = np.stack([x, np.zeros_like(x)], axis=1), np.ones(18, bool)
    centred = _local_speed(centres, valid, fps)
    before, after = (_local_speed(centres, valid, fps, side=s) for s in (-1, 1))
    assert 1.8 < centred[9] < 3.2                      # a pace of neither activity
    np.testing.assert_allclose(before[1:9], 3.5, atol=1e-9)  # frames 1–8: only running frames behind them
    np.testing.assert_allclose(after[8:17], 1.5, atol=1e-9)  # frames 8–16: only walking ahead of them
    assert before[0] == centred[0] and after[17] == centred[17]  # one frame on that side: the whole window
    np.testing.assert_allclose(centred[:2], 3.5, atol=1e-9)  # far from the change the windows agree

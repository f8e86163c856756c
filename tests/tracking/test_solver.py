"""Levenberg–Marquardt on problems with known minima."""

import numpy as np
import pytest
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from tracking.solver import _banded_solve, levenberg_marquardt


def _rosenbrock():
    def residuals(x):
        return np.array([10 * (x[1] - x[0] ** 2), 1 - x[0]])

    def both(x):
        return residuals(x), np.array([[-20 * x[0], 10.0], [-1.0, 0.0]])

    return residuals, both


def test_rosenbrock_converges_to_the_minimum():
    residuals, both = _rosenbrock()
    result = levenberg_marquardt(residuals, both, np.array([-1.2, 1.0]), max_iterations=200, ftol=1e-12)
    np.testing.assert_allclose(result.x, [1.0, 1.0], atol=1e-5)
    assert result.success
    assert all(a >= b for a, b in zip(result.cost_history, result.cost_history[1:], strict=False))


def test_sparse_linear_least_squares_matches_lstsq():
    rng = np.random.default_rng(0)
    a = sp.random(200, 30, density=0.2, random_state=1, format="csr") + sp.eye(200, 30)
    b = rng.normal(size=200)

    def residuals(x):
        return a @ x - b

    result = levenberg_marquardt(residuals, lambda x: (residuals(x), a), np.zeros(30), max_iterations=50,
                                 ftol=1e-14, initial_damping=1e-8)
    expected = np.linalg.lstsq(a.toarray(), b, rcond=None)[0]
    np.testing.assert_allclose(result.x, expected, atol=1e-6)


def test_on_accept_is_called_after_each_accepted_step():
    residuals, both = _rosenbrock()
    seen = []
    result = levenberg_marquardt(residuals, both, np.array([-1.2, 1.0]), max_iterations=10, on_accept=seen.append)
    assert len(seen) == len(result.cost_history) - 1
    np.testing.assert_allclose(seen[-1], result.x)


def test_merit_lengthens_a_short_step_while_it_keeps_decreasing():
    # a surrogate whose Jacobian is ten times too steep: its Gauss–Newton step from 0 goes a tenth of the
    # way to the minimum at 5; the merit (the true objective) lets the solver lengthen it to 2δ, 4δ, 8δ
    def residuals(x):
        return 0.1 * (x - 5.0)

    def both(x):
        return residuals(x), np.array([[1.0]])

    calls = []

    def merit(x):
        calls.append(float(x[0]))
        return float((x[0] - 5.0) ** 2)

    plain = levenberg_marquardt(residuals, both, np.zeros(1), max_iterations=1)
    longer = levenberg_marquardt(residuals, both, np.zeros(1), max_iterations=1, merit=merit)
    assert plain.x[0] == pytest.approx(0.5, rel=1e-2)
    # the merit at x0, then 1δ, 2δ, 4δ, 8δ all decrease (x = 0.5, 1, 2, 4); 16δ is beyond max_extrapolation = 8
    assert longer.x[0] == pytest.approx(4.0, rel=1e-2)
    assert calls == pytest.approx([0.0, 0.5, 1.0, 2.0, 4.0], rel=1e-2)


def test_the_merit_decides_whether_a_step_is_taken():
    # the surrogate residuals fall towards 5, the merit rises that way (its minimum is at −1): no step is
    # taken, however damped, and the residuals are never evaluated
    def residuals(x):
        raise AssertionError("the residuals are not evaluated when a merit is given")

    def both(x):
        return 0.1 * (x - 5.0), np.array([[1.0]])

    result = levenberg_marquardt(residuals, both, np.zeros(1), max_iterations=5,
                                 merit=lambda x: float((x[0] + 1.0) ** 2))
    assert result.x[0] == 0.0
    assert result.status == 2


def test_a_merit_step_converges_where_the_merit_stops_decreasing():
    # surrogate and merit agree on the minimum at 1; the merit's relative decrease ends the fit
    def both(x):
        return x - 1.0, np.array([[1.0]])

    result = levenberg_marquardt(lambda x: x - 1.0, both, np.zeros(1), max_iterations=20, ftol=1e-6,
                                 merit=lambda x: float((x[0] - 1.0) ** 2) + 0.5)
    assert result.x[0] == pytest.approx(1.0, abs=1e-3)
    assert result.success


def test_merit_stops_lengthening_where_it_rises():
    def residuals(x):
        return 0.1 * (x - 1.0)

    def both(x):
        return residuals(x), np.array([[1.0]])

    result = levenberg_marquardt(residuals, both, np.zeros(1), max_iterations=1,
                                 merit=lambda x: float((x[0] - 1.0) ** 2))
    # steps 0.1, 0.2, 0.4, 0.8 decrease; x = 1.6 (16·0.1) is never tried, 0.8 is kept
    assert result.x[0] == pytest.approx(0.8, rel=1e-2)


def test_banded_solve_matches_sparse_lu():
    rng = np.random.default_rng(3)
    n_frames, k = 7, 5
    blocks = []
    for _ in range(n_frames):
        b = rng.normal(size=(k + 2, k))
        blocks.append(b.T @ b)
    a = sp.block_diag(blocks).tolil()
    for t in range(n_frames - 1):  # neighbouring frames coupled
        i, j = t * k + rng.integers(k), (t + 1) * k + rng.integers(k)
        a[i, j] = a[j, i] = 0.1
    order = rng.permutation(n_frames * k)
    a = a.tocsr()[order][:, order]  # scattered unknowns; ``inverse`` puts them back frame by frame
    inverse = np.argsort(order)
    rhs = rng.normal(size=n_frames * k)
    np.testing.assert_allclose(_banded_solve(a, rhs, inverse), spla.spsolve(a.tocsc(), rhs), rtol=1e-9, atol=1e-12)


def test_no_damped_retries_once_the_linear_model_gains_nothing():
    # started at the minimum: the first step is tried and fails; a retry that the linear model says gains less
    # than ftol of the cost is not evaluated (each would have cost a merit, a re-attachment of every frame)
    calls = []

    def merit(x):
        calls.append(float(x[0]))
        return float((x[0] - 1.0) ** 2) + 1.0

    def both(x):
        return np.array([x[0] - 1.0, 1.0]), np.array([[1.0], [0.0]])

    result = levenberg_marquardt(lambda x: both(x)[0], both, np.ones(1), max_iterations=5, merit=merit)
    assert result.status == 2 and result.x[0] == 1.0
    assert len(calls) == 3  # the merit at x0, then the first step and its doubling; no retry (8 before)

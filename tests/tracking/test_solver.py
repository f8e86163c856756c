"""Levenberg–Marquardt on problems with known minima."""

import numpy as np
import scipy.sparse as sp

from tracking.solver import levenberg_marquardt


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

"""Levenberg–Marquardt for the tracking problems (the "standard least-squares technique" of §4, [16]).

The problem is two callables, like ``scipy.optimize.least_squares``: ``residuals(x) -> r (m,)`` and
``residuals_and_jacobian(x) -> (r (m,), J (m, n))``, J dense or ``scipy.sparse`` (or, for problems
with block structure, ``normal_equations(x) -> (r, JᵀJ, Jᵀr)``). Only ‖r‖² is used of r, so a problem may
return any vector of that norm (the sequence problems' reduced residuals: one entry per frame,
:mod:`tracking.problem`). Each iteration solves

    (JᵀJ + λ·diag(JᵀJ)) δ = −Jᵀ r                                                      (LM step)

and accepts ``x + δ`` when the cost ½‖r‖² decreases (λ ← λ/4), else retries with λ ← 4λ, unless the linear
model's decrease −(Jᵀr·δ + ½ δᵀJᵀJ δ) of that retry is below ``ftol`` of the cost (at a minimum). Because the
attachment of data points to body parts (Eq. 3) changes with the pose, an optional ``on_accept(x)``
hook re-attaches after every accepted step; the next cost is then measured with the new attachment.
Converged when the relative decrease of the cost or the relative step is below tolerance.

With a ``merit(x)`` (the problem's true objective, its points re-attached at ``x``), the merit decides
instead: the step is lengthened (2δ, 4δ, … up to ``max_extrapolation``·δ, starting from the previous
step's lengthening, see ``_lengthen``) while the merit keeps decreasing, and accepted when the merit there
is below the merit at x (else λ ← 4λ); the convergence test takes the merit's relative decrease. The
attachment moves with the pose, and the Gauss–Newton step of the fixed-attachment residuals undershoots —
points far outside the skin sit where the field has flattened (f ≈ 0), barely pull, and without the
lengthening the pose creeps towards them by one or two per cent of the cost per iteration. (Accepting by
the fixed-attachment cost first, then lengthening by the merit, evaluated the data terms once more a step:
over the nine sequences of ``benchmarks/tracking.py``, 139–143 → 112–113 ms a frame with the same accuracy,
benchmarks/README.md, session 15.) ``residuals`` is then not called.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
import scipy.linalg as sla
import scipy.sparse as sp
import scipy.sparse.linalg as spla


@dataclass(frozen=True)
class Result:
    """Outcome of :func:`levenberg_marquardt`. cost = ½‖r‖² at ``x``; status > 0 means converged."""

    x: np.ndarray
    cost: float
    iterations: int
    nfev: int
    njev: int
    status: int
    message: str
    cost_history: tuple[float, ...] = field(default=())

    @property
    def success(self) -> bool:
        return self.status > 0


def _banded_solve(a: sp.spmatrix, rhs: np.ndarray, order: np.ndarray) -> np.ndarray:
    """a x = rhs for a symmetric positive definite sparse ``a`` that is banded once its unknowns are put in
    ``order`` (a permutation): a banded Cholesky (LAPACK pbsv) of the (bandwidth + 1, n) upper band.
    LinAlgError when ``a`` is not positive definite."""
    n = len(rhs)
    inverse = np.empty(n, dtype=np.intp)
    inverse[order] = np.arange(n)
    coo = a.tocoo()
    row, col = inverse[coo.row], inverse[coo.col]
    upper = row <= col
    row, col = row[upper], col[upper]
    width = int((col - row).max(initial=0))
    band = np.zeros((width + 1, n))
    band[width + row - col, col] = coo.data[upper]
    y = sla.solveh_banded(band, rhs[order], check_finite=False)
    out = np.empty(n)
    out[order] = y
    return out


def _solve(jtj, g: np.ndarray, damping: float, band_order: np.ndarray | None = None) -> np.ndarray:
    if sp.issparse(jtj):
        d = jtj.diagonal()
        scale = np.maximum(d, 1e-9 * max(float(d.max(initial=0.0)), 1e-12))
        a = jtj + sp.diags(damping * scale)
        if band_order is not None:
            try:
                return _banded_solve(a, -g, band_order)
            except np.linalg.LinAlgError:
                pass
        return spla.spsolve(a.tocsc(), -g)
    d = np.diag(jtj)
    scale = np.maximum(d, 1e-9 * max(float(d.max(initial=0.0)), 1e-12))
    a = jtj + np.diag(damping * scale)
    try:
        return np.linalg.solve(a, -g)
    except np.linalg.LinAlgError:
        return np.linalg.lstsq(a, -g, rcond=None)[0]


def _lengthen(merit: Callable[[np.ndarray], float], x: np.ndarray, step: np.ndarray, longest: float,
              first: float, reference: float | None, nfev: int, grow: bool = True
              ) -> tuple[np.ndarray, float, float, int]:
    """x + s·δ for s among 1, 2, 4, … ≤ ``longest``: from ``first`` (the scale the previous step chose),
    doubled while ``merit`` keeps decreasing; halved instead (down to 1) while the merit at ``first`` is not
    below ``reference`` (the merit at x, when known) and keeps decreasing. Returns the point, its scale, its
    merit and the evaluation count. Late steps of one problem tend to want the same lengthening (about 2×
    in the batch fits), so starting there saves one merit evaluation (a re-attachment of every frame) a
    step. ``grow=False``: no doubling tried."""
    scale = min(max(first, 1.0), longest)
    best = merit(x + scale * step)
    nfev += 1
    grown = False
    while grow and 2.0 * scale <= longest:
        value = merit(x + 2.0 * scale * step)
        nfev += 1
        if not value < best:
            break
        best, scale, grown = value, 2.0 * scale, True
    if not grown and reference is not None and not best < reference:
        while scale > 1.0:
            value = merit(x + 0.5 * scale * step)
            nfev += 1
            if not value < best:
                break
            best, scale = value, 0.5 * scale
    return x + scale * step, scale, best, nfev


def levenberg_marquardt(
    residuals: Callable[[np.ndarray], np.ndarray],
    residuals_and_jacobian: Callable[[np.ndarray], tuple[np.ndarray, object]] | None,
    x0: np.ndarray,
    *,
    normal_equations: Callable[[np.ndarray], tuple[np.ndarray, np.ndarray, np.ndarray]] | None = None,
    max_iterations: int = 15,
    initial_damping: float = 1e-3,
    ftol: float = 1e-4,
    xtol: float = 1e-6,
    on_accept: Callable[[np.ndarray], None] | None = None,
    max_retries: int = 8,
    merit: Callable[[np.ndarray], float] | None = None,
    max_extrapolation: float = 8.0,
    extrapolate_from_last: bool = False,
    band_order: np.ndarray | None = None,
) -> Result:
    """Minimise ½‖r(x)‖² from ``x0`` (n,); given ``merit(x)``, the merit, with r its surrogate of fixed
    attachment (the module docstring).

    ``normal_equations(x) -> (r, JᵀJ, Jᵀr)`` may replace ``residuals_and_jacobian`` for problems that
    assemble the normal equations block by block without forming J. ``merit``: evaluated at x0 first, then
    at each trial step; ``extrapolate_from_last``: start each lengthening from the previous step's (else from 1),
    and try doubling it only every other step or after a step whose lengthening grew.
    ``band_order``: a permutation of the unknowns that makes a sparse JᵀJ banded (e.g. frame by frame):
    the steps are then solved by a banded Cholesky instead of a general sparse LU.
    """
    if (residuals_and_jacobian is None) == (normal_equations is None):
        raise ValueError("give exactly one of residuals_and_jacobian and normal_equations")

    def linearise(x):
        if normal_equations is not None:
            return normal_equations(x)
        r, jac = residuals_and_jacobian(x)
        jtj = jac.T @ jac
        if sp.issparse(jtj):
            jtj = sp.csr_matrix(jtj)
        return r, jtj, np.asarray(jac.T @ r).ravel()

    x = np.array(x0, dtype=float)
    r, jtj, g = linearise(x)
    nfev, njev = 1, 1
    cost = 0.5 * float(r @ r)
    history = [cost]
    damping = initial_damping
    scale, merit_x, grew = 1.0, None, False  # the last lengthening, the merit at x (see _lengthen)
    status, message = 0, "maximum number of iterations reached"
    iteration = 0
    while iteration < max_iterations:
        iteration += 1
        if not np.all(np.isfinite(g)):
            status, message = -1, "non-finite gradient"
            break
        accepted = False
        if merit is not None and merit_x is None:
            merit_x = merit(x)
            nfev += 1
        grow = not extrapolate_from_last or iteration % 2 == 1 or grew
        first = scale if extrapolate_from_last else 1.0
        for retry in range(max_retries):
            step = _solve(jtj, g, damping, band_order)
            if retry and -(g @ step + 0.5 * step @ (jtj @ step)) < ftol * cost:
                break  # a retry that the linear model says gains too little to pass the test below: at a minimum
            if merit is None:
                x_new = x + step
                r_new = residuals(x_new)
                nfev += 1
                reference, value = cost, 0.5 * float(r_new @ r_new)
            else:
                reference = merit_x
                x_new, scale_new, value, nfev = _lengthen(merit, x, step, max_extrapolation, first, merit_x, nfev,
                                                          grow)
            if np.isfinite(value) and value < reference:
                accepted = True
                break
            damping *= 4.0
            first, grow = 1.0, False  # the damped retry from δ itself
        if not accepted:
            status, message = 2, "no decrease along the damped step (at a minimum)"
            break
        if merit is not None:
            grew = scale_new > scale
            scale, merit_x = scale_new, value
        decrease = (reference - value) / max(reference, 1e-300)
        small_step = np.linalg.norm(x_new - x) <= xtol * (np.linalg.norm(x) + xtol)
        x = x_new
        damping = max(damping / 4.0, 1e-9)
        if on_accept is not None:
            on_accept(x)
        r, jtj, g = linearise(x)
        nfev += 1
        njev += 1
        cost = 0.5 * float(r @ r)
        history.append(cost)
        if decrease < ftol:
            status, message = 1, "relative decrease of the cost below ftol"
            break
        if small_step:
            status, message = 3, "relative step below xtol"
            break
    return Result(x=x, cost=cost, iterations=iteration, nfev=nfev, njev=njev, status=status, message=message,
                  cost_history=tuple(history))

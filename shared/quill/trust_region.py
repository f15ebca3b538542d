"""The bounded least-squares solver of the lognormal extraction, without SciPy's wrappers.

`trf(fun, jac, x0, lb, ub, ...)` is `scipy.optimize.least_squares(method="trf",
x_scale="jac", tr_solver="exact")` with dense residuals and an analytic Jacobian: the loop of
SciPy's `trf_bounds`, calling SciPy's own steps (Coleman-Li scaling, the trust-region solve
on one SVD of the augmented Jacobian, the reflective step selection, the radius update and the
termination tests) with the same numbers, so its iterates, end point and nfev are SciPy's bit
for bit (tests/test_extraction.py checks it on real strokes). What it leaves out is the
generic machinery around them (argument checks, `VectorFunction`'s caches and copies,
finite-difference options), a tenth of the time of an extraction, whose solves are a few
dozen iterations on matrices of 201 x 32, where overhead counts. Where SciPy's private
helpers are not importable (another SciPy), it calls `least_squares` itself.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from numpy.linalg import norm

try:  # SciPy's own steps of trf_bounds (scipy/optimize/_lsq): private, so guarded
    from scipy.linalg.lapack import _compute_lwork, get_lapack_funcs
    from scipy.optimize._lsq.common import (
        CL_scaling_vector,
        check_termination,
        compute_jac_scale,
        in_bounds,
        make_strictly_feasible,
        solve_lsq_trust_region,
        update_tr_radius,
    )
    from scipy.optimize._lsq.trf import select_step

    HAVE_STEPS = True
except ImportError:  # pragma: no cover - another SciPy layout
    HAVE_STEPS = False

__all__ = ["HAVE_STEPS", "Solution", "trf"]

_GESDD: dict[tuple[int, int], tuple] = {}  # (m, n) -> (LAPACK gesdd, its workspace size)


def _svd(a: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """`scipy.linalg.svd(a, full_matrices=False)`, the same LAPACK call with the same
    workspace (so the same numbers), without re-validating `a` and re-querying the workspace
    at every call (a sixth of its time at 233 x 32)."""
    if not np.isfinite(a).all():
        raise ValueError("array must not contain infs or NaNs")
    got = _GESDD.get(a.shape)
    if got is None:
        gesdd, gesdd_lwork = get_lapack_funcs(("gesdd", "gesdd_lwork"), (a,))
        lwork = _compute_lwork(gesdd_lwork, *a.shape, compute_uv=True, full_matrices=False)
        got = _GESDD[a.shape] = (gesdd, lwork)
    gesdd, lwork = got
    u, s, vt, info = gesdd(a, compute_uv=True, lwork=lwork, full_matrices=False)
    if info > 0:
        raise np.linalg.LinAlgError("SVD did not converge")
    if info < 0:
        raise ValueError(f"illegal value in argument {-info} of internal gesdd")
    return u, s, vt


@dataclass(frozen=True)
class Solution:
    """The solver's end point and its count of residual evaluations (SciPy's nfev)."""

    x: np.ndarray
    nfev: int


def trf(
    fun: Callable[[np.ndarray], np.ndarray],
    jac: Callable[[np.ndarray], np.ndarray],
    x0: np.ndarray,
    lb: np.ndarray,
    ub: np.ndarray,
    ftol: float,
    xtol: float,
    gtol: float,
    max_nfev: int,
) -> Solution:
    """Minimize 0.5 |fun(x)|^2 over lb <= x <= ub from x0 (SciPy's trf, x_scale="jac").

    Raises ValueError, as least_squares does, for an x0 outside the bounds or residuals that
    are not finite at it."""
    if not HAVE_STEPS:  # pragma: no cover
        from scipy.optimize import least_squares

        res = least_squares(
            fun, x0, jac=jac, bounds=(lb, ub), method="trf", x_scale="jac",
            max_nfev=max_nfev, ftol=ftol, xtol=xtol, gtol=gtol,
        )  # fmt: skip
        return Solution(res.x, int(res.nfev))
    x0 = np.asarray(x0, dtype=float)
    if np.any(lb >= ub) or not in_bounds(x0, lb, ub):
        raise ValueError("Initial guess is outside of provided bounds")
    x = make_strictly_feasible(x0, lb, ub)
    f = np.asarray(fun(x), dtype=float)
    if not np.all(np.isfinite(f)):
        raise ValueError("Residuals are not finite in the initial point.")
    J = np.asarray(jac(x), dtype=float)
    nfev = 1
    m, n = J.shape
    cost = 0.5 * np.dot(f, f)
    g = J.T.dot(f)
    scale, scale_inv = compute_jac_scale(J)
    v, dv = CL_scaling_vector(x, g, lb, ub)
    v[dv != 0] *= scale_inv[dv != 0]
    Delta = norm(x * scale_inv / v**0.5)
    if Delta == 0:
        Delta = 1.0
    f_aug = np.zeros(m + n)
    J_aug = np.empty((m + n, n))
    alpha = 0.0  # the Levenberg-Marquardt parameter
    status = None
    while True:
        v, dv = CL_scaling_vector(x, g, lb, ub)
        g_norm = norm(g * v, ord=np.inf)
        if g_norm < gtol:
            status = 1
        if status is not None or nfev == max_nfev:
            break
        v[dv != 0] *= scale_inv[dv != 0]
        d = v**0.5 * scale
        diag_h = g * dv * scale
        g_h = d * g
        f_aug[:m] = f
        J_aug[:m] = J * d
        J_h = J_aug[:m]
        J_aug[m:] = np.diag(diag_h**0.5)
        U, s, Vt = _svd(J_aug)
        V = Vt.T
        uf = U.T.dot(f_aug)
        theta = max(0.995, 1 - g_norm)
        actual_reduction = -1.0
        while actual_reduction <= 0 and nfev < max_nfev:
            p_h, alpha, _ = solve_lsq_trust_region(n, m, uf, s, V, Delta, initial_alpha=alpha)
            p = d * p_h
            step, step_h, predicted = select_step(
                x, J_h, diag_h, g_h, p, p_h, d, Delta, lb, ub, theta
            )
            x_new = make_strictly_feasible(x + step, lb, ub, rstep=0)
            f_new = np.asarray(fun(x_new), dtype=float)
            nfev += 1
            step_h_norm = norm(step_h)
            if not np.all(np.isfinite(f_new)):
                Delta = 0.25 * step_h_norm
                continue
            cost_new = 0.5 * np.dot(f_new, f_new)
            actual_reduction = cost - cost_new
            Delta_new, ratio = update_tr_radius(
                Delta, actual_reduction, predicted, step_h_norm, step_h_norm > 0.95 * Delta
            )
            status = check_termination(
                actual_reduction, cost, norm(step), norm(x), ratio, ftol, xtol
            )
            if status is not None:
                break
            alpha *= Delta / Delta_new
            Delta = Delta_new
        if actual_reduction > 0:
            x, f, cost = x_new, f_new, cost_new
            J = np.asarray(jac(x), dtype=float)
            g = J.T.dot(f)
            scale, scale_inv = compute_jac_scale(J, scale_inv)
    return Solution(x, nfev)

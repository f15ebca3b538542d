"""Maximum-entropy IOC baseline (paper Table 1): one quadratic cost fitted by gradient ascent.

The cost over a letter vector x (the features EnsembleIOC uses) is c(x) = 1/2 (x - m)^T P (x - m)
with cost parameters m (the goal) and P (symmetric positive definite). Its maximum-entropy
distribution p(x) = exp(-c(x)) / Z is Gaussian, and the demonstrations' log-likelihood,
penalized by lam/2 tr(P) (the ridge reg_covar every quill estimator uses),
  F(m, P) = -mean_i c(x_i) + 1/2 log|P| - d/2 log 2 pi - lam/2 tr(P),
is raised by natural-gradient ascent (the gradient under the Fisher metric of p; Amari 1998):
  m <- m + eta/2 (xbar - m),   P <- P + eta/2 (P - P (S_m + lam I) P),
S_m the demonstrations' second moment about m, eta halved from 2 until F increases (and P
stays positive definite), so F increases monotonically; it stops when
|P (S_m + lam I) - I| / sqrt(d) < tol. No step inverts the data covariance: each is two
matrix products and a Cholesky factorization of P (for F). Its fixed point is the closed form
m = xbar, P^-1 = S_xbar + lam I (tests/test_maxent.py checks that it gets there).
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from scipy.linalg import cho_factor, solve_triangular
from sklearn.base import BaseEstimator, DensityMixin
from sklearn.exceptions import ConvergenceWarning
from sklearn.utils.validation import check_is_fitted, validate_data

from quill.gaussian import LOG_2PI

__all__ = ["Ascent", "MaxEntIOC"]


@dataclass
class Ascent:
    """The record of one fit: F after every accepted step, the step sizes, convergence."""

    objective: list[float] = field(default_factory=list)
    steps: list[float] = field(default_factory=list)
    residual: float = np.inf  # |P (S_m + lam I) - I|_F / sqrt(d) at the end
    converged: bool = False


class MaxEntIOC(DensityMixin, BaseEstimator):
    """One quadratic cost c(x) = 1/2 (x - m)^T P (x - m), fitted by maximum entropy (module doc).

    A `quill.estimator.LeafDensity` (one component: no leaves, no members, position-space
    synthesis only); `ascent_` records the fit (objective per iteration, convergence)."""

    def __init__(
        self,
        reg_covar: float = 1e-2,
        max_iter: int = 500,
        tol: float = 1e-8,
        random_state: int | None = 0,
    ) -> None:
        self.reg_covar = reg_covar
        self.max_iter = max_iter
        self.tol = tol
        self.random_state = random_state

    def fit(self, X: np.ndarray, y: Any = None) -> MaxEntIOC:
        if not self.reg_covar > 0:
            raise ValueError(f"reg_covar must be > 0, got {self.reg_covar!r}")
        X = validate_data(self, X, dtype=np.float64)
        n, d = X.shape
        lam = self.reg_covar
        # start from the cost with no preference: m = 0, P a multiple of I small enough that
        # every eigenvalue of P (S_m + lam I) is <= 1 (tr bounds the largest)
        m = np.zeros(d)
        P = np.eye(d) / (float((X * X).sum()) / n + lam * d)
        ascent = Ascent()
        F, chol = self._objective(X, m, P)
        ascent.objective.append(F)
        for _ in range(self.max_iter):
            D = X - m
            Sm = D.T @ D / n
            Sm[np.diag_indices(d)] += lam
            PS = P @ Sm
            ascent.residual = float(np.linalg.norm(PS - np.eye(d)) / np.sqrt(d))
            if ascent.residual < self.tol:
                ascent.converged = True
                break
            grad_m = X.mean(axis=0) - m  # natural gradient in m (Fisher metric P)
            grad_P = P - PS @ P  # natural gradient in P, times 2
            eta = 2.0
            while eta > 1e-6:
                m_new = m + 0.5 * eta * grad_m
                P_new = P + 0.5 * eta * grad_P
                P_new = 0.5 * (P_new + P_new.T)
                F_new, chol_new = self._objective(X, m_new, P_new)
                if chol_new is not None and F_new >= F:
                    break
                eta /= 2
            else:
                break  # no step raises F: at the optimum to working precision
            m, P, F, chol = m_new, P_new, F_new, chol_new
            ascent.objective.append(F)
            ascent.steps.append(eta)
        if not ascent.converged:
            warnings.warn(
                f"MaxEntIOC: gradient ascent stopped after {len(ascent.steps)} steps with "
                f"residual {ascent.residual:.2e} > tol {self.tol:g}",
                ConvergenceWarning,
                stacklevel=2,
            )
        self.mean_, self.precision_, self._chol = m, P, chol
        self.ascent_ = ascent
        self.n_iter_ = len(ascent.steps)
        return self

    def _objective(self, X: np.ndarray, m: np.ndarray, P: np.ndarray):
        """(F(m, P), lower Cholesky factor of P) or (-inf, None) if P is not positive definite."""
        try:
            L = cho_factor(P, lower=True, check_finite=False)[0]
        except np.linalg.LinAlgError:
            return -np.inf, None
        if not np.all(np.diag(L) > 0):
            return -np.inf, None
        L = np.tril(L)
        D = X - m
        quad = float(((D @ L) ** 2).sum()) / len(X)  # mean (x - m)^T P (x - m)
        logdet = 2 * float(np.log(np.diag(L)).sum())
        d = X.shape[1]
        return -0.5 * quad + 0.5 * logdet - 0.5 * d * LOG_2PI - 0.5 * self.reg_covar * np.trace(
            P
        ), L

    @property
    def covariance_(self) -> np.ndarray:
        """P^-1: the covariance of the maximum-entropy distribution (dense, for tests)."""
        check_is_fitted(self, "precision_")
        return np.linalg.inv(self.precision_)

    def cost(self, X: np.ndarray) -> np.ndarray:
        """c(x) = 1/2 (x - m)^T P (x - m) for every row."""
        check_is_fitted(self, "precision_")
        D = np.atleast_2d(X) - self.mean_
        return 0.5 * ((D @ self._chol) ** 2).sum(axis=1)

    def score_samples(self, X: np.ndarray) -> np.ndarray:
        """log p(x) = -c(x) - log Z."""
        check_is_fitted(self, "precision_")
        X = validate_data(self, X, dtype=np.float64, reset=False)
        logdet = 2 * np.log(np.diag(self._chol)).sum()
        return -self.cost(X) + 0.5 * logdet - 0.5 * X.shape[1] * LOG_2PI

    def score(self, X: np.ndarray, y: Any = None) -> float:
        return float(self.score_samples(X).mean())

    def sample(self, n_samples: int = 1, random_state: Any = None):
        """(X, zeros): x = m + L^-T eps with P = L L^T."""
        check_is_fitted(self, "precision_")
        rng = np.random.default_rng(random_state)
        eps = rng.standard_normal((self.n_features_in_, n_samples))
        X = self.mean_ + solve_triangular(self._chol.T, eps, lower=False).T
        return X, np.zeros(n_samples, dtype=np.int64)

    def get_state(self) -> tuple[dict, dict[str, np.ndarray]]:
        check_is_fitted(self, "precision_")
        return self.get_params(), {"mean": self.mean_, "precision": self.precision_}

    @classmethod
    def from_state(cls, params: dict, arrays: dict[str, np.ndarray]) -> MaxEntIOC:
        model = cls(**params)
        m, P = np.asarray(arrays["mean"], float), np.asarray(arrays["precision"], float)
        if P.shape != (len(m), len(m)):
            raise ValueError("precision does not match the mean")
        L = np.tril(cho_factor(P, lower=True, check_finite=False)[0])
        model.mean_, model.precision_, model._chol = m, P, L
        model.n_features_in_ = len(m)
        model.ascent_, model.n_iter_ = Ascent(converged=True), 0
        return model

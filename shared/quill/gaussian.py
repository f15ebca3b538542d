"""Low-rank-plus-ridge Gaussians: the local quadratic cost of one leaf (algorithms.md §2.1, §2.3).

A leaf with N_k members in d dimensions has rank(Sigma_k) <= N_k - 1 << d. We keep its data-span
factor C = (Z - mu)^T / sqrt(N_k - 1) = U diag(s) V^T and evaluate N(mu, C C^T + lam I) exactly,
never inverting the raw covariance:
  logdet = sum log(s^2 + lam) + (d - r) log lam
  maha   = |x|^2 / lam - sum_i (u_i . x)^2 (1/lam - 1/(s_i^2 + lam))
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["LOG_2PI", "LowRankGaussian"]

LOG_2PI = float(np.log(2 * np.pi))


@dataclass(frozen=True)
class LowRankGaussian:
    """N(mean, U diag(s^2) U^T + lam I) with U (d, r) orthonormal."""

    mean: np.ndarray  # (d,)
    basis: np.ndarray  # (d, r)
    spread: np.ndarray  # (r,) singular values s of the data-span factor

    @classmethod
    def fit(
        cls,
        Z: np.ndarray,
        prior: np.ndarray | None = None,
        shrinkage: float = 0.0,
        tol: float = 1e-10,
    ) -> LowRankGaussian:
        """Sample mean and unbiased (N - 1) covariance as a factor of rank <= N - 1.

        With a prior factor P (d, q) the covariance is shrunk: (1 - a) C C^T + a P P^T.
        """
        mean = Z.mean(axis=0)
        C = (Z - mean).T / np.sqrt(max(len(Z) - 1, 1))
        if prior is not None and shrinkage > 0:
            C = np.hstack([np.sqrt(1 - shrinkage) * C, np.sqrt(shrinkage) * prior])
        if C.shape[1] == 0 or not C.any():
            return cls(mean, np.zeros((Z.shape[1], 0)), np.zeros(0))
        U, s, _ = np.linalg.svd(C, full_matrices=False)
        keep = s > tol * max(1.0, s[0] if len(s) else 0.0)
        return cls(mean, U[:, keep], s[keep])

    @property
    def factor(self) -> np.ndarray:
        """U diag(s): the (d, r) factor with Sigma = F F^T."""
        return self.basis * self.spread

    @property
    def dim(self) -> int:
        return self.mean.shape[0]

    def covariance(self, lam: float = 0.0) -> np.ndarray:
        """Dense Sigma + lam I (for tests and small d only)."""
        return (self.basis * self.spread**2) @ self.basis.T + lam * np.eye(self.dim)

    def logpdf(self, X: np.ndarray, lam: float) -> np.ndarray:
        """log N(X; mean, Sigma + lam I) for X (n, d)."""
        D = np.atleast_2d(X) - self.mean
        proj = D @ self.basis
        ev = self.spread**2 + lam
        maha = (D * D).sum(axis=1) / lam - (proj**2 @ (1.0 / lam - 1.0 / ev))
        logdet = np.log(ev).sum() + (self.dim - len(ev)) * np.log(lam)
        return -0.5 * (maha + logdet + self.dim * LOG_2PI)

    def sample(self, n: int, rng: np.random.Generator, scale: float = 1.0, jitter: float = 0.0):
        """mean + sqrt(scale) U diag(s) eps + sqrt(jitter) eta: sampling in the data span."""
        eps = rng.standard_normal((n, len(self.spread)))
        out = self.mean + np.sqrt(scale) * (eps * self.spread) @ self.basis.T
        if jitter > 0:
            out = out + np.sqrt(jitter) * rng.standard_normal((n, self.dim))
        return out

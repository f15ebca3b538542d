"""Baselines behind the EnsembleIOC interface: one quadratic cost, and a BIC-chosen GMM.

Both are `quill.estimator.LeafDensity`; SingleGaussian keeps its members (one leaf of all of
them), so it is also a `MemberDensity`; the GMM keeps none (position-space synthesis only).
"""

from __future__ import annotations

from typing import Any

import numpy as np
from sklearn.base import BaseEstimator, DensityMixin
from sklearn.mixture import GaussianMixture
from sklearn.utils.validation import check_is_fitted

from quill.gaussian import LeafMixture, LowRankGaussian

__all__ = ["BICGaussianMixture", "SingleGaussian"]


class SingleGaussian(DensityMixin, BaseEstimator):
    """One Gaussian over all the data: the single quadratic cost of classic IOC."""

    def __init__(
        self, reg_covar: float = 1e-2, sample_jitter: float = 0.0, random_state: int | None = 0
    ) -> None:
        self.reg_covar = reg_covar
        self.sample_jitter = sample_jitter
        self.random_state = random_state

    def fit(self, X: np.ndarray, y: Any = None) -> SingleGaussian:
        self.X_ = np.asarray(X, dtype=float)
        self.gaussian_ = LowRankGaussian.fit(self.X_)
        self.n_features_in_ = self.X_.shape[1]
        return self

    @property
    def leaves_(self) -> list[LowRankGaussian]:
        """The one 'leaf' (all data), so kinematic code treats it like an ensemble."""
        return [self.gaussian_]

    @property
    def leaf_weights_(self) -> np.ndarray:
        return np.ones(1)

    @property
    def leaf_members_(self) -> list[np.ndarray]:
        """The one leaf holds every training letter."""
        return [np.arange(len(self.X_))]

    @property
    def leaf_of_(self) -> None:
        """No partitions: one leaf of everything (quill.estimator.MemberDensity)."""
        return None

    @property
    def mixture_(self) -> LeafMixture:
        """The one leaf without the data (what a snapshot keeps)."""
        check_is_fitted(self, "gaussian_")
        empty = np.zeros(0, dtype=np.int64)
        return LeafMixture(
            [self.gaussian_],
            np.ones(1),
            empty,
            empty,
            0,
            len(self.X_),
            self.reg_covar,
            self.sample_jitter,
            self.random_state,
        )

    def score_samples(self, X: np.ndarray) -> np.ndarray:
        check_is_fitted(self, "gaussian_")
        return self.gaussian_.logpdf(np.atleast_2d(X), self.reg_covar)

    def sample(self, n_samples: int = 1, random_state: Any = None):
        rng = np.random.default_rng(random_state)
        X = self.gaussian_.sample(n_samples, rng, jitter=self.sample_jitter)
        return X, np.zeros(n_samples, dtype=np.int64)

    def get_state(self) -> tuple[dict, dict[str, np.ndarray]]:
        return self.get_params(), {"X": self.X_}

    @classmethod
    def from_state(cls, params: dict, arrays: dict[str, np.ndarray]) -> SingleGaussian:
        return cls(**params).fit(arrays["X"])


class BICGaussianMixture(DensityMixin, BaseEstimator):
    """Full-covariance Gaussian mixture whose number of components minimizes BIC."""

    def __init__(
        self, max_components: int = 6, reg_covar: float = 1e-2, random_state: int | None = 0
    ) -> None:
        self.max_components = max_components
        self.reg_covar = reg_covar
        self.random_state = random_state

    def fit(self, X: np.ndarray, y: Any = None) -> BICGaussianMixture:
        X = np.asarray(X, dtype=float)
        best, best_bic = None, np.inf
        for k in range(1, max(1, min(self.max_components, len(X) // 3)) + 1):
            gm = GaussianMixture(
                k,
                covariance_type="full",
                reg_covar=self.reg_covar,
                random_state=self.random_state,
                n_init=1,
            )
            gm.fit(X)
            bic = gm.bic(X)
            if bic < best_bic:
                best, best_bic = gm, bic
        self.gmm_ = best
        self.n_components_ = best.n_components
        self.n_features_in_ = X.shape[1]
        return self

    def score_samples(self, X: np.ndarray) -> np.ndarray:
        check_is_fitted(self, "gmm_")
        return self.gmm_.score_samples(np.atleast_2d(X))

    def sample(self, n_samples: int = 1, random_state: Any = None):
        rng = np.random.default_rng(random_state)
        comp = rng.choice(self.n_components_, size=n_samples, p=self.gmm_.weights_)
        X = np.empty((n_samples, self.n_features_in_))
        for k in np.unique(comp):
            sel = comp == k
            X[sel] = rng.multivariate_normal(
                self.gmm_.means_[k],
                self.gmm_.covariances_[k],
                size=int(sel.sum()),
                method="cholesky",
            )
        return X, comp

    def get_state(self) -> tuple[dict, dict[str, np.ndarray]]:
        g = self.gmm_
        return self.get_params(), {
            "weights": g.weights_,
            "means": g.means_,
            "covariances": g.covariances_,
        }

    @classmethod
    def from_state(cls, params: dict, arrays: dict[str, np.ndarray]) -> BICGaussianMixture:
        model = cls(**params)
        w, mu, cov = arrays["weights"], arrays["means"], arrays["covariances"]
        gm = GaussianMixture(len(w), covariance_type="full", reg_covar=model.reg_covar)
        gm.weights_, gm.means_, gm.covariances_ = w, mu, cov
        gm.precisions_cholesky_ = np.linalg.cholesky(np.linalg.inv(cov))  # P = L L^T
        gm.converged_, gm.n_iter_, gm.lower_bound_ = True, 0, 0.0
        model.gmm_, model.n_components_, model.n_features_in_ = gm, len(w), mu.shape[1]
        return model

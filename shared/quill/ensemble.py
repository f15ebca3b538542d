"""Ensemble inverse optimal control by random partitions (paper Eqs. 1, 2, 4; Algorithms 1-2).

Each of M trees partitions the demonstrations; each leaf k of tree m gets a local quadratic cost
J_k = 1/2 |zeta - mu_k|^2_{(Sigma_k + lam I)^-1} + beta_k, beta_k = 1/2 log|2 pi (Sigma_k + lam I)|,
so exp(-J_k) is a normalized Gaussian (the 1/2 that Eq. 2 omits). The cost is Eq. 4:
  c(zeta) = -logsumexp_{m,k} [ log(|D_k^m| / (M |D|)) - J_k^m(zeta) ].
Leaves with identical member sets in different trees are the same Gaussian, so they are merged
and their weights added: Eq. 4 is unchanged and each is fitted once.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from scipy.special import logsumexp
from sklearn.base import BaseEstimator, DensityMixin
from sklearn.utils.validation import check_is_fitted, validate_data

from quill.gaussian import LeafMixture, fit_leaves
from quill.partition import partition

__all__ = ["EnsembleIOC"]


class EnsembleIOC(DensityMixin, BaseEstimator):
    """Mixture of local quadratic costs over M random partitions.

    reg_covar is the ridge lam of each leaf's cost (and of score_samples); shrinkage a in [0, 1]
    pulls each leaf covariance toward the pooled one, (1 - a) Sigma_k + a Sigma_all (small leaves
    are rank-deficient); sample_jitter the isotropic variance added when sampling.

    A scikit-learn density estimator (checked with its estimator checks): hyper-parameters are
    stored unchanged and validated in fit, learned state ends in `_`, X is validated with
    `validate_data` (n_features_in_ is checked when scoring).
    """

    def __init__(
        self,
        n_estimators: int = 30,
        max_depth: int = 3,
        min_samples_leaf: int = 3,
        splitter: str = "random",
        reg_covar: float = 1e-2,
        shrinkage: float = 0.5,
        sample_jitter: float = 0.0,
        random_state: int | None = 0,
    ) -> None:
        self.n_estimators = n_estimators
        self.max_depth = max_depth
        self.min_samples_leaf = min_samples_leaf
        self.splitter = splitter
        self.reg_covar = reg_covar
        self.shrinkage = shrinkage
        self.sample_jitter = sample_jitter
        self.random_state = random_state

    def fit(self, X: np.ndarray, y: Any = None) -> EnsembleIOC:
        """Grow the partitions and fit one Gaussian per distinct leaf."""
        self._check_params()
        X = validate_data(self, X, dtype=np.float64)
        labels = partition(
            X,
            splitter=self.splitter,
            n_trees=self.n_estimators,
            max_depth=self.max_depth,
            min_samples_leaf=self.min_samples_leaf,
            random_state=self.random_state,
        )
        self._set_leaves(X, labels)
        return self

    def _check_params(self) -> None:
        """Reject hyper-parameters no fit can use, naming the parameter."""
        for name in ("n_estimators", "max_depth", "min_samples_leaf"):
            v = getattr(self, name)
            if not isinstance(v, int | np.integer) or isinstance(v, bool) or v < 1:
                raise ValueError(f"{name} must be a positive integer, got {v!r}")
        if self.splitter not in ("random", "entropy"):
            raise ValueError(f"splitter must be 'random' or 'entropy', got {self.splitter!r}")
        if not self.reg_covar >= 0 or not self.sample_jitter >= 0:
            raise ValueError("reg_covar and sample_jitter must be >= 0")
        if not 0 <= self.shrinkage <= 1:
            raise ValueError(f"shrinkage must be in [0, 1], got {self.shrinkage!r}")

    def _set_leaves(self, X: np.ndarray, labels: np.ndarray) -> None:
        n, M = labels.shape
        index: dict[tuple[int, ...], int] = {}
        leaf_of = np.empty((n, M), dtype=np.int64)
        weights: list[float] = []
        members: list[np.ndarray] = []
        for m in range(M):
            for lab in np.unique(labels[:, m]):
                idx = np.flatnonzero(labels[:, m] == lab)
                key = tuple(idx.tolist())
                k = index.setdefault(key, len(members))
                if k == len(members):
                    members.append(idx)
                    weights.append(0.0)
                weights[k] += len(idx) / (M * n)
                leaf_of[idx, m] = k
        self.X_ = X
        self.reweighted_ = False
        self.partition_ = labels
        self.leaf_of_ = leaf_of
        self.leaf_members_ = members
        self.leaf_weights_ = np.asarray(weights)
        self.leaves_ = fit_leaves(X, members, self.shrinkage)
        self.tree_leaf_, self.tree_end_ = LeafMixture.layout(leaf_of)
        self.n_features_in_ = X.shape[1]

    @property
    def mixture_(self) -> LeafMixture:
        """The fitted leaves without the data: what a snapshot keeps to sample and score."""
        check_is_fitted(self, "leaves_")
        return LeafMixture(
            self.leaves_,
            self.leaf_weights_,
            self.tree_leaf_,
            self.tree_end_,
            self.leaf_of_.shape[1],
            self.leaf_of_.shape[0],
            self.reg_covar,
            self.sample_jitter,
            self.random_state,
            self.reweighted_,
        )

    def component_logpdf(self, X: np.ndarray) -> np.ndarray:
        """(n, L) log N(X; mu_k, Sigma_k + lam I) for every distinct leaf."""
        check_is_fitted(self, "leaves_")
        X = validate_data(self, X, dtype=np.float64, reset=False)
        return np.column_stack([g.logpdf(X, self.reg_covar) for g in self.leaves_])

    def score_samples(self, X: np.ndarray) -> np.ndarray:
        """log of the Eq. 4 mixture density; the cost is its negative."""
        return logsumexp(self.component_logpdf(X) + np.log(self.leaf_weights_), axis=1)

    def score(self, X: np.ndarray, y: Any = None) -> float:
        """Mean log-density of the rows of X (higher is better; GaussianMixture's convention)."""
        return float(self.score_samples(X).mean())

    def cost(self, X: np.ndarray) -> np.ndarray:
        """Eq. 4 cost c(zeta) = -log sum_{m,k} w_k^m / M N(zeta; mu_k^m, Sigma_k^m + lam I)."""
        return -self.score_samples(X)

    def sample_leaves(self, n: int, random_state: Any = None) -> np.ndarray:
        """Leaf indices drawn as Eq. 4 implies: tree m uniform, then leaf k with |D_k|/|D|
        (a slot of the tree uniform, the leaf that holds it; quill.gaussian.LeafMixture)."""
        return self.mixture_.sample_leaves(n, np.random.default_rng(random_state))

    def sample(self, n_samples: int = 1, random_state: Any = None):
        """(X, leaf) with X drawn from the chosen leaf's Gaussian in its data span."""
        return self.mixture_.sample(n_samples, random_state)

    def reweight(self, weights: np.ndarray) -> EnsembleIOC:
        """Set the leaves' mixture weights (a writer's adaptation, quill.adaptation): (L,)
        non-negative, normalized here; kept in the state, so snapshots carry them."""
        w = np.asarray(weights, dtype=float)
        if w.shape != self.leaf_weights_.shape or not (w >= 0).all() or not w.sum() > 0:
            raise ValueError("leaf weights must be non-negative, one per leaf, not all zero")
        self.leaf_weights_ = w / w.sum()
        self.reweighted_ = True
        return self

    def get_state(self) -> tuple[dict, dict[str, np.ndarray]]:
        """Hyper-parameters and the arrays that rebuild the fitted model exactly."""
        check_is_fitted(self, "leaves_")
        arrays = {"X": self.X_, "partition": self.partition_}
        if getattr(self, "reweighted_", False):
            arrays["leaf_weights"] = self.leaf_weights_
        return self.get_params(), arrays

    @classmethod
    def from_state(cls, params: dict, arrays: dict[str, np.ndarray]) -> EnsembleIOC:
        model = cls(**params)
        X, labels = arrays["X"], arrays["partition"]
        if labels.ndim != 2 or labels.shape[0] != X.shape[0]:
            raise ValueError("partition does not match the training data")
        model._set_leaves(np.asarray(X, float), np.asarray(labels, np.int64))
        if "leaf_weights" in arrays:
            model.reweight(arrays["leaf_weights"])
        return model

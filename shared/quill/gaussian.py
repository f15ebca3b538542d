"""Low-rank-plus-ridge Gaussians: the local quadratic cost of one leaf (algorithms.md §2.1, §2.3).

A leaf with N_k members in d dimensions has rank(Sigma_k) <= N_k - 1 << d. We keep its data-span
factor C = (Z - mu)^T / sqrt(N_k - 1) = U diag(s) V^T and evaluate N(mu, C C^T + lam I) exactly,
never inverting the raw covariance:
  logdet = sum log(s^2 + lam) + (d - r) log lam
  maha   = |x|^2 / lam - sum_i (u_i . x)^2 (1/lam - 1/(s_i^2 + lam))

The leaves of one ensemble share a span: every leaf's deviations lie in the span E (d, q) of
all the demonstrations, and so does the shrinkage prior. `SpanGaussian` keeps a leaf's
covariance in E's coordinates as low-rank-plus-diagonal, Sigma = E (V V^T + diag(p)) E^T, so
fitting a leaf is a projection (no SVD: 111 leaves of 100 letters in ~5 ms rather than 300);
scoring factors the (q, q) matrix V V^T + diag(p) + lam I once per lam (Cholesky), and
`basis`/`spread` (the LowRankGaussian form) are computed only when asked.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.linalg import cho_factor, solve_triangular

__all__ = ["LOG_2PI", "LeafMixture", "LowRankGaussian", "SpanGaussian", "fit_leaves"]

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


@dataclass(frozen=True)
class LeafMixture:
    """The fitted leaves of a density as synthesis and scoring use them, without the data.

    leaves_ (L Gaussians) and leaf_weights_ (L,) are Eq. 4's mixture; a leaf is drawn as
    EnsembleIOC draws it: a tree m uniform, then a slot u uniform in 0..n_slots - 1, the leaf
    whose run of tree m's slots holds u (tree_leaf: the leaves of every tree in order,
    tree_end: the end of each one's run, as m n_slots + cumulative leaf size). With no trees
    (one leaf of everything, SingleGaussian) every draw is from leaf 0. reg_covar is the
    ridge of scoring (and of the synthesized covariances), sample_jitter the isotropic variance
    added when sampling.
    """

    leaves_: list[LowRankGaussian]
    leaf_weights_: np.ndarray
    tree_leaf: np.ndarray
    tree_end: np.ndarray
    n_trees: int
    n_slots: int
    reg_covar: float
    sample_jitter: float = 0.0
    random_state: int | None = None
    reweighted: bool = False  # leaves drawn by leaf_weights_ (a writer's, quill.adaptation)

    @classmethod
    def layout(cls, leaf_of: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(tree_leaf, tree_end) of a partition: leaf_of (n, M) each member's leaf per tree."""
        n, M = leaf_of.shape
        leaf, end = [], []
        for m in range(M):
            ids, counts = np.unique(leaf_of[:, m], return_counts=True)
            leaf.append(ids)
            end.append(m * n + np.cumsum(counts))
        return np.concatenate(leaf), np.concatenate(end)

    def sample_leaves(self, n: int, rng: np.random.Generator) -> np.ndarray:
        """(n,) leaves drawn as Eq. 4 implies (see the class docstring), or by the weights
        a writer's adaptation set."""
        if self.reweighted:
            return rng.choice(len(self.leaf_weights_), size=n, p=self.leaf_weights_)
        if self.n_trees == 0:
            return np.zeros(n, dtype=np.int64)
        trees = rng.integers(self.n_trees, size=n)
        slots = rng.integers(self.n_slots, size=n)
        return self.tree_leaf[np.searchsorted(self.tree_end, trees * self.n_slots + slots, "right")]

    def sample(self, n_samples: int = 1, random_state=None) -> tuple[np.ndarray, np.ndarray]:
        """(X, leaf) with X drawn from the chosen leaf's Gaussian in its data span."""
        rng = np.random.default_rng(random_state)
        leaves = self.sample_leaves(n_samples, rng)
        X = np.empty((n_samples, self.leaves_[0].dim))
        for k in np.unique(leaves):
            sel = leaves == k
            X[sel] = self.leaves_[k].sample(int(sel.sum()), rng, jitter=self.sample_jitter)
        return X, leaves

    def component_logpdf(self, X: np.ndarray) -> np.ndarray:
        """(n, L) log N(X; mu_k, Sigma_k + lam I) for every leaf."""
        X = np.atleast_2d(np.asarray(X, dtype=float))
        return np.column_stack([g.logpdf(X, self.reg_covar) for g in self.leaves_])

    def score_samples(self, X: np.ndarray) -> np.ndarray:
        """log of the Eq. 4 mixture density."""
        from scipy.special import logsumexp

        return logsumexp(self.component_logpdf(X) + np.log(self.leaf_weights_), axis=1)

    def arrays(self) -> dict[str, np.ndarray]:
        """Means and bases (float32), spreads, ranks, weights and the tree layout."""
        return {
            "leaf_mean": np.array([g.mean for g in self.leaves_], dtype=np.float32),
            "leaf_basis": np.hstack([g.basis for g in self.leaves_]).astype(np.float32),
            "leaf_spread": np.concatenate([g.spread for g in self.leaves_]),
            "leaf_rank": np.array([len(g.spread) for g in self.leaves_]),
            "leaf_weight": self.leaf_weights_,
            "tree_leaf": self.tree_leaf,
            "tree_end": self.tree_end,
        }

    def get_params(self, deep: bool = True) -> dict:
        return {"reg_covar": self.reg_covar, "sample_jitter": self.sample_jitter}

    def state(self) -> dict:
        return {
            "n_trees": self.n_trees,
            "n_slots": self.n_slots,
            "reg_covar": self.reg_covar,
            "sample_jitter": self.sample_jitter,
            "reweighted": self.reweighted,
        }

    @classmethod
    def from_arrays(cls, state: dict, a: dict[str, np.ndarray]) -> LeafMixture:
        mean = np.asarray(a["leaf_mean"], dtype=float)
        basis = np.asarray(a["leaf_basis"], dtype=float)
        spread = np.asarray(a["leaf_spread"], dtype=float)
        rank = np.asarray(a["leaf_rank"]).astype(int)
        weight = np.asarray(a["leaf_weight"], dtype=float)
        L = len(mean)
        tree_leaf = np.asarray(a["tree_leaf"]).astype(np.int64)
        tree_end = np.asarray(a["tree_end"]).astype(np.int64)
        n_trees, n_slots = int(state["n_trees"]), int(state["n_slots"])
        if (
            L == 0
            or rank.shape != (L,)
            or weight.shape != (L,)
            or rank.min() < 0
            or basis.shape != (mean.shape[1], rank.sum())
            or spread.shape != (rank.sum(),)
            or tree_leaf.shape != tree_end.shape
            or (len(tree_leaf) and not 0 <= tree_leaf.min() <= tree_leaf.max() < L)
            or (n_trees and (len(tree_end) == 0 or tree_end[-1] != n_trees * n_slots))
            or np.any(np.diff(tree_end) <= 0)
        ):
            raise ValueError("leaf arrays have inconsistent shapes")
        cuts = np.cumsum(rank)[:-1]
        leaves = [
            LowRankGaussian(mu, U, s)
            for mu, U, s in zip(
                mean, np.split(basis, cuts, axis=1), np.split(spread, cuts), strict=True
            )
        ]
        return cls(
            leaves,
            weight,
            tree_leaf,
            tree_end,
            n_trees,
            n_slots,
            float(state["reg_covar"]),
            float(state.get("sample_jitter", 0.0)),
            reweighted=bool(state.get("reweighted", False)),
        )


@dataclass(frozen=True, eq=False)
class SpanGaussian:
    """N(mean, E (V V^T + diag(p)) E^T + lam I) with E (d, q) orthonormal, shared by leaves.

    V = scale (Y_k - mean(Y_k))^T, Y_k the leaf's members' rows of the shared coordinates
    Y = (X - mean(X)) E: a leaf holds its member indices, not a copy of its members. Factors
    computed for scoring are cached and never pickled."""

    mean: np.ndarray  # (d,)
    span: np.ndarray  # (d, q) the shared orthonormal basis E
    coords: np.ndarray  # (n, q) Y: every training row in E's coordinates (shared)
    members: np.ndarray  # (n_k,) this leaf's rows of coords
    scale: float  # sqrt((1 - a) / (n_k - 1))
    prior: np.ndarray  # (q,) p: the shrinkage prior's variances along E (zeros: none)
    _cache: dict = field(default_factory=dict, repr=False, compare=False)

    def __getstate__(self) -> dict:
        return {**self.__dict__, "_cache": {}}

    @property
    def low(self) -> np.ndarray:
        """(q, n_k) V: the leaf's own spread in E's coordinates."""
        Yk = self.coords[self.members]
        return (Yk - Yk.mean(axis=0)).T * self.scale

    @property
    def dim(self) -> int:
        return self.mean.shape[0]

    @property
    def coef(self) -> np.ndarray:
        """W (q, r + q) with Sigma = E W W^T E^T."""
        return np.hstack([self.low, np.diag(np.sqrt(self.prior))])

    @property
    def factor(self) -> np.ndarray:
        """A (d, r + q) factor F with Sigma = F F^T (not orthogonal; see basis/spread)."""
        return np.hstack([self.span @ self.low, self.span * np.sqrt(self.prior)])

    def _svd(self) -> tuple[np.ndarray, np.ndarray]:
        if "svd" not in self._cache:
            W = self.coef
            if W.size == 0 or not W.any():
                U, s = np.zeros((self.dim, 0)), np.zeros(0)
            else:
                Uw, s, _ = np.linalg.svd(W, full_matrices=False)
                keep = s > 1e-10 * max(1.0, s[0])
                U, s = self.span @ Uw[:, keep], s[keep]
            self._cache["svd"] = (U, s)
        return self._cache["svd"]

    @property
    def basis(self) -> np.ndarray:
        """(d, r) orthonormal eigenbasis of Sigma (LowRankGaussian.basis), computed on demand."""
        return self._svd()[0]

    @property
    def spread(self) -> np.ndarray:
        """(r,) square roots of Sigma's eigenvalues (LowRankGaussian.spread)."""
        return self._svd()[1]

    def covariance(self, lam: float = 0.0) -> np.ndarray:
        """Dense Sigma + lam I (for tests and small d only)."""
        F = self.factor
        return F @ F.T + lam * np.eye(self.dim)

    def _chol(self, lam: float) -> np.ndarray:
        """Lower Cholesky factor of V V^T + diag(p) + lam I (q, q), cached per lam."""
        key = ("chol", float(lam))
        if key not in self._cache:
            low = self.low
            G = low @ low.T
            G[np.diag_indices_from(G)] += self.prior + lam
            self._cache[key] = cho_factor(G, lower=True, check_finite=False)[0]
        return self._cache[key]

    def logpdf(self, X: np.ndarray, lam: float) -> np.ndarray:
        """log N(X; mean, Sigma + lam I) for X (n, d)."""
        D = np.atleast_2d(X) - self.mean
        q = self.span.shape[1]
        P = D @ self.span
        outside = np.maximum((D * D).sum(axis=1) - (P * P).sum(axis=1), 0.0)
        if q:
            L = self._chol(lam)
            Y = solve_triangular(L, P.T, lower=True, check_finite=False)
            inside = (Y * Y).sum(axis=0)
            logdet = 2 * np.log(np.diag(L)).sum()
        else:
            inside, logdet = 0.0, 0.0
        maha = outside / lam + inside
        logdet += (self.dim - q) * np.log(lam)
        return -0.5 * (maha + logdet + self.dim * LOG_2PI)

    def sample(self, n: int, rng: np.random.Generator, scale: float = 1.0, jitter: float = 0.0):
        """mean + sqrt(scale) U diag(s) eps + sqrt(jitter) eta, in the eigenbasis of Sigma (as
        LowRankGaussian samples, so a snapshot's LeafMixture draws the same letters)."""
        eps = rng.standard_normal((n, len(self.spread)))
        out = self.mean + np.sqrt(scale) * (eps * self.spread) @ self.basis.T
        if jitter > 0:
            out = out + np.sqrt(jitter) * rng.standard_normal((n, self.dim))
        return out


def fit_leaves(X: np.ndarray, members: list[np.ndarray], shrinkage: float) -> list[SpanGaussian]:
    """One Gaussian per member set: mean and unbiased covariance of its rows of X, shrunk
    toward the covariance of all of X, (1 - a) Sigma_k + a Sigma_all, a = shrinkage.

    The same densities as `LowRankGaussian.fit(X[idx], LowRankGaussian.fit(X).factor, a)`
    per leaf, with one SVD in all: every leaf's deviations lie in the span of X's."""
    whole = LowRankGaussian.fit(X)
    E = whole.basis
    Y = (X - whole.mean) @ E  # every row in E's coordinates
    prior = shrinkage * whole.spread**2 if shrinkage > 0 else np.zeros(E.shape[1])
    keep = np.sqrt(1 - shrinkage)
    return [
        SpanGaussian(
            X[idx].mean(axis=0), E, Y, idx, float(keep / np.sqrt(max(len(idx) - 1, 1))), prior
        )
        for idx in members
    ]

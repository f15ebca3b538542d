"""The contract of quill's leaf-density estimators (EnsembleIOC and the baselines).

A `CharacterModel` fits one such density per stroke count over joint letter vectors, scores
letters with it, samples letters (and the leaf each came from), and snapshots it as JSON-able
hyper-parameters plus named arrays. `LeafDensity` is what every estimator offers;
`MemberDensity` is the richer contract of those that keep their training letters grouped in
leaves (EnsembleIOC; SingleGaussian as one leaf), which style anchors and per-leaf durations
need. Both are runtime-checkable: `isinstance(model, MemberDensity)` on a fitted estimator says
whether anchors can be drawn from it.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any, Protocol, runtime_checkable

import numpy as np

if TYPE_CHECKING:
    from typing import Self

    from quill.gaussian import LowRankGaussian, SpanGaussian

__all__ = ["GaussianLeaves", "LeafDensity", "MemberDensity"]


@runtime_checkable
class LeafDensity(Protocol):
    """A density over (n, d) letter vectors: scikit-learn style, with a snapshot state.

    reg_covar is the ridge added to covariances (also used by synthesis for the point
    covariances of drawn letters); random_state seeds fitting (CharacterModel sets it)."""

    reg_covar: float
    random_state: int | None

    def get_params(self, deep: bool = True) -> dict[str, Any]: ...

    def set_params(self, **params: Any) -> Self: ...

    def fit(self, X: np.ndarray, y: Any = None) -> Self: ...

    def score_samples(self, X: np.ndarray) -> np.ndarray:
        """(n,) log-density of each row."""
        ...

    def sample(self, n_samples: int = 1, random_state: Any = None) -> tuple[np.ndarray, np.ndarray]:
        """(X (n, d), leaf (n,)): draws and the leaf (component) each was drawn from."""
        ...

    def get_state(self) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
        """Hyper-parameters and named arrays from which `from_state` rebuilds the fit."""
        ...

    @classmethod
    def from_state(cls, params: dict[str, Any], arrays: dict[str, np.ndarray]) -> Self: ...


@runtime_checkable
class GaussianLeaves(Protocol):
    """Anything with Gaussian leaves to draw letters from: a fitted MemberDensity, or the
    leaves a snapshot keeps (quill.gaussian.LeafMixture). leaves_: one Gaussian per leaf,
    leaf_weights_ their mixture weights, reg_covar the ridge of their covariances."""

    reg_covar: float
    leaves_: list[LowRankGaussian]
    leaf_weights_: np.ndarray


@runtime_checkable
class MemberDensity(LeafDensity, Protocol):
    """A LeafDensity that keeps its training letters and groups them into Gaussian leaves.

    X_: (n, d) training letters; leaves_: one Gaussian per distinct leaf (EnsembleIOC:
    SpanGaussians, see quill.gaussian), leaf_weights_ their mixture weights; leaf_members_:
    the training rows of each leaf; leaf_of_: (n, M) each member's leaf in each of M
    partitions, or None when there is one leaf of everything."""

    X_: np.ndarray
    leaves_: list[LowRankGaussian] | list[SpanGaussian]
    leaf_weights_: np.ndarray
    leaf_members_: list[np.ndarray]
    leaf_of_: np.ndarray | None

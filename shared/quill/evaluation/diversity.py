"""Diversity, coverage and copying of synthesized sets, in the judges' shape space.

Distances are Euclidean between `features.shape_matrix` rows divided by sqrt(N_SHAPE), i.e. the
RMS distance between corresponding path points, in normalized units (a character's largest
positive excursion from its mean is 1).

- k-NN precision (Kynkaanniemi et al. 2019): share of synthesized samples inside the union of
  the real samples' k-NN balls; recall: share of real samples inside the synthesized balls.
- Memorization share: share of synthesized samples whose nearest training sample is closer than
  the q-th percentile (q = 5) of the held-out real samples' nearest-training distances.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial.distance import cdist

from quill.evaluation.features import N_SHAPE

__all__ = [
    "MEMORIZATION_PERCENTILE",
    "distances",
    "nearest",
    "knn_radii",
    "coverage",
    "precision_recall",
    "mean_pairwise",
    "memorization_share",
]

MEMORIZATION_PERCENTILE = 5.0


def distances(A: np.ndarray, B: np.ndarray) -> np.ndarray:
    """(len(A), len(B)) RMS point distances between shape vectors."""
    return cdist(np.atleast_2d(A), np.atleast_2d(B)) / np.sqrt(N_SHAPE)


def nearest(A: np.ndarray, B: np.ndarray) -> np.ndarray:
    """Distance from every row of A to its nearest row of B."""
    return distances(A, B).min(axis=1)


def knn_radii(X: np.ndarray, k: int) -> np.ndarray:
    """Distance from every row of X to its k-th nearest other row (k clipped to len(X) - 1)."""
    d = distances(X, X)
    k = max(1, min(k, len(X) - 1))
    return np.sort(d, axis=1)[:, k]  # column 0 is the row itself


def coverage(points: np.ndarray, centres: np.ndarray, k: int) -> float:
    """Share of `points` inside at least one k-NN ball of `centres` (radius from centres)."""
    if len(centres) < 2 or len(points) == 0:
        return float("nan")
    inside = distances(points, centres) <= knn_radii(centres, k)[None, :]
    return float(inside.any(axis=1).mean())


def precision_recall(real: np.ndarray, synth: np.ndarray, k: int = 3) -> tuple[float, float]:
    """(precision, recall) of synth against real shape vectors with k-NN balls."""
    return coverage(synth, real, k), coverage(real, synth, k)


def mean_pairwise(X: np.ndarray) -> float:
    """Mean distance over distinct pairs of rows (NaN below 2 rows)."""
    if len(X) < 2:
        return float("nan")
    d = distances(X, X)
    return float(d[np.triu_indices(len(X), 1)].mean())


def memorization_share(
    d_synth: np.ndarray, d_real: np.ndarray, percentile: float = MEMORIZATION_PERCENTILE
) -> tuple[float, float]:
    """(share of d_synth below the percentile of d_real, that threshold)."""
    threshold = float(np.percentile(d_real, percentile))
    return float(np.mean(np.asarray(d_synth) < threshold)), threshold

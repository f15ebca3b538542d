"""Random partitions of the demonstrations (algorithms.md §2.2): M trees, each a set of leaves.

`random`: sklearn's totally random trees (RandomTreesEmbedding), as the reference does: its
forest, grown without the one-hot output it would compute and read back leaf by leaf (the same
leaves, in half the time).
`entropy`: the paper's Algorithm 1: at each node draw N_d coordinates and a few thresholds and take
the split of largest entropy reduction H(D) - sum |D_c|/|D| H(D_c) under diagonal Gaussians,
H = 1/2 sum_d log(2 pi e (var_d + lam)), accepting it only if both children hold >= N_D^min.
A partition is returned as an (n_samples, n_trees) array of leaf labels.
"""

from __future__ import annotations

import numpy as np
from sklearn.ensemble import RandomTreesEmbedding
from sklearn.ensemble._forest import BaseForest
from sklearn.utils import check_random_state

__all__ = ["random_tree_leaves", "entropy_tree_leaves", "partition"]


def random_tree_leaves(
    X: np.ndarray, n_trees: int, max_depth: int, min_samples_leaf: int, seed: int
) -> np.ndarray:
    """Leaf id of every sample in each of n_trees totally random trees: exactly
    `RandomTreesEmbedding(...).fit(X).apply(X)` (tests/test_ensemble.py checks it)."""
    emb = RandomTreesEmbedding(
        n_estimators=n_trees,
        max_depth=max_depth,
        min_samples_leaf=min_samples_leaf,
        random_state=seed,
    )
    # RandomTreesEmbedding.fit: a forest regressing a uniform y drawn from its seed, then a
    # one-hot encoding of its leaves (not needed here); apply per tree skips re-validation.
    y = check_random_state(seed).uniform(size=len(X))
    BaseForest.fit(emb, X, y)
    X32 = np.ascontiguousarray(X, dtype=np.float32)
    return np.column_stack([t.apply(X32, check_input=False) for t in emb.estimators_])


def _diag_entropy(X: np.ndarray, lam: float) -> float:
    return 0.5 * float(np.log(2 * np.pi * np.e * (X.var(axis=0) + lam)).sum())


def _best_split(
    X: np.ndarray,
    rng: np.random.Generator,
    n_features: int,
    n_thresholds: int,
    min_leaf: int,
    lam: float,
) -> tuple[int, float] | None:
    """(feature, threshold) of the largest entropy reduction, or None if no valid split."""
    n = len(X)
    if n < 2 * min_leaf:
        return None
    h_parent = _diag_entropy(X, lam)
    best, best_gain = None, 0.0
    feats = rng.choice(X.shape[1], size=min(n_features, X.shape[1]), replace=False)
    for f in feats:
        col = X[:, f]
        qs = rng.uniform(0.1, 0.9, size=n_thresholds)
        for thr in np.quantile(col, qs):
            left = col <= thr
            nl = int(left.sum())
            if nl < min_leaf or n - nl < min_leaf:
                continue
            h = (nl * _diag_entropy(X[left], lam) + (n - nl) * _diag_entropy(X[~left], lam)) / n
            if h_parent - h > best_gain:
                best, best_gain = (int(f), float(thr)), h_parent - h
    return best


def entropy_tree_leaves(
    X: np.ndarray,
    max_depth: int,
    min_samples_leaf: int,
    rng: np.random.Generator,
    n_features: int = 16,
    n_thresholds: int = 4,
    lam: float = 1e-3,
) -> np.ndarray:
    """Leaf label of each sample for one tree grown by Algorithm 1."""
    labels = np.zeros(len(X), dtype=np.int64)
    stack = [(np.arange(len(X)), 0)]
    next_label = 0
    while stack:
        idx, depth = stack.pop()
        split = None
        if depth < max_depth:
            split = _best_split(X[idx], rng, n_features, n_thresholds, min_samples_leaf, lam)
        if split is None:
            labels[idx] = next_label
            next_label += 1
            continue
        f, thr = split
        go_left = X[idx, f] <= thr
        stack.append((idx[~go_left], depth + 1))
        stack.append((idx[go_left], depth + 1))
    return labels


def partition(
    X: np.ndarray,
    *,
    splitter: str,
    n_trees: int,
    max_depth: int,
    min_samples_leaf: int,
    random_state: int | None,
) -> np.ndarray:
    """(n_samples, n_trees) leaf labels for the chosen splitter."""
    rng = np.random.default_rng(random_state)
    if splitter == "random":
        seed = int(rng.integers(2**31 - 1))
        return random_tree_leaves(X, n_trees, max_depth, min_samples_leaf, seed)
    if splitter == "entropy":
        return np.column_stack(
            [entropy_tree_leaves(X, max_depth, min_samples_leaf, rng) for _ in range(n_trees)]
        )
    raise ValueError(f"unknown splitter {splitter!r}; use 'random' or 'entropy'")

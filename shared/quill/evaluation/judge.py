"""Automatic stand-ins for the paper's participants: a panel of cross-fitted real-vs-synthetic
judges.

Every judge maps `features.feature_matrix` rows (and the character of each row) to a score,
higher = more likely synthetic. Scores are cross-fitted: real samples are split into folds by
writer and synthesized ones at random (or by `synth_groups`), and every sample is scored by a
judge fitted on the other folds only, so no sample is scored by a judge that saw it (or, for
real samples, saw its writer). Hyper-parameters are tuned by an inner cross-validation inside
the outer training folds (real rows again grouped by writer), by ROC AUC.

The panel (`PANEL`):

- ``boosting``: HistGradientBoostingClassifier on the features plus their per-character
  z-scores; grid over learning rate x leaves, number of trees chosen from the staged
  predictions (`BOOST_GRID`, `BOOST_STAGES`).
- ``knn``: k nearest neighbours within the same character on the time-aligned trajectory
  (`features.TRAJECTORY_PREFIXES`: path resampled by time, and its velocity; Euclidean).
  Score d_R / (d_R + d_S), d_C the mean distance to the k nearest training rows of class C of
  that character (class-balanced, continuous); k from `KNN_GRID`.
- ``logistic``: L2 logistic regression on the standardized features plus per-character
  z-scores, C from `LOGISTIC_GRID`.
- ``density``: a Gaussian density per class (real, synthetic), pooled over characters, on
  per-(character, stroke count) z-scores of a few geometric features (`DENSITY_PREFIXES`:
  width, height, aspect, path length; centroid of strokes 2 and 3 relative to stroke 1 and
  their gaps to the strokes before them); score sigmoid(log p_S - log p_R), each row on its
  observed columns (an absent stroke is marginalized out). The covariance, from
  pairwise-complete moments, is shrunk towards its diagonal (`DENSITY_GRID`). It sees a
  spread-out synthetic class (strokes moved in random directions) as well as a shifted one.

Per-character z-scores: z_ij = (x_ij - m_cj) / s_cj with m_cj the mean of feature j over the
real training rows of character c and s_cj^2 = (n_c v_cj + K v_j) / (n_c + K) the within-
character variance shrunk towards the pooled within-character variance v_j (K = SHRINK);
only the judge's training rows enter. A pooled judge then sees "narrower than usual for this
letter" directly.
The density judge's z-scores are per (character, stroke count) (`StrokeCountStandardizer`),
mean and variance shrunk towards the character's (K = SHRINK rows): stroke 2 of a 2-stroke
'E' is not stroke 2 of a 4-stroke one.

- 5-choice trial (the paper's test): 4 held-out human samples and 1 synthesized one of the same
  character; the judge picks the one it scores most synthetic. Chance is 0.2.
- C2ST (two-sample classifier test): balanced accuracy at the median-free threshold of each
  judge (0.5 of its score) and ROC AUC of the same scores; chance is 0.5.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np
from joblib import Parallel, delayed, parallel_config
from sklearn.ensemble import HistGradientBoostingClassifier
from sklearn.impute import SimpleImputer
from sklearn.linear_model import LogisticRegression
from sklearn.metrics import balanced_accuracy_score, roc_auc_score
from sklearn.pipeline import Pipeline, make_pipeline
from sklearn.preprocessing import StandardScaler
from threadpoolctl import threadpool_limits

from quill.evaluation.features import TRAJECTORY_PREFIXES, feature_matrix, feature_names
from quill.evaluation.features import columns as feature_columns
from quill.preprocessing import Prepared

__all__ = [
    "PANEL",
    "JUDGES",
    "N_DECOYS",
    "SHRINK",
    "N_INNER",
    "BOOST_GRID",
    "BOOST_STAGES",
    "KNN_GRID",
    "LOGISTIC_GRID",
    "DENSITY_GRID",
    "DENSITY_PREFIXES",
    "make_judge",
    "CharStandardizer",
    "StrokeCountStandardizer",
    "fold_ids",
    "cross_fit_scores",
    "Trials",
    "five_choice",
    "c2st",
    "participants",
    "concat",
    "JudgeResult",
    "CrossFit",
    "cross_fit_plan",
    "run_cross_fits",
    "JUDGE_COST",
    "Comparison",
    "judge_panel",
    "judge_panels",
    "best_judge",
]

PANEL = ("boosting", "knn", "logistic", "density")
JUDGES = PANEL
N_DECOYS = 4
SHRINK = 4.0
N_INNER = 3
BOOST_GRID = ((0.1, 7),)  # (learning rate, max leaf nodes); trees from BOOST_STAGES
BOOST_STAGES = (25, 50, 100)
KNN_GRID = (1, 3, 5)
LOGISTIC_GRID = (0.003, 0.03, 0.3)
DENSITY_GRID = (0.3, 0.7, 1.0)  # covariance shrinkage towards the diagonal
DENSITY_PREFIXES = (  # size and the placement of strokes 2, 3: where narrow, displaced show
    "size_",
    "rel2_centroid",
    "rel3_centroid",
    "rel2_gap",
    "rel3_gap",
)


def make_judge(kind: str = "logistic", random_state: int | None = 0, **params) -> Pipeline:
    """An unfitted real (0) vs synthetic (1) classifier with class-balanced weights on feature
    rows (NaN = absent stroke: imputed by the mean for the logistic judge). `params` override
    the classifier's (C; learning_rate, max_leaf_nodes, max_iter)."""
    if kind == "logistic":
        clf = LogisticRegression(C=params.get("C", 0.03), class_weight="balanced", max_iter=5000)
        return make_pipeline(
            StandardScaler(),
            SimpleImputer(strategy="constant", fill_value=0.0, keep_empty_features=True),
            clf,
        )
    if kind == "boosting":
        clf = HistGradientBoostingClassifier(
            max_iter=params.get("max_iter", 100),
            learning_rate=params.get("learning_rate", 0.1),
            max_leaf_nodes=params.get("max_leaf_nodes", 7),
            min_samples_leaf=params.get("min_samples_leaf", 10),
            max_bins=params.get("max_bins", 32),
            l2_regularization=1.0,
            early_stopping=False,
            class_weight="balanced",
            random_state=random_state,
        )
        return make_pipeline(clf)
    raise ValueError(f"unknown judge {kind!r}; use one of logistic, boosting (knn: panel only)")


class CharStandardizer:
    """Per-character z-scores fitted on reference rows (see the module docstring)."""

    def __init__(self, shrink: float = SHRINK):
        self.shrink = shrink

    def fit(self, X: np.ndarray, chars: np.ndarray, ref: np.ndarray) -> CharStandardizer:
        Xr, cr = X[ref], chars[ref]
        n_obs = np.isfinite(Xr).sum(axis=0)
        self.global_mean_ = np.where(n_obs > 0, np.nansum(Xr, axis=0) / np.maximum(n_obs, 1), 0)
        self.means_, counts, var = {}, {}, {}
        dev2 = np.zeros(X.shape[1])
        nobs = np.zeros(X.shape[1])
        for c in np.unique(cr):
            rows = Xr[cr == c]
            n_c = np.isfinite(rows).sum(axis=0)
            m = np.nansum(rows, axis=0) / np.maximum(n_c, 1)
            m[n_c == 0] = np.nan
            self.means_[c] = np.where(np.isfinite(m), m, self.global_mean_)
            d = rows - self.means_[c]
            counts[c] = np.isfinite(rows).sum(axis=0)
            var[c] = np.nansum(d**2, axis=0) / np.maximum(counts[c] - 1, 1)
            dev2 += np.nansum(d**2, axis=0)
            nobs += np.maximum(counts[c] - 1, 0)
        pooled = dev2 / np.maximum(nobs, 1)
        pooled = np.where(pooled > 0, pooled, 1.0)
        self.pooled_sd_ = np.sqrt(pooled)
        self.scales_ = {
            c: np.sqrt((counts[c] * var[c] + self.shrink * pooled) / (counts[c] + self.shrink))
            for c in self.means_
        }
        return self

    def transform(self, X: np.ndarray, chars: np.ndarray) -> np.ndarray:
        Z = (X - self.global_mean_) / self.pooled_sd_  # characters never seen: pooled
        for c in np.unique(chars):
            if c in self.means_:
                rows = chars == c
                Z[rows] = (X[rows] - self.means_[c]) / self.scales_[c]
        return Z


class StrokeCountStandardizer:
    """Per-(character, stroke count) z-scores: mean and variance of the real reference rows of
    that character written with that many strokes, both shrunk (K = shrink rows) towards the
    character's own (`CharStandardizer`); a (character, count) never seen: the character's."""

    def __init__(self, shrink: float = SHRINK):
        self.shrink = shrink

    def fit(self, X, chars, counts, ref) -> StrokeCountStandardizer:
        self.char_ = CharStandardizer(self.shrink).fit(X, chars, ref)
        self.stats_ = {}
        K = self.shrink
        for key in set(zip(chars[ref], counts[ref], strict=True)):
            rows = X[ref & (chars == key[0]) & (counts == key[1])]
            m_c, s_c = self.char_.means_[key[0]], self.char_.scales_[key[0]]
            n = np.isfinite(rows).sum(axis=0)
            m = (np.nansum(rows, axis=0) + K * m_c) / (n + K)
            v = np.nansum((rows - m) ** 2, axis=0)
            self.stats_[key] = (m, np.sqrt((v + K * s_c**2) / (n + K)))
        return self

    def transform(self, X, chars, counts) -> np.ndarray:
        Z = self.char_.transform(X, chars)
        for key in set(zip(chars, counts, strict=True)):
            if key in self.stats_:
                rows = (chars == key[0]) & (counts == key[1])
                m, sd = self.stats_[key]
                Z[rows] = (X[rows] - m) / sd
        return Z


def _design(X_tr, c_tr, y_tr, X_te, c_te, char_z: bool) -> tuple[np.ndarray, np.ndarray]:
    """Raw features, plus per-character z-scores from the real training rows if char_z."""
    if not char_z:
        return X_tr, X_te
    cs = CharStandardizer().fit(X_tr, c_tr, y_tr == 0)
    return np.hstack([X_tr, cs.transform(X_tr, c_tr)]), np.hstack([X_te, cs.transform(X_te, c_te)])


def _quantile_codes(A_tr: np.ndarray, A_te: np.ndarray, n_bins: int = 32):
    """Both matrices mapped to bin codes 0..n_bins-1 of per-column quantiles of A_tr (NaN kept).

    Boosting bins its input anyway; pre-binned input (< max_bins distinct values per column)
    takes its fast path instead of a weighted percentile per bin and column.
    """
    edges = _nanpercentile_columns(A_tr, np.linspace(0, 100, n_bins + 1)[1:-1])

    def code(A):
        out = np.zeros(A.shape)
        for e in edges:  # the number of edges below each value
            out += e < A
        out[np.isnan(A)] = np.nan
        return out

    empty = np.isnan(A_tr).all(axis=0)  # e.g. no training letter has a 2nd stroke: constant
    C_tr, C_te = code(A_tr), code(A_te)
    C_tr[:, empty], C_te[:, empty] = 0.0, 0.0
    return C_tr, C_te


def _nanpercentile_columns(A: np.ndarray, q: np.ndarray) -> np.ndarray:
    """np.nanpercentile(A, q, axis=0), bit for bit: np.percentile of each column's non-NaN
    values, the columns with the same number of them at once (nanpercentile takes one column
    at a time)."""
    out = np.full((len(q), A.shape[1]), np.nan)  # all-NaN columns stay NaN
    n = (~np.isnan(A)).sum(axis=0)
    for m in np.unique(n[n > 0]):
        cols = np.flatnonzero(n == m)
        block = A[:, cols]
        if m < len(A):
            block = np.sort(block, axis=0)[:m]  # NaN sorts last
        out[:, cols] = np.percentile(block, q, axis=0)
    return out


def _knn_scores(X_tr, y_tr, c_tr, X_te, c_te, ks: Sequence[int]) -> np.ndarray:
    """(len(ks), n_te) scores d_R / (d_R + d_S) within each character (0.5 if a class is
    missing for that character)."""
    out = np.full((len(ks), len(X_te)), 0.5)
    for c in np.unique(c_te):
        te = np.flatnonzero(c_te == c)
        tr = c_tr == c
        R, S = X_tr[tr & (y_tr == 0)], X_tr[tr & (y_tr == 1)]
        if len(R) == 0 or len(S) == 0:
            continue
        Q = X_te[te]
        dR = np.sort(np.sqrt(((Q[:, None] - R[None]) ** 2).sum(-1)), axis=1)
        dS = np.sort(np.sqrt(((Q[:, None] - S[None]) ** 2).sum(-1)), axis=1)
        for i, k in enumerate(ks):
            a = dR[:, : min(k, len(R))].mean(axis=1)
            b = dS[:, : min(k, len(S))].mean(axis=1)
            out[i, te] = a / np.maximum(a + b, 1e-12)
    return out


def _gaussian(Z: np.ndarray, lam: float) -> tuple[np.ndarray, np.ndarray]:
    """Mean and covariance of rows Z (NaN = absent; pairwise-complete moments), the covariance
    shrunk towards its diagonal by lam and floored."""
    ok = np.isfinite(Z)
    n = ok.sum(axis=0)
    mu = np.where(n > 0, np.nansum(Z, axis=0) / np.maximum(n, 1), 0.0)
    D = np.where(ok, Z - mu, 0.0)
    pairs = ok.T.astype(float) @ ok.astype(float)
    C = (D.T @ D) / np.maximum(pairs - 1, 1)
    d = np.maximum(np.diag(C), 1e-3)
    C = (1 - lam) * C + lam * np.diag(d) + 1e-3 * np.eye(len(d))
    w, V = np.linalg.eigh(C)
    return mu, (V * np.maximum(w, 1e-3)) @ V.T


def _log_density(Z: np.ndarray, mu: np.ndarray, C: np.ndarray) -> np.ndarray:
    """Gaussian log density (up to a constant per pattern) of every row on its observed
    columns (the marginal of the absent ones)."""
    out = np.zeros(len(Z))
    ok = np.isfinite(Z)
    patterns, inv = np.unique(ok, axis=0, return_inverse=True)
    for k, pat in enumerate(patterns):
        rows = inv.reshape(-1) == k
        if not pat.any():
            continue
        E = Z[np.ix_(rows, pat)] - mu[pat]
        Cp = C[np.ix_(pat, pat)]
        _, logdet = np.linalg.slogdet(Cp)
        out[rows] = -0.5 * (np.einsum("ij,ij->i", E @ np.linalg.inv(Cp), E) + logdet)
    return out


def _density_scores(Z_tr, y_tr, Z_te, lams: Sequence[float]) -> np.ndarray:
    """(len(lams), n_te) sigmoid(log p_S - log p_R), Gaussians fitted per class on Z_tr."""
    out = []
    for lam in lams:
        lr = _log_density(Z_te, *_gaussian(Z_tr[y_tr == 0], lam))
        ls = _log_density(Z_te, *_gaussian(Z_tr[y_tr == 1], lam))
        out.append(1.0 / (1.0 + np.exp(-np.clip(ls - lr, -30, 30))))
    return np.array(out)


def _stroke_counts(X: np.ndarray) -> np.ndarray:
    """Stroke count of every feature_matrix row (all 1 for other matrices)."""
    names = feature_names()
    if X.shape[1] != len(names):
        return np.ones(len(X), dtype=int)
    return np.rint(X[:, names.index("time_n_strokes")]).astype(int)


def _density_design(X_tr, c_tr, y_tr, X_te, c_te) -> tuple[np.ndarray, np.ndarray]:
    """Per-(character, stroke count) z-scores of the density judge's columns."""
    cols = feature_columns(DENSITY_PREFIXES)
    if X_tr.shape[1] != len(cols):
        cols = np.ones(X_tr.shape[1], dtype=bool)
    n_tr, n_te = _stroke_counts(X_tr), _stroke_counts(X_te)
    st = StrokeCountStandardizer().fit(X_tr[:, cols], c_tr, n_tr, y_tr == 0)
    return st.transform(X_tr[:, cols], c_tr, n_tr), st.transform(X_te[:, cols], c_te, n_te)


def _candidates(kind, X_tr, y_tr, c_tr, X_te, c_te, random_state, char_z) -> np.ndarray:
    """(n_candidates, n_te) scores of every hyper-parameter candidate of a judge."""
    if kind == "density":
        Z_tr, Z_te = _density_design(X_tr, c_tr, y_tr, X_te, c_te)
        return _density_scores(Z_tr, y_tr, Z_te, DENSITY_GRID)
    if kind == "knn":
        cols = feature_columns(TRAJECTORY_PREFIXES)
        if X_tr.shape[1] != len(cols):  # not a feature_matrix (e.g. a column subset): all
            cols = np.ones(X_tr.shape[1], dtype=bool)
        return _knn_scores(X_tr[:, cols], y_tr, c_tr, X_te[:, cols], c_te, KNN_GRID)
    A_tr, A_te = _design(X_tr, c_tr, y_tr, X_te, c_te, char_z)
    if kind == "logistic":
        A_tr, A_te = np.nan_to_num(A_tr), np.nan_to_num(A_te)  # absent stroke j: 0
        out = []
        for C in LOGISTIC_GRID:
            out.append(make_judge("logistic", C=C).fit(A_tr, y_tr).predict_proba(A_te)[:, 1])
        return np.array(out)
    if kind == "boosting":
        A_tr, A_te = _quantile_codes(A_tr, A_te)
        out = []
        for lr, leaves in BOOST_GRID:
            model = make_judge(
                "boosting",
                random_state,
                learning_rate=lr,
                max_leaf_nodes=leaves,
                max_iter=max(BOOST_STAGES),
            ).fit(A_tr, y_tr)
            staged = list(model[-1].staged_predict_proba(A_te))
            out += [staged[n - 1][:, 1] for n in BOOST_STAGES]
        return np.array(out)
    raise ValueError(f"unknown judge {kind!r}; use one of {', '.join(PANEL)}")


def _fit_score(
    kind, X_tr, y_tr, c_tr, g_tr, X_te, c_te, random_state, char_z, n_inner, tuned=None
) -> tuple[np.ndarray, int]:
    """(scores of X_te, candidate) by judge `kind` fitted on the training rows, its
    hyper-parameter candidate picked by an inner cross-validation over the groups g_tr (real
    writers / synth groups) by AUC, or given (`tuned`: no inner cross-validation)."""
    cand_te = _candidates(kind, X_tr, y_tr, c_tr, X_te, c_te, random_state, char_z)
    if tuned is not None:
        return cand_te[min(tuned, len(cand_te) - 1)], tuned
    if len(cand_te) == 1:
        return cand_te[0], 0
    rng = np.random.default_rng(random_state)
    inner = np.empty(len(y_tr), dtype=int)
    for label in (0, 1):
        rows = y_tr == label
        inner[rows] = _group_folds(list(g_tr[rows]), n_inner, rng)
    oof = np.full((len(cand_te), len(y_tr)), np.nan)
    for k in np.unique(inner):
        tr, te = inner != k, inner == k
        if len(np.unique(y_tr[tr])) < 2:
            continue
        oof[:, te] = _candidates(
            kind, X_tr[tr], y_tr[tr], c_tr[tr], X_tr[te], c_tr[te], random_state, char_z
        )
    ok = np.isfinite(oof[0])
    if len(np.unique(y_tr[ok])) < 2:
        return cand_te[0], 0
    auc = [roc_auc_score(y_tr[ok], o[ok]) for o in oof]
    best = int(np.argmax(auc))
    return cand_te[best], best


def _group_folds(groups: Sequence[str], n_folds: int, rng: np.random.Generator) -> np.ndarray:
    """Fold of every row: whole groups, shuffled, dealt round robin."""
    uniq = np.array(sorted(set(groups)))
    fold_of = dict(
        zip(uniq[rng.permutation(len(uniq))], np.arange(len(uniq)) % n_folds, strict=True)
    )
    return np.array([fold_of[g] for g in groups], dtype=int)


def fold_ids(
    writers: Sequence[str],
    n_synth: int,
    n_folds: int = 3,
    random_state: int | None = 0,
    synth_groups: Sequence[str] | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Folds of real rows (by writer) and synthesized rows (at random, or by synth_groups)."""
    rng = np.random.default_rng(random_state)
    n_folds = max(2, min(n_folds, len(set(writers))))
    real = _group_folds(writers, n_folds, rng)
    if synth_groups is None:
        synth = rng.permutation(np.arange(n_synth) % n_folds)
    else:
        synth = _group_folds(synth_groups, n_folds, rng)
    return real, synth


@dataclass(frozen=True)
class CrossFit:
    """One judge's cross-fitting of one comparison, planned: all rows (real, synthesized,
    extra), their outer fold, and the outer folds to fit (`task` gives each one's arguments of
    `_fit_score`). Run the tasks anywhere, in any order; `scores` puts them together."""

    kind: str
    X: np.ndarray
    y: np.ndarray
    c: np.ndarray
    g: np.ndarray
    fold: np.ndarray
    folds: tuple[int, ...]  # outer folds with both classes in training (the others: NaN)
    n_real: int
    n_synth: int
    random_state: int | None
    char_z: bool
    n_inner: int
    tuned: Mapping[int, int]

    def task(self, k: int) -> tuple:
        """The arguments of `_fit_score` for outer fold k."""
        tr, te = self.fold != k, self.fold == k
        return (self.kind, self.X[tr], self.y[tr], self.c[tr], self.g[tr], self.X[te]) + (
            self.c[te],
            self.random_state,
            self.char_z,
            self.n_inner,
            self.tuned.get(k),
        )

    def cost(self, k: int) -> float:
        """A scheduling estimate of task k's time (the biggest first balances the workers)."""
        n_tr = int((self.fold != k).sum())
        inner = 1 if self.tuned.get(k) is not None else 1 + self.n_inner
        return JUDGE_COST.get(self.kind, 1.0) * inner * n_tr * self.X.shape[1]

    def scores(
        self, got: Sequence[tuple[np.ndarray, int]], chosen: dict[int, int] | None = None
    ) -> tuple[np.ndarray, np.ndarray]:
        """(s_real, s_synth) from the (scores, candidate) of every task, in `folds` order."""
        s = np.full(len(self.X), np.nan)
        for k, (scores, candidate) in zip(self.folds, got, strict=True):
            s[self.fold == k] = scores
            if chosen is not None:
                chosen[k] = candidate
        return s[: self.n_real], s[self.n_real : self.n_real + self.n_synth]


# relative time per training row and feature of a task, by judge (measured on UNIPEN folds;
# only the order of the tasks depends on it, never a score)
JUDGE_COST = {"boosting": 4.0, "logistic": 2.0, "knn": 0.5, "density": 0.3}


def cross_fit_plan(
    X_real: np.ndarray,
    writers: Sequence[str],
    X_synth: np.ndarray,
    kind: str = "logistic",
    n_folds: int = 3,
    random_state: int | None = 0,
    synth_groups: Sequence[str] | None = None,
    chars_real: Sequence[str] | None = None,
    chars_synth: Sequence[str] | None = None,
    char_z: bool = True,
    n_inner: int = N_INNER,
    X_extra: np.ndarray | None = None,
    writers_extra: Sequence[str] | None = None,
    chars_extra: Sequence[str] | None = None,
    tuned: Mapping[int, int] | None = None,
) -> CrossFit:
    """The cross-fitting `cross_fit_scores` runs, planned (same arguments)."""
    writers = np.asarray(writers)
    f_real, f_synth = fold_ids(writers, len(X_synth), n_folds, random_state, synth_groups)
    one = chars_real is None or chars_synth is None
    c_real = np.zeros(len(X_real), dtype=str) if one else np.asarray(chars_real)
    c_synth = np.zeros(len(X_synth), dtype=str) if one else np.asarray(chars_synth)
    rng = np.random.default_rng(random_state)
    g_synth = (
        np.asarray(synth_groups).astype(str)
        if synth_groups is not None
        else rng.permutation(np.arange(len(X_synth)) % n_inner).astype(str)
    )
    X = np.vstack([X_real, X_synth])
    y = np.concatenate([np.zeros(len(X_real), int), np.ones(len(X_synth), int)])
    c = np.concatenate([c_real, c_synth])
    g = np.concatenate([np.char.add("r:", writers.astype(str)), np.char.add("s:", g_synth)])
    fold = np.concatenate([f_real, f_synth])
    if X_extra is not None and len(X_extra) and kind != "knn":  # k-NN: would find the
        # generator's own sources among the real neighbours of every synthesized row
        c_extra = np.zeros(len(X_extra), dtype=str) if one else np.asarray(chars_extra)
        X = np.vstack([X, X_extra])
        y = np.concatenate([y, np.zeros(len(X_extra), int)])
        c = np.concatenate([c, c_extra])
        w_e = np.asarray(writers_extra).astype(str)
        g = np.concatenate([g, np.char.add("e:", w_e)])
        fold_of = (
            {} if synth_groups is None else dict(zip(g_synth.astype(str), f_synth, strict=True))
        )
        # extra rows of a writer that is also a synthesized group (a generator's source)
        # leave training with that group, so its own letters cannot vouch for its fakes
        f_extra = np.array([fold_of.get(w, -1) for w in w_e], dtype=int)
        fold = np.concatenate([fold, f_extra])
    folds = tuple(int(k) for k in np.unique(f_real) if len(np.unique(y[fold != k])) >= 2)
    return CrossFit(
        kind,
        X,
        y,
        c,
        g,
        fold,
        folds,
        len(X_real),
        len(X_synth),
        random_state,
        char_z and not one,
        n_inner,
        dict(tuned or {}),
    )


def run_cross_fits(
    plans: Sequence[CrossFit], n_jobs: int = 1
) -> list[list[tuple[np.ndarray, int]]]:
    """The (scores, candidate) of every task of every plan (per plan, in its `folds` order).

    n_jobs > 1: all tasks of all plans in one pool of n_jobs processes (loky, one BLAS/OpenMP
    thread each), the costliest first; every task is seeded on its own, so the results are
    those of n_jobs = 1 bit for bit."""
    tasks = [(i, k) for i, plan in enumerate(plans) for k in plan.folds]
    got: dict[tuple[int, int], tuple[np.ndarray, int]] = {}
    if n_jobs > 1 and len(tasks) > 1:
        order = sorted(tasks, key=lambda t: -plans[t[0]].cost(t[1]))  # stable: ties in order
        with parallel_config(backend="loky", inner_max_num_threads=1):
            run = Parallel(n_jobs=min(n_jobs, len(tasks)))
            out = run(delayed(_fit_score_1)(*plans[i].task(k)) for i, k in order)
        got = dict(zip(order, out, strict=True))
    else:
        got = {(i, k): _fit_score_1(*plans[i].task(k)) for i, k in tasks}
    return [[got[(i, k)] for k in plan.folds] for i, plan in enumerate(plans)]


def cross_fit_scores(
    X_real: np.ndarray,
    writers: Sequence[str],
    X_synth: np.ndarray,
    kind: str = "logistic",
    n_folds: int = 3,
    random_state: int | None = 0,
    synth_groups: Sequence[str] | None = None,
    chars_real: Sequence[str] | None = None,
    chars_synth: Sequence[str] | None = None,
    char_z: bool = True,
    n_inner: int = N_INNER,
    X_extra: np.ndarray | None = None,
    writers_extra: Sequence[str] | None = None,
    chars_extra: Sequence[str] | None = None,
    n_jobs: int = 1,
    tuned: Mapping[int, int] | None = None,
    chosen: dict[int, int] | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Out-of-fold scores (higher = synthetic) of every real and synthesized row.

    Folds from `fold_ids`; in each, judge `kind` (one of PANEL) is tuned by inner CV and fitted
    on the other folds. Needs at least 2 real writers; synth_groups (e.g. writers of a human
    'generator') keeps whole groups out of the judge that scores them. Without chars every
    row counts as one character (no per-character z-scores; k-NN over all rows).
    X_extra: real rows of other writers (e.g. the generator's training letters) added as real
    to every training fold and never scored, so the judge learns what is common to people
    rather than which few writers are real (with few writers a held-out writer otherwise
    looks unlike the real class it was removed from, which biases scores of real rows up).
    n_jobs: processes for the outer folds (the scores are the same for any n_jobs).
    tuned: the hyper-parameter candidate of each outer fold, given (no inner cross-validation;
    e.g. those the same judge chose on the natural letters); chosen: filled with the
    candidate each outer fold used.
    """
    plan = cross_fit_plan(
        X_real,
        writers,
        X_synth,
        kind,
        n_folds,
        random_state,
        synth_groups,
        chars_real,
        chars_synth,
        char_z,
        n_inner,
        X_extra,
        writers_extra,
        chars_extra,
        tuned,
    )
    return plan.scores(run_cross_fits([plan], n_jobs)[0], chosen)


def _fit_score_1(*args) -> tuple[np.ndarray, int]:
    """_fit_score on one BLAS/OpenMP thread (small fits: threads only oversubscribe)."""
    with threadpool_limits(limits=1):
        return _fit_score(*args)


@dataclass(frozen=True)
class Trials:
    """5-choice trials: the character of each trial and whether the judge found the synthetic."""

    chars: np.ndarray  # (n,) str
    correct: np.ndarray  # (n,) bool

    @property
    def n(self) -> int:
        return len(self.correct)

    @property
    def accuracy(self) -> float:
        return float(self.correct.mean()) if self.n else float("nan")


def _groups(idx: np.ndarray, keys: np.ndarray) -> list[np.ndarray]:
    """idx split by key (one array per distinct key)."""
    _, inv = np.unique(keys, return_inverse=True)
    return np.split(idx[np.argsort(inv, kind="stable")], np.cumsum(np.bincount(inv)))[:-1]


def five_choice(
    chars_real: Sequence[str],
    s_real: np.ndarray,
    chars_synth: Sequence[str],
    s_synth: np.ndarray,
    n_decoys: int = N_DECOYS,
    random_state: int | None = 0,
    writers_real: Sequence[str] | None = None,
) -> Trials:
    """One trial per synthesized sample: it and n_decoys real samples of its character.

    With `writers_real`, the decoys come from n_decoys distinct writers (one sample each), so
    they are as independent as the synthesized one; samples of one writer share a style, and
    decoys that share writers lift the odd one out above chance. Characters with fewer
    writers (or samples) than n_decoys get no trials. The judge is right when the synthesized
    sample has the strictly highest score (a k-way tie is right with probability 1/k).
    """
    rng = np.random.default_rng(random_state)
    chars_real, chars_synth = np.asarray(chars_real), np.asarray(chars_synth)
    writers = np.asarray(writers_real) if writers_real is not None else np.arange(len(chars_real))
    scored = np.isfinite(s_real)
    out_c, out_ok = [], []
    for c in np.unique(chars_synth):
        pool = np.flatnonzero((chars_real == c) & scored)
        by_writer = _groups(pool, writers[pool])
        if len(by_writer) < n_decoys and writers_real is not None:
            continue
        if writers_real is None and len(pool) < n_decoys:
            continue
        for i in np.flatnonzero(chars_synth == c):
            if not np.isfinite(s_synth[i]):
                continue
            picked = rng.choice(len(by_writer), n_decoys, replace=False)
            decoys = s_real[[rng.choice(by_writer[w]) for w in picked]]
            top = max(decoys.max(), s_synth[i])
            ties = int((decoys == top).sum()) + int(s_synth[i] == top)
            out_c.append(c)
            out_ok.append(bool(s_synth[i] == top and rng.random() < 1.0 / ties))
    return Trials(np.array(out_c, dtype=str), np.array(out_ok, dtype=bool))


def c2st(s_real: np.ndarray, s_synth: np.ndarray) -> tuple[float, float]:
    """(balanced accuracy at score 0.5, ROC AUC) of out-of-fold scores; both 0.5 at chance."""
    y = np.concatenate([np.zeros(len(s_real)), np.ones(len(s_synth))])
    s = np.concatenate([s_real, s_synth])
    y, s = y[np.isfinite(s)], s[np.isfinite(s)]
    if len(np.unique(y)) < 2:  # nothing scored on one side
        return float("nan"), float("nan")
    return float(balanced_accuracy_score(y, s >= 0.5)), float(roc_auc_score(y, s))


def participants(
    trials: Trials, n_participants: int, n_items: int, random_state: int | None = 0
) -> np.ndarray:
    """Accuracies of virtual participants, each answering one trial of n_items distinct
    characters (the paper: 68 people x 20 characters), drawn from the trial pool."""
    rng = np.random.default_rng(random_state)
    chars = np.unique(trials.chars)
    if len(chars) == 0:
        return np.array([])
    by_char = {c: np.flatnonzero(trials.chars == c) for c in chars}
    n_items = min(n_items, len(chars))
    acc = np.empty(n_participants)
    for i in range(n_participants):
        picked = rng.choice(chars, n_items, replace=False)
        acc[i] = np.mean([trials.correct[rng.choice(by_char[c])] for c in picked])
    return acc


def concat(trials: Sequence[Trials]) -> Trials:
    """Pool trials (e.g. over writer folds)."""
    if not trials:
        return Trials(np.array([], dtype=str), np.array([], dtype=bool))
    return Trials(
        np.concatenate([t.chars for t in trials]), np.concatenate([t.correct for t in trials])
    )


@dataclass(frozen=True)
class JudgeResult:
    """One judge on one real-vs-synthetic comparison."""

    trials: Trials
    c2st: tuple[float, float]  # (balanced accuracy, ROC AUC)
    scores: tuple[np.ndarray, np.ndarray]  # out-of-fold (s_real, s_synth)
    tuned: dict[int, int] = field(default_factory=dict)  # outer fold -> candidate it used


@dataclass(frozen=True)
class Comparison:
    """One real-vs-synthetic comparison for the panel: the arguments of `judge_panel` but
    n_jobs (`judge_panels` judges many comparisons at once)."""

    real: Sequence[Prepared]
    synth: Sequence[Prepared]
    random_state: int | None = 0
    n_folds: int | None = None
    synth_groups: Sequence[str] | None = None
    judges: Sequence[str] = PANEL
    X: tuple[np.ndarray, np.ndarray] | None = None
    columns: np.ndarray | None = None
    char_z: bool = True
    extra_real: Sequence[Prepared] | None = None
    X_extra: np.ndarray | None = None
    tuned: Mapping[str, Mapping[int, int]] | None = None


def judge_panel(
    real: Sequence[Prepared],
    synth: Sequence[Prepared],
    random_state: int | None = 0,
    n_folds: int | None = None,
    synth_groups: Sequence[str] | None = None,
    judges: Sequence[str] = PANEL,
    X: tuple[np.ndarray, np.ndarray] | None = None,
    columns: np.ndarray | None = None,
    char_z: bool = True,
    extra_real: Sequence[Prepared] | None = None,
    X_extra: np.ndarray | None = None,
    n_jobs: int = 1,
    tuned: Mapping[str, Mapping[int, int]] | None = None,
) -> dict[str, JudgeResult]:
    """Every judge of the panel on real vs synth: cross-fitted scores, 5-choice trials, C2ST.

    n_folds: outer folds over the real writers (None: one per writer, at most 5). Decoys come
    from N_DECOYS distinct writers when there are that many. X: precomputed feature matrices
    (real, synth); columns: a boolean mask of the features to use (ablations; the k-NN judge
    always uses the trajectory columns). extra_real (features X_extra): real letters of
    writers in neither set, real in every training fold and never scored (see
    `cross_fit_scores`); n_jobs: processes for the judges' outer folds (all of them in one
    pool); tuned: per judge, its hyper-parameters given (`JudgeResult.tuned` of another
    comparison), not re-tuned.
    """
    comparison = Comparison(
        real,
        synth,
        random_state,
        n_folds,
        synth_groups,
        judges,
        X,
        columns,
        char_z,
        extra_real,
        X_extra,
        tuned,
    )
    return judge_panels([comparison], n_jobs)[0]


def _plans(cmp: Comparison) -> list[CrossFit]:
    """The cross-fitting of every judge of one comparison, planned."""
    Xr, Xs = cmp.X if cmp.X is not None else (feature_matrix(cmp.real), feature_matrix(cmp.synth))
    writers = [p.writer for p in cmp.real]
    chars_r, chars_s = [p.char for p in cmp.real], [p.char for p in cmp.synth]
    extra = list(cmp.extra_real or [])
    X_extra = cmp.X_extra
    if extra and X_extra is None:
        X_extra = feature_matrix(extra)
    w_extra, c_extra = [p.writer for p in extra], [p.char for p in extra]
    n_folds = cmp.n_folds or min(len(set(writers)), 5)
    plans = []
    for kind in cmp.judges:
        A_r, A_s, A_e = Xr, Xs, X_extra
        if cmp.columns is not None and kind != "knn":
            A_r, A_s = Xr[:, cmp.columns], Xs[:, cmp.columns]
            A_e = None if X_extra is None else X_extra[:, cmp.columns]
        plans.append(
            cross_fit_plan(
                A_r,
                writers,
                A_s,
                kind,
                n_folds,
                cmp.random_state,
                cmp.synth_groups,
                chars_r,
                chars_s,
                cmp.char_z,
                X_extra=A_e if extra else None,
                writers_extra=w_extra,
                chars_extra=c_extra,
                tuned=(cmp.tuned or {}).get(kind),
            )
        )
    return plans


def judge_panels(
    comparisons: Sequence[Comparison], n_jobs: int = 1
) -> list[dict[str, JudgeResult]]:
    """`judge_panel` of every comparison, all their judges' outer folds in one pool of n_jobs
    processes (`run_cross_fits`): the same results as one judge_panel call each, bit for bit."""
    plans = [_plans(cmp) for cmp in comparisons]
    flat = [p for ps in plans for p in ps]
    got = iter(run_cross_fits(flat, n_jobs))
    out = []
    for cmp, ps in zip(comparisons, plans, strict=True):
        chars_r, chars_s = [p.char for p in cmp.real], [p.char for p in cmp.synth]
        writers = [p.writer for p in cmp.real]
        distinct = writers if len(set(writers)) >= N_DECOYS else None
        results = {}
        for kind, plan in zip(cmp.judges, ps, strict=True):
            s_r, s_s = plan.scores(next(got), chosen := {})
            trials = five_choice(
                chars_r, s_r, chars_s, s_s, random_state=cmp.random_state, writers_real=distinct
            )
            results[kind] = JudgeResult(trials, c2st(s_r, s_s), (s_r, s_s), chosen)
        out.append(results)
    return out


def best_judge(results: dict[str, JudgeResult]) -> tuple[str, JudgeResult]:
    """The judge with the highest 5-choice accuracy (ties: the first in panel order)."""
    name = max(results, key=lambda k: results[k].trials.accuracy)
    return name, results[name]

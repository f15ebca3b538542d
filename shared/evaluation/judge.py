"""Automatic stand-ins for the paper's participants: a cross-fitted real-vs-synthetic judge.

The judge is a probabilistic classifier on `features.feature_matrix` rows. Scores are
cross-fitted: real samples are split into folds by writer and synthesized ones at random, and
every sample is scored by a judge fitted on the other folds only, so no sample is scored by a
judge that saw it (or, for real samples, saw its writer).

- 5-choice trial (the paper's test): 4 held-out human samples and 1 synthesized one of the same
  character; the judge picks the one it scores most synthetic. Chance is 0.2.
- C2ST (two-sample classifier test): balanced accuracy at 0.5 and ROC AUC of the same scores;
  chance is 0.5.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from sklearn.ensemble import HistGradientBoostingClassifier
from sklearn.linear_model import LogisticRegression
from sklearn.metrics import balanced_accuracy_score, roc_auc_score
from sklearn.pipeline import Pipeline, make_pipeline
from sklearn.preprocessing import StandardScaler
from threadpoolctl import threadpool_limits

JUDGES = ("logistic", "boosting")
N_DECOYS = 4


def make_judge(kind: str = "logistic", random_state: int | None = 0) -> Pipeline:
    """An unfitted real (0) vs synthetic (1) classifier with class-balanced weights."""
    if kind == "logistic":
        clf = LogisticRegression(C=0.1, class_weight="balanced", max_iter=5000)
    elif kind == "boosting":
        clf = HistGradientBoostingClassifier(
            max_iter=150,
            learning_rate=0.08,
            max_leaf_nodes=15,
            l2_regularization=1.0,
            class_weight="balanced",
            random_state=random_state,
        )
    else:
        raise ValueError(f"unknown judge {kind!r}; use one of {', '.join(JUDGES)}")
    return make_pipeline(StandardScaler(), clf)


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


def cross_fit_scores(
    X_real: np.ndarray,
    writers: Sequence[str],
    X_synth: np.ndarray,
    kind: str = "logistic",
    n_folds: int = 3,
    random_state: int | None = 0,
    synth_groups: Sequence[str] | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Out-of-fold P(synthetic) for every real and synthesized row (folds from `fold_ids`).

    Needs at least 2 real writers; synth_groups (e.g. writers of a human 'generator') keeps
    whole groups out of the judge that scores them.
    """
    f_real, f_synth = fold_ids(writers, len(X_synth), n_folds, random_state, synth_groups)
    s_real, s_synth = np.full(len(X_real), np.nan), np.full(len(X_synth), np.nan)
    with threadpool_limits(limits=1):  # small fits; threads only oversubscribe the cores
        for k in np.unique(f_real):
            tr_r, tr_s = f_real != k, f_synth != k
            X = np.vstack([X_real[tr_r], X_synth[tr_s]])
            y = np.concatenate([np.zeros(tr_r.sum()), np.ones(tr_s.sum())])
            judge = make_judge(kind, random_state).fit(X, y)
            s_real[~tr_r] = judge.predict_proba(X_real[~tr_r])[:, 1]
            if (~tr_s).any():
                s_synth[~tr_s] = judge.predict_proba(X_synth[~tr_s])[:, 1]
    return s_real, s_synth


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

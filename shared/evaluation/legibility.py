"""Legibility: a character recognizer trained on human samples, applied to synthesized ones.

The recognizer is an RBF support-vector classifier on standardized shape vectors
(`features.shape_vector`, 32 path points) plus the stroke count. Its vocabulary is every symbol
it was trained on, not only the characters being evaluated. Legibility of a set is the
recognizer's accuracy on it; `casefold` also counts a letter read in the other case as right
(the normalized frame removes size, so c/C, o/O/0, s/S ... are ambiguous even for people's
samples).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from sklearn.pipeline import Pipeline, make_pipeline
from sklearn.preprocessing import StandardScaler
from sklearn.svm import SVC

from shared.evaluation.features import shape_matrix
from shared.preprocessing import Prepared


def recognizer_inputs(items: Sequence[Prepared]) -> np.ndarray:
    """(n, 65) shape vector and stroke count of every instance."""
    return np.column_stack([shape_matrix(items), [p.n_strokes for p in items]])


def make_recognizer(C: float = 10.0, random_state: int | None = 0) -> Pipeline:
    """An unfitted standardize + RBF-SVC recognizer."""
    return make_pipeline(StandardScaler(), SVC(C=C, gamma="scale", random_state=random_state))


def fit_recognizer(items: Sequence[Prepared], random_state: int | None = 0) -> Pipeline:
    """A recognizer fitted on human instances (labels = their characters)."""
    return make_recognizer(random_state=random_state).fit(
        recognizer_inputs(items), [p.char for p in items]
    )


@dataclass(frozen=True)
class Reading:
    """What the recognizer read for each instance of a set."""

    chars: np.ndarray  # (n,) true characters
    read: np.ndarray  # (n,) recognized characters

    @property
    def correct(self) -> np.ndarray:
        return self.chars == self.read

    @property
    def correct_casefold(self) -> np.ndarray:
        return np.char.lower(self.chars) == np.char.lower(self.read)

    def accuracy(self, casefold: bool = False) -> float:
        ok = self.correct_casefold if casefold else self.correct
        return float(ok.mean()) if len(ok) else float("nan")

    def per_char(self) -> dict[str, float]:
        """Accuracy per true character."""
        return {str(c): float(self.correct[self.chars == c].mean()) for c in np.unique(self.chars)}


def read(recognizer: Pipeline, items: Sequence[Prepared]) -> Reading:
    """The recognizer's reading of `items` (empty sets give an empty Reading)."""
    chars = np.array([p.char for p in items], dtype=str)
    if not items:
        return Reading(chars, chars.copy())
    return Reading(chars, np.asarray(recognizer.predict(recognizer_inputs(items)), dtype=str))


def concat(readings: Sequence[Reading]) -> Reading:
    """Pool readings (e.g. over writer folds)."""
    if not readings:
        empty = np.array([], dtype=str)
        return Reading(empty, empty)
    return Reading(
        np.concatenate([r.chars for r in readings]), np.concatenate([r.read for r in readings])
    )

"""Legibility: a letter recognizer trained on people's letters, applied to synthesized ones.

A letter (a `Prepared` instance, real or synthesized, both rendered through
`generation.render_all`) is described by ink features (`quill.evaluation.ink`), all in its box
frame (bounding box centred, longer side spanning [-1, 1], aspect ratio kept):

- 8 pen-direction maps: ink mass split between the two nearest of 8 directions, splatted
  anti-aliased on a 32 x 32 raster, blurred (sigma 2 px), pooled to 4 x 4 (128 values);
- the ink raster itself, blurred (sigma 1.5 px) and pooled to 8 x 8 (64);
  (each map is divided by the letter's total ink and square-rooted)
- the pen-down path resampled to 32 points by arc length (64);
- per stroke, for the first 3: centroid, half-extent, share of ink; log stroke count (16);
- log height / width (1).

Standardized, they feed a one-hidden-layer MLP (256 ReLU units, L2 alpha 1e-3, Adam, early
stopping on a seeded 10% split). Training takes at most `max_per_char` = 1000 instances per
letter (seeded) of the letters a-z, A-Z only (`LETTERS`: what quill models; other symbols are
dropped). The reading is case-folded first: with p(c) the MLP's probabilities, the letter is
argmax_k sum_{c: lower(c) = k} p(c), then the more probable of its two cases (so mass split
between c and C is not lost to e). `Reading.accuracy(casefold=True)` counts 'c' read as 'C'
right: size is normalized away, so c/C, o/O, s/S ... are ambiguous even for people's letters.

Measured (rendered letters throughout, one core; fit time includes featurizing):
(a) UNIPEN (all 220 donors) -> all 928 UJI v1 letters; (b) UNIPEN, `writer_split(0.3, 0)` ->
154 train / 66 test donors; `bal` = at most 100 test letters per letter, seeded; `all` = all
18,019 test letters; (c) all UJI v1 letters -> all 72,149 UNIPEN letters. cf = case-folded
accuracy, wd = mean of the worst 10% of per-letter case-folded accuracies.

| features + classifier (cap per letter)                  | (a) cf | (b) bal cf | fit  |
| ------------------------------------------------------- | ------ | ---------- | ---- |
| plain argmax decision, dir8 pooled 8x8 (512) + LogReg   | 0.849  | 0.825      | 23 s |
| the same + MLP 256 (300)                                | 0.857  | 0.837      | 11 s |
| dir8 8x8 + raster 16x16 + path + count/aspect, MLP      | 0.853  | 0.843      | 19 s |
| the same + orientation maps 8x8, MLP                    | 0.859  | 0.845      | 32 s |
| dir8 4x4 + raster 8x8 + path + count/aspect, LogReg     | 0.860  | 0.856      | 22 s |
| final features, folded decision, MLP (300)              | 0.887  | 0.871      | 16 s |
| the same, LogReg C = 0.1 (300)                          | 0.878  | 0.866      | 20 s |
| without per-stroke summaries (300)                      | 0.878  | 0.864      | 20 s |
| + one random-affine copy (shear, stretch, tilt) (300)   | 0.874  | 0.867      | 54 s |
| + orientation maps 4x4 (300)                            | 0.880  | 0.871      | 16 s |
| grid 24, dir 6x6, raster 12x12 (300)                    | 0.863  | 0.868      | 24 s |
| MLP 512, alpha 1e-2 (300)                               | 0.890  | 0.871      | 27 s |
| final (600)                                             | 0.909  | 0.881      | 32 s |
| final (600), trained on unrendered letters              | 0.893  | 0.883      | 28 s |
| **final (1000)**                                        | 0.908  | 0.892      | 50 s |
| MLP 512 (1000)                                          | 0.905  | 0.893      | 96 s |
| MLP 256-128 (1000)                                      | 0.906  | 0.890      | 57 s |
| MLP alpha 1e-2 (1000)                                   | 0.909  | 0.881      | 97 s |
| LogReg C = 0.1 (1000)                                   | 0.901  | 0.881      | 79 s |

(Fit times are wall seconds on a machine shared with other jobs, so +-30%.)

The folded decision adds 0.003-0.013 to (a) and +-0.003 to (b) over the plain argmax.
`fit_recognizer` (final, 1000): (a) cf 0.906, exact 0.766, wd 0.750, fit 52 s; (b all) cf
0.861, exact 0.747, wd 0.715 (l 0.53: an undotted i, an I and an l are one vertical bar),
fit 54 s; (c) cf 0.649, wd 0.445, fit 1.3 s (UJI has 18 letters per character). Reading: about
0.3-0.45 s per 1,000 letters. Absolute size (`norm.scale`) is not a feature: across UNIPEN
tablets it spans 10x for one letter.
"""

from __future__ import annotations

import string
from collections.abc import Collection, Mapping, Sequence
from dataclasses import dataclass

import numpy as np
from sklearn.base import BaseEstimator, ClassifierMixin
from sklearn.linear_model import LogisticRegression
from sklearn.neural_network import MLPClassifier
from sklearn.pipeline import Pipeline, make_pipeline
from sklearn.preprocessing import StandardScaler

from quill.evaluation import ink
from quill.preprocessing import Prepared

__all__ = [
    "LETTERS",
    "InkFeatures",
    "featurize",
    "cap_per_char",
    "Recognizer",
    "decide",
    "fit_recognizer",
    "Reading",
    "read",
    "concat",
    "worst_decile",
]

# what quill models, the recognizer's default vocabulary (a set: `c in LETTERS` is exact)
LETTERS: frozenset[str] = frozenset(string.ascii_letters)


@dataclass(frozen=True)
class InkFeatures:
    """Which ink descriptions make a letter's feature vector (see `quill.evaluation.ink`)."""

    grid: int = 32  # splatting raster, pixels per side
    directions: int = 8  # pen-direction channels (0: none)
    dir_pool: int = 4  # direction maps pooled to dir_pool x dir_pool
    dir_sigma: float = 2.0  # blur of the direction maps, pixels
    orientations: int = 0  # orientation (theta mod pi) channels (0: none)
    raster_pool: int = 8  # ink raster pooled to raster_pool x raster_pool (0: none)
    raster_sigma: float = 1.5
    path_points: int = 32  # arc-length path points (0: none)
    strokes: int = 3  # per-stroke summaries of the first `strokes` strokes (0: none)

    def matrix(self, letters: ink.Ink) -> np.ndarray:
        """(n, d) feature matrix of the letters."""
        g = self.grid
        parts = []
        if self.directions:
            maps = ink.ink_maps(letters, g, self.directions, True, self.dir_sigma, self.dir_pool)
            parts.append(_flat(maps))
        if self.orientations:
            maps = ink.ink_maps(letters, g, self.orientations, False, self.dir_sigma, self.dir_pool)
            parts.append(_flat(maps))
        if self.raster_pool:
            maps = ink.ink_maps(letters, g, 1, True, self.raster_sigma, self.raster_pool)
            parts.append(_flat(maps))
        if self.path_points:
            parts.append(ink.arc_path(letters, self.path_points))
        if self.strokes:
            parts.append(ink.stroke_summary(letters, self.strokes))
        parts.append(letters.aspect[:, None])
        return np.concatenate(parts, axis=1)


def _flat(maps: np.ndarray) -> np.ndarray:
    """(n, ...) -> (n, prod(...)), also for n = 0."""
    return maps.reshape(maps.shape[0], int(np.prod(maps.shape[1:])))


def featurize(items: Sequence[Prepared], features: InkFeatures | None = None) -> np.ndarray:
    """(n, d) feature matrix of prepared letters."""
    return (features or InkFeatures()).matrix(ink.stack(items))


def cap_per_char(
    items: Sequence[Prepared], max_per_char: int | None, random_state: int | None = 0
) -> list[Prepared]:
    """At most `max_per_char` instances of each character, drawn without replacement (seeded),
    in their original order."""
    if max_per_char is None:
        return list(items)
    chars = np.array([p.char for p in items], dtype=str)
    rng = np.random.default_rng(random_state)
    keep = np.zeros(len(items), dtype=bool)
    for c in np.unique(chars):
        idx = np.flatnonzero(chars == c)
        keep[rng.permutation(idx)[:max_per_char]] = True
    return [p for p, k in zip(items, keep, strict=True) if k]


class Recognizer(ClassifierMixin, BaseEstimator):
    """Letters (Prepared instances) -> characters (see the module docstring).

    Hyper-parameters: `features` (None: `InkFeatures()`), `classifier` ("mlp" or "logreg"),
    `hidden` and `alpha` (MLP), `C` (logistic regression), `max_per_char` (training cap per
    character, seeded; None: all), `vocabulary` (characters trained on; None: every one given),
    `fold_case` (case-folded decision, `decide`), `random_state`. Learned: `model_` (standardize
    + classifier pipeline), `classes_`. `fit(items)` takes the labels from `items[i].char`.
    """

    def __init__(
        self,
        features: InkFeatures | None = None,
        classifier: str = "mlp",
        hidden: tuple[int, ...] = (256,),
        alpha: float = 1e-3,
        C: float = 0.1,
        max_per_char: int | None = 1000,
        vocabulary: Collection[str] | None = LETTERS,
        fold_case: bool = True,
        random_state: int | None = 0,
    ) -> None:
        self.features = features
        self.classifier = classifier
        self.hidden = hidden
        self.alpha = alpha
        self.C = C
        self.max_per_char = max_per_char
        self.vocabulary = vocabulary
        self.fold_case = fold_case
        self.random_state = random_state

    def _model(self) -> Pipeline:
        if self.classifier == "mlp":
            clf = MLPClassifier(
                self.hidden,
                alpha=self.alpha,
                early_stopping=True,
                max_iter=200,
                random_state=self.random_state,
            )
        elif self.classifier == "logreg":
            clf = LogisticRegression(C=self.C, max_iter=500)
        else:
            raise ValueError(f"unknown classifier {self.classifier!r}")
        return make_pipeline(StandardScaler(), clf)

    def fit(self, items: Sequence[Prepared], y: Sequence[str] | None = None) -> Recognizer:
        if self.vocabulary is not None:
            vocabulary = set(self.vocabulary)
            items = [p for p in items if p.char in vocabulary]
        items = cap_per_char(items, self.max_per_char, self.random_state)
        if len({p.char for p in items}) < 2:
            raise ValueError("a recognizer needs instances of at least 2 characters")
        x = featurize(items, self.features)
        self.model_ = self._model().fit(x, np.array([p.char for p in items], dtype=str))
        self.classes_ = np.asarray(self.model_.classes_, dtype=str)
        return self

    def predict_proba(self, items: Sequence[Prepared]) -> np.ndarray:
        return self.model_.predict_proba(featurize(items, self.features))

    def predict(self, items: Sequence[Prepared]) -> np.ndarray:
        if not len(items):
            return np.array([], dtype=str)
        return decide(self.predict_proba(items), self.classes_, self.fold_case)


def decide(proba: np.ndarray, classes: np.ndarray, fold_case: bool = True) -> np.ndarray:
    """Argmax reading; with `fold_case`, first the case-folded class of largest summed
    probability, then its most probable case."""
    if not fold_case:
        return classes[proba.argmax(axis=1)]
    low = np.char.lower(classes)
    groups, g = np.unique(low, return_inverse=True)
    member = (g[:, None] == np.arange(len(groups))[None, :]).astype(float)  # (k, m)
    best = (proba @ member).argmax(axis=1)  # (n,)
    masked = np.where(member.T[best] > 0, proba, -1.0)
    return classes[masked.argmax(axis=1)]


def fit_recognizer(items: Sequence[Prepared], random_state: int | None = 0) -> Recognizer:
    """A recognizer fitted on human instances (labels = their characters)."""
    return Recognizer(random_state=random_state).fit(items)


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

    def per_char(self, casefold: bool = False) -> dict[str, float]:
        """Accuracy per true character."""
        ok = self.correct_casefold if casefold else self.correct
        return {str(c): float(ok[self.chars == c].mean()) for c in np.unique(self.chars)}


def read(recognizer: Recognizer, items: Sequence[Prepared]) -> Reading:
    """The recognizer's reading of `items` (empty sets give an empty Reading)."""
    chars = np.array([p.char for p in items], dtype=str)
    if not items:
        return Reading(chars, chars.copy())
    return Reading(chars, np.asarray(recognizer.predict(items), dtype=str))


def concat(readings: Sequence[Reading]) -> Reading:
    """Pool readings (e.g. over writer folds)."""
    if not readings:
        empty = np.array([], dtype=str)
        return Reading(empty, empty)
    return Reading(
        np.concatenate([r.chars for r in readings]), np.concatenate([r.read for r in readings])
    )


def worst_decile(per_char: Mapping[str, float]) -> float:
    """Mean of the lowest ceil(10%) of the per-character accuracies (nan if none)."""
    vals = np.sort([v for v in per_char.values() if np.isfinite(v)])
    if not len(vals):
        return float("nan")
    return float(vals[: int(np.ceil(0.1 * len(vals)))].mean())

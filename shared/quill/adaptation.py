"""Write in one writer's style: adapt the general character models to 3-10 of their letters.

From a writer's few letters (any characters), every character model becomes that writer's:

- the writer's style map W (2 x 2, in the normalized letter frame: slant, shear, width) is the
  least-squares map from the population's letters to theirs, W_ls = sum x m^T (sum m m^T)^-1
  over the points of each letter x and m, the mean of its N_NEAREST nearest training letters
  of the same character and stroke count (the population's way of writing what they wrote),
  moved from I as far as the writer's own letters, each left out in turn, support it:
  W = I + s (W_ls - I), s in SHARES (a map from three letters may be noise, and then s = 0);
- their size: mm per normalized unit over the model's, a geometric mean shrunk toward the
  model's with SIZE_PRIOR_LETTERS (empirical Bayes: n / (n + SIZE_PRIOR_LETTERS) of the way
  for n letters; size differs between writers far more than it varies within one writer);
- every model's training letters are mapped by W (and normalized again, as preprocessing
  would), and its leaves refitted on the same partitions, so letters the writer never wrote
  take the writer's global style from the letters they did;
- where the writer wrote the character, its leaves' mixture weights and P(S) move toward the
  writer's letters (MAP re-estimation of a mixture's weights, as for a speaker model from a
  background model): w_k = (PRIOR_LETTERS w_k + sum_i r_ik) / (PRIOR_LETTERS + n_c), r_ik the
  leaf responsibilities of letter i; the anchors synthesis starts from are re-weighted by how
  near their (mapped) centres lie to the writer's letters, shrunk the same way.

An adapted model is a `CharacterModel` whose `writer_` names the writer and `writer_map_`
holds W (synthesis applies W to kinematic draws, quill.synthesis); its snapshot is an ordinary
one. Only the one writer's letters ever enter it: two writers' models share nothing but the
general model both start from.
"""

from __future__ import annotations

import copy
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, replace

import numpy as np
from scipy.special import logsumexp

from quill.anchors import Anchors
from quill.blas import one_blas_thread
from quill.character_model import CharacterModel, letter_vectors
from quill.ensemble import EnsembleIOC
from quill.errors import QuillError
from quill.preprocessing import Prepared, stroke_points

__all__ = [
    "MIN_LETTERS",
    "PRIOR_LETTERS",
    "SIZE_PRIOR_LETTERS",
    "N_NEAREST",
    "SHARES",
    "AdaptError",
    "WriterStyle",
    "letter_map",
    "letter_points",
    "population_match",
    "fit_style",
    "adapt_model",
    "adapt_models",
]

MIN_LETTERS = 3  # a writer's letters in all (any characters) adaptation needs
PRIOR_LETTERS = 3.0  # letters' worth of evidence the population's leaf weights and P(S) keep
N_NEAREST = 5  # population letters whose mean a writer's letter is compared with
SHARES = (0.0, 0.25, 0.5, 1.0)  # how far the writer's map may move from I (chosen by them)
# Letters' worth of evidence the population's size keeps: the within-writer over the
# between-writer variance of log letter size (each letter against a model of other writers),
# measured on UNIPEN donors (111 donors with >= 10 letters, against models of the other half
# of the donors; 1.15 on UJI v1's 9 writers, which `quill bench style` evaluates on).
SIZE_PRIOR_LETTERS = 0.21


class AdaptError(QuillError, ValueError):
    """A writer's letters cannot adapt the models (too few, none of a modelled character)."""

    code = "cannot_adapt"


@dataclass(frozen=True)
class WriterStyle:
    """One writer's global style: map W (2, 2) in the normalized frame, size (mm per unit,
    relative to each model's), and how many of their letters it rests on."""

    writer: str
    map: np.ndarray
    size: float
    n_letters: int


def letter_points(v: np.ndarray) -> np.ndarray:
    """(S x 200,) joint letter vector -> (100 S, 2) points."""
    return stroke_points(v.reshape(-1, 200)).reshape(-1, 2)


def population_match(model: CharacterModel, p: Prepared) -> np.ndarray | None:
    """(100 S, 2) the mean of the N_NEAREST training letters nearest to p, or None when the
    model has no letters of p's stroke count. A training letter is never its own match (a
    letter of the training set is compared with the others, as a new writer's letter is)."""
    est = model.models_.get(p.n_strokes)
    if est is None or not hasattr(est, "X_"):
        return None
    X = est.X_
    d = np.linalg.norm(X - p.strokes.reshape(-1), axis=1)
    d[d < 1e-9] = np.inf  # p itself
    near = np.argsort(d)[: min(N_NEAREST, max(int(np.isfinite(d).sum()), 1))]
    return letter_points(X[near].mean(axis=0))


def letter_map(m: np.ndarray, x: np.ndarray) -> np.ndarray:
    """Least-squares W (2, 2) with x ~ W m over paired points (n, 2) (both centred)."""
    m, x = m - m.mean(0), x - x.mean(0)
    return (x.T @ m) @ np.linalg.inv(m.T @ m + 1e-9 * np.eye(2))


def fit_style(
    models: Mapping[str, CharacterModel], letters: Sequence[Prepared], writer: str = ""
) -> WriterStyle:
    """The writer's global style from their letters (module docstring). How far W moves from
    I is chosen among SHARES by the writer's own letters, each left out in turn: letter i
    scored by its model mapped with the W of the others (a W from few letters can be noise,
    and then I wins); the size is shrunk toward the population's with SIZE_PRIOR_LETTERS.
    Letters of unmodelled characters or stroke counts are left out."""
    used, xms, mms, sizes = [], [], [], []
    for p in letters:
        model = models.get(p.char)
        m = None if model is None else population_match(model, p)
        if m is None:
            continue
        x = letter_points(p.strokes.reshape(-1))
        m, x = m - m.mean(0), x - x.mean(0)
        used.append(p)
        xms.append(x.T @ m)
        mms.append(m.T @ m)
        sizes.append(np.log(p.norm.scale / model.scale_mm_))
    n = len(used)
    if n == 0:
        return WriterStyle(writer, np.eye(2), 1.0, 0)
    xm, mm = np.sum(xms, axis=0), np.sum(mms, axis=0)
    W = xm @ np.linalg.inv(mm + 1e-9 * np.eye(2))
    size = float(np.exp(n / (n + SIZE_PRIOR_LETTERS) * np.mean(sizes)))
    if n < 2:
        share = n / (n + PRIOR_LETTERS)
        return WriterStyle(writer, np.eye(2) + share * (W - np.eye(2)), size, n)
    gain = np.zeros(len(SHARES))
    for i, p in enumerate(used):
        W_i = (xm - xms[i]) @ np.linalg.inv(mm - mms[i] + 1e-9 * np.eye(2))
        est = models[p.char].models_[p.n_strokes]
        for c, s in enumerate(SHARES):
            mapped = _refit(est, np.eye(2) + s * (W_i - np.eye(2)), p.n_strokes)
            gain[c] += mapped.score_samples(p.strokes.reshape(1, -1))[0]
    best = SHARES[int(np.argmax(gain))]
    return WriterStyle(writer, np.eye(2) + best * (W - np.eye(2)), size, n)


def _refit(est: EnsembleIOC, W: np.ndarray, S: int) -> EnsembleIOC:
    """The ensemble refitted on its letters mapped by W (the same partitions)."""
    params, arrays = est.get_state()
    X = est.X_ if np.allclose(W, np.eye(2)) else _map_rows(est.X_, W, S)
    return EnsembleIOC.from_state(params, {"X": X, "partition": arrays["partition"]})


def _map_rows(X: np.ndarray, W: np.ndarray, S: int) -> np.ndarray:
    """Every joint letter vector (n, 200 S) mapped by W about the letter's origin (the
    centre of its points) and scaled so its largest positive excursion stays what it was (the
    normalization of quill.preprocessing); W = I leaves every letter exactly as it is."""
    n = len(X)
    pts = np.swapaxes(X.reshape(n, S, 2, -1), -1, -2).reshape(n, -1, 2)  # (n, 100 S, 2)
    mapped = pts @ W.T
    k = pts.max(axis=(1, 2)) / np.maximum(mapped.max(axis=(1, 2)), 1e-12)
    mapped *= k[:, None, None]
    return np.swapaxes(mapped.reshape(n, S, -1, 2), -1, -2).reshape(n, -1)


def adapt_model(
    model: CharacterModel, style: WriterStyle, letters: Sequence[Prepared] = ()
) -> CharacterModel:
    """`model` in the writer's style (module docstring); `letters`: the writer's letters of
    this character (may be none). The general model is left unchanged."""
    out = copy.copy(model)
    out.models_, out.anchors_ = dict(model.models_), dict(model.anchors_)
    W = style.map
    own = [p for p in letters if p.char == model.char_ and p.n_strokes in model.models_]
    for S, est in model.models_.items():
        if not isinstance(est, EnsembleIOC):
            raise AdaptError(
                "adaptation needs ensemble models (`quill train --estimator ensemble`)"
            )
        new = _refit(est, W, S)
        mine = [p for p in own if p.n_strokes == S]
        if mine:
            logr = new.component_logpdf(letter_vectors(mine)) + np.log(new.leaf_weights_)
            r = np.exp(logr - logsumexp(logr, axis=1, keepdims=True)).sum(axis=0)
            new.reweight((PRIOR_LETTERS * new.leaf_weights_ + r) / (PRIOR_LETTERS + len(mine)))
        out.models_[S] = new
        if S in model.anchors_:
            out.anchors_[S] = _adapt_anchors(model.anchors_[S], W, S, style.size, mine)
    counts = np.array([sum(p.n_strokes == S for p in own) for S in model.stroke_counts_])
    out.stroke_count_probs_ = (PRIOR_LETTERS * model.stroke_count_probs_ + counts) / (
        PRIOR_LETTERS + counts.sum()
    )
    out.scale_mm_ = model.scale_mm_ * style.size
    out.writer_, out.writer_map_ = style.writer, np.array(W)
    out._set_duration_stats()
    return out


def _adapt_anchors(
    anchors: Anchors, W: np.ndarray, S: int, size: float, mine: Sequence[Prepared]
) -> Anchors:
    """Anchors sized for the writer and weighted toward those nearest the writer's letters."""
    weight = np.ones(len(anchors.member)) if anchors.weight is None else anchors.weight.copy()
    if mine:
        C = _map_rows(anchors.centre, W, S)
        d2 = np.array([((C - p.strokes.reshape(-1)) ** 2).sum(axis=1) for p in mine])
        h2 = np.median(d2.min(axis=1)) + 1e-12  # bandwidth: how near the nearest anchors lie
        k = np.exp(-0.5 * (d2 - d2.min(axis=1, keepdims=True)) / h2)
        k /= k.sum(axis=1, keepdims=True)
        share = len(mine) / (len(mine) + PRIOR_LETTERS)
        prior = weight / max(weight.sum(), 1e-12)
        weight = (1 - share) * prior + share * k.mean(axis=0) * (prior > 0)
    return replace(anchors, scale=anchors.scale * size, weight=weight)


def adapt_models(
    models: Mapping[str, CharacterModel], letters: Sequence[Prepared], writer: str
) -> tuple[dict[str, CharacterModel], WriterStyle]:
    """Every model adapted to one writer's letters (at least MIN_LETTERS of modelled
    characters, all of this writer: letters of other writers are refused)."""
    others = {p.writer for p in letters} - {writer}
    if others:
        raise AdaptError(
            f"letters of other writers ({', '.join(sorted(others))}) cannot adapt {writer!r}'s "
            "models: adapt one writer at a time"
        )
    usable = [p for p in letters if p.char in models]
    if len(usable) < MIN_LETTERS:
        raise AdaptError(
            f"writer {writer!r} has {len(usable)} letters of the modelled characters; "
            f"adaptation needs at least {MIN_LETTERS} (any characters)"
        )
    with one_blas_thread():  # many small SVDs (the refitted leaves): threads slow them down
        style = fit_style(models, usable, writer)
        return {c: adapt_model(m, style, usable) for c, m in models.items()}, style

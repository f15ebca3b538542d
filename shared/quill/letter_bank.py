"""Letter bank: letters of several character models drawn in one batch (a word's letters).

quill.synthesis.draw draws the letters of one model; a word asks for one letter each of
several models, and per-model calls cost more than the arithmetic. A bank stacks, once per
model and stroke count, the arrays synthesis draws from (quill.synthesis, Algorithm 2): for
every anchor, each stroke's feature mean and factor (padded to one component count), its
position-space residual map (residual @ residual_map, one (200, r) matrix), offset and point
covariances (+ the joint model's reg_covar), and the anchors' durations; the stroke-count and
anchor choice as cumulative weights. A word's natural letters are then drawn together, the same
draw as synthesis.draw with style_noise 0 (f = f_a + sqrt(noise) G_a eps through
quill.synthesis.sample_features on the stacked strokes, one closed-form evaluation of all their
lognormals, the residual offset_a + sqrt(noise) R_a eps, T ~ N(mu_T, (0.1 sd_T)^2) >= 50 ms,
an adapted model's writer map W applied).

Banks are cached per model (weakly: a replaced model's bank goes with it) and rebuilt when the
anchors' guard weights or the writer map are replaced. Random numbers: every letter takes its
block of draws from the caller's generator whether or not it is drawn here, so a letter left
out (deformed: the caller draws it alone) leaves the others unchanged.
"""

from __future__ import annotations

import weakref
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from quill import lognormal as lgn
from quill.character_model import CharacterModel
from quill.kinematic_model import StrokeKinematics
from quill.synthesis import N_GRID, PHASE_END, TRIG_DTYPE, sample_features

__all__ = ["StrokeCountBank", "LetterBank", "bank_of", "draw_letters"]

_GRID = np.linspace(0.0, PHASE_END, N_GRID)


@dataclass(frozen=True)
class StrokeCountBank:
    """One model's anchors of S strokes, stacked (A anchors, K components, r = rank of eps)."""

    S: int
    cdf: np.ndarray  # cumulative weights of the drawable anchors `units`
    units: np.ndarray
    mean: np.ndarray  # (A, S, 2 + 6K)
    factor: np.ndarray  # (A, S, 2 + 6K, r)
    n_components: np.ndarray  # (A, S)
    residual: np.ndarray | None  # (A, S, 200, r): residual @ residual_map
    offset: np.ndarray | None  # (A, S, 100, 2)
    covs: np.ndarray  # (A, S, 100, 2, 2)
    duration_mean: np.ndarray  # (A, S)
    duration_sd: np.ndarray  # (A, S)

    @property
    def rank(self) -> int:
        return self.factor.shape[-1]


@dataclass(frozen=True)
class LetterBank:
    """A model's stroke-count banks and its stroke-count choice; None where a stroke count
    has no kinematic anchors (those letters are drawn by quill.synthesis.draw)."""

    counts: np.ndarray
    count_cdf: np.ndarray
    banks: dict[int, StrokeCountBank | None]
    writer_map: np.ndarray | None
    key: tuple

    @property
    def max_strokes(self) -> int:
        return int(self.counts.max())

    @property
    def rank(self) -> int:
        return max((b.rank for b in self.banks.values() if b is not None), default=0)


def _key(model: CharacterModel) -> tuple:
    """What a bank depends on that may be replaced after fitting (guard weights, writer map)."""
    return (
        id(model.writer_map_),
        tuple((S, id(a), id(a.weight)) for S, a in sorted(model.anchors_.items())),
    )


def _stroke_count_bank(model: CharacterModel, S: int) -> StrokeCountBank | None:
    usable = model.usable_anchors(S)
    if not len(usable):
        return None
    anchors = model.anchors_[S]
    kins: list[StrokeKinematics] = [model.kinematics_[(S, j)] for j in range(S)]
    A = len(anchors.factor)
    P = max(k.mean.shape[1] for k in kins)
    r = kins[0].factor.shape[2]
    mean = np.zeros((A, S, P))
    factor = np.zeros((A, S, P, r))
    for j, k in enumerate(kins):
        mean[:, j, : k.mean.shape[1]] = k.mean
        factor[:, j, : k.mean.shape[1]] = k.factor
    has_residual = all(k.offset is not None for k in kins)
    residual = offset = None
    if has_residual:
        residual = np.stack(
            [
                np.matmul(k.residual.reshape(A, 2 * N_GRID, -1), k.residual_map)  # (A, 200, r)
                for k in kins
            ],
            axis=1,
        )
        offset = np.stack([k.offset for k in kins], axis=1)
    lam = model.models_[S].reg_covar
    covs = np.stack([anchors.point_covariances(j) for j in range(S)], axis=1) + lam * np.eye(2)
    w = None if anchors.weight is None else anchors.weight[usable]
    cdf = np.cumsum(w) if w is not None and w.sum() > 0 else np.arange(1.0, len(usable) + 1)
    return StrokeCountBank(
        S,
        cdf,
        usable,
        mean,
        factor,
        np.stack([k.n_components for k in kins], axis=1),
        residual,
        offset,
        covs,
        np.asarray(anchors.duration_mean, float).reshape(A, S),
        np.asarray(anchors.duration_sd, float).reshape(A, S),
    )


_BANKS: weakref.WeakKeyDictionary[CharacterModel, LetterBank] = weakref.WeakKeyDictionary()


def bank_of(model: CharacterModel) -> LetterBank:
    """The model's bank, built on first use and kept while the model lives (module docstring)."""
    key = _key(model)
    bank = _BANKS.get(model)
    if bank is None or bank.key != key:
        counts = np.asarray(model.stroke_counts_, int)
        banks = {
            int(S): _stroke_count_bank(model, int(S)) if model.kinematics_ else None for S in counts
        }
        W = None if model.writer_map_ is None else np.asarray(model.writer_map_, float)
        probs = np.asarray(model.stroke_count_probs_, float)
        bank = LetterBank(counts, np.cumsum(probs), banks, W, key)
        _BANKS[model] = bank
    return bank


def draw_letters(
    models: Sequence[CharacterModel],
    rng: np.random.Generator,
    wanted: Sequence[bool],
    noise: float,
) -> list[tuple[np.ndarray, np.ndarray, np.ndarray] | None]:
    """One natural letter of each model (normalized units, no style map but the writer's):
    (points (S, 100, 2), covariances (S, 100, 2, 2), durations (S,)) each, None where not
    `wanted` or not drawable here (no kinematic anchors for its drawn stroke count)."""
    banks = [bank_of(m) for m in models]
    n = len(models)
    r = max(b.rank for b in banks) or 1
    S_max = max(b.max_strokes for b in banks)
    u_count, u_unit = rng.random(n), rng.random(n)  # every letter's block (module docstring)
    eps_all = rng.standard_normal((n, r))
    z_all = rng.standard_normal((n, S_max))
    picks = []  # (letter, bank, anchor)
    for i, (lb, want) in enumerate(zip(banks, wanted, strict=True)):
        if not want:
            continue
        if len(lb.counts) == 1:
            S = int(lb.counts[0])
        else:
            c = np.searchsorted(lb.count_cdf, u_count[i] * lb.count_cdf[-1], side="right")
            S = int(lb.counts[min(int(c), len(lb.counts) - 1)])
        b = lb.banks.get(S)
        if b is None:
            continue
        k = np.searchsorted(b.cdf, u_unit[i] * b.cdf[-1], side="right")
        picks.append((i, b, int(b.units[min(int(k), len(b.units) - 1)])))
    out: list[tuple[np.ndarray, np.ndarray, np.ndarray] | None] = [None] * n
    if not picks:
        return out
    sizes = [b.S for _, b, _ in picks]
    N = sum(sizes)
    P = max(b.mean.shape[2] for _, b, _ in picks)
    mean = np.zeros((N, P))
    factor = np.zeros((N, P, r))
    n_comp = np.empty(N, int)
    eps = np.empty((N, r))
    resid = np.zeros((N, 2 * N_GRID, r))
    offset = np.zeros((N, N_GRID, 2))
    covs = np.empty((N, N_GRID, 2, 2))
    T = np.empty(N)
    at = 0
    for (i, b, a), S in zip(picks, sizes, strict=True):
        sl = slice(at, at + S)
        p, q = b.mean.shape[2], b.rank
        mean[sl, :p] = b.mean[a]
        factor[sl, :p, :q] = b.factor[a]
        n_comp[sl] = b.n_components[a]
        eps[sl] = eps_all[i]
        if b.residual is not None:
            resid[sl, :, :q] = b.residual[a]
            offset[sl] = b.offset[a]
        covs[sl] = b.covs[a]
        T[sl] = b.duration_mean[a] + 0.1 * b.duration_sd[a] * z_all[i, :S]
        at += S
    np.maximum(T, 0.05, out=T)
    kin = StrokeKinematics(mean, factor, n_comp, np.ones(N, bool), np.zeros(N))
    params, start = sample_features(kin, np.arange(N), rng, noise, None, eps)
    pts = lgn.positions(params, start, _GRID, TRIG_DTYPE)
    pts += np.sqrt(noise) * np.matmul(resid, eps[:, :, None]).reshape(N, N_GRID, 2) + offset
    at = 0
    for (i, _b, _), S in zip(picks, sizes, strict=True):
        sl = slice(at, at + S)
        W = banks[i].writer_map
        p, C = pts[sl], covs[sl]
        if W is not None:  # an adapted model's letters: its writer's style map
            p = p @ W.T
            C = W @ C @ W.T
        out[i] = (p, C, T[sl])
        at += S
    return out

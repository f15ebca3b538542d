"""Synthesis: stroke count, anchor, features, closed-form trajectory, placed in mm (Algorithm 2).

A letter of S strokes starts from one anchor of the joint model (quill.anchors: a small,
single-style neighbourhood inside a leaf of the ensemble) and one standard normal draw eps that
all its strokes share, so stroke j's placement, size and shape keep the style of stroke 1.
With a kinematic model (sigma-lognormal per anchor stroke) each stroke is drawn in feature
space, f = f_a + sqrt(noise) G_a eps, deformed by name (quill.deformities) and evaluated in
closed form on the phase grid; without one it is drawn in position space from a leaf of the
joint model. Real time: t = z T / 0.99, so a natural stroke lasts its drawn duration T.
Batched over letters with the same stroke count.

Kinematic strokes also get, in position space, what the lognormal draw misses: the anchor's
offset and residual spread (quill.kinematic_model). The residual carries the timing spread
too (TIMING_NOISE = 0), which keeps speed profiles as smooth as human ones. noise (NOISE by
default) is the neatness knob, the share of the neighbourhood's covariance drawn, like the bias
of Graves-style synthesis: 0 redraws the anchor, 1 its whole neighbourhood's spread. Each
letter then gets a writer style, a linear map A = I + E, E ~ N(0, STYLE_NOISE^2) per entry, in
the normalized frame (slant, width, shear). NOISE and STYLE_NOISE were chosen with the
evaluation's judges and memorization measure (`quill eval`; the table is in the README).
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from functools import lru_cache

import numpy as np

from quill import lognormal as lgn
from quill.character_model import CharacterModel
from quill.deformities import (
    COMPONENT_KINDS,
    Deformity,
    apply_component,
    apply_letter,
    apply_placement,
    extra_time,
    linear_map,
    normalize,
    rearrangement,
)
from quill.estimator import GaussianLeaves, LeafDensity
from quill.kinematic_model import StrokeKinematics, timing_scale
from quill.messages.trajectory import Trajectory
from quill.placement import place
from quill.preprocessing import stroke_points

__all__ = [
    "N_GRID",
    "PHASE_END",
    "SIGMA_RANGE",
    "D_MIN",
    "LOG_SIGMA",
    "TIMING_NOISE",
    "STYLE_NOISE",
    "NOISE",
    "WRITER_STYLE_SHARE",
    "TRIG_DTYPE",
    "Draw",
    "StrokeBatch",
    "sample_features",
    "draw",
    "draw_from_anchors",
    "draw_anchor_centres",
    "usable_anchors",
    "synthesize",
]

N_GRID = 100
PHASE_END = 0.99
SIGMA_RANGE = (0.02, 1.5)
D_MIN = 1e-4
LOG_SIGMA = True  # read sigma's spread in log space (see sample_features); False: linear
TIMING_NOISE = 0.0  # default timing_noise: the t0, mu, sigma variance as a share of noise
STYLE_NOISE = 0.2  # default style_noise: SD of each entry of a letter's style map A - I
WRITER_STYLE_SHARE = 0.5  # an adapted model's letters vary around its writer's map this much
NOISE = 0.4  # default noise: the share of an anchor's neighbourhood covariance drawn (neatness)
TRIG_DTYPE = np.float32  # closed-form sines in single precision: error < 1e-6 D, ~10x faster


@dataclass(frozen=True)
class Draw:
    """One synthesized letter in normalized units, before placement."""

    strokes: list[np.ndarray]  # (N, 2) each
    durations: np.ndarray  # (S,) seconds of each stroke's grid span
    covs: list[np.ndarray | None]  # (N, 2, 2) per stroke (None: not asked, see draw)
    params: list[np.ndarray | None]  # (K, 6) phase-domain components per stroke, or None
    scale_mm: float | None = None  # mm per normalized unit (None: the model's median)


@dataclass
class StrokeBatch:
    """Stroke j of B letters while they are drawn: lognormal components (B, K, 6) and start
    (B, 2) (None in position space), the position-space residual (B, 100, 2), the points
    (B, 100, 2) once evaluated, the grid's end in phase units, durations (B,), covs (B, 100, 2,
    2) (None when not asked)."""

    params: np.ndarray | None
    start: np.ndarray | None
    residual: np.ndarray | None
    pts: np.ndarray | None
    grid_end: float
    durations: np.ndarray
    covs: np.ndarray | None


def sample_features(
    kin: StrokeKinematics,
    leaves: np.ndarray,
    rng: np.random.Generator,
    noise: float,
    timing_noise: float | None = None,
    eps: np.ndarray | None = None,
    sigma_floor: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """(params (B, K, 6), start (B, 2)) with f = f_k + sqrt(noise) G_k eps; D > 0, sigma bounded.

    k indexes the kinematic units of the stroke (anchors, quill.anchors). The timing
    parameters (t0, mu, sigma) of every component move by sqrt(noise timing_noise) times their
    part of G_k eps (the same eps), the rest (start, D, angles) by sqrt(noise): timing_noise = 1
    is the plain draw of Algorithm 2 (None: TIMING_NOISE, 0: the timing spread comes through
    the position-space residual, see _residual). Timing spread drawn through g makes speed
    profiles jerkier than human ones (the evaluation's judge spots it). eps (B, r): the
    standard normal draw, drawn here when None. With LOG_SIGMA the sigma deviation d is applied
    as sigma_k exp(d / sigma_k), equal to first order but never pushing a narrow component
    toward sigma -> 0 (whose speed peak is a spike); LOG_SIGMA = False adds d.
    sigma_floor: max(kin.sigma, SIGMA_RANGE[0]) made beforehand (a draw plan's), or None.
    """
    t_noise = TIMING_NOISE if timing_noise is None else timing_noise
    n_comp = kin.n_components[leaves]
    one = len(leaves) == 1
    k = int(n_comp[0] if one else n_comp.max())  # beyond every unit's count: padding, dropped
    P = 2 + 6 * k
    if eps is None:
        eps = rng.standard_normal((len(leaves), kin.factor.shape[2]))
    u = int(leaves[0]) if one else leaves  # one unit: views of its rows, no gathers
    if one:  # the same products as the stacked matmul (one gemv)
        f = (kin.factor[u, :P] @ eps[0])[None]
    else:
        f = np.matmul(kin.factor[u, :P], eps[..., None])[..., 0]
    f *= _row_scale(P, noise, t_noise)
    f += kin.mean[u, :P]
    params = f[:, 2:].reshape(len(leaves), k, 6)
    D = params[..., 0]
    np.maximum(D, D_MIN, out=D)
    if not one and n_comp.min() < k:
        D *= np.arange(k) < n_comp[:, None]  # padded rows of shorter units stay at D = 0
    sigma = params[..., 3]
    if LOG_SIGMA:  # s exp(sigma / s - 1), s the unit's own sigma
        if sigma_floor is None:
            s = np.maximum(kin.sigma[u, :k], SIGMA_RANGE[0])
        else:
            s = sigma_floor[u, :k]
        sigma /= s
        sigma -= 1.0
        np.exp(sigma, out=sigma)
        sigma *= s
    np.minimum(np.maximum(sigma, SIGMA_RANGE[0], out=sigma), SIGMA_RANGE[1], out=sigma)
    return params, f[:, :2]


@lru_cache(maxsize=64)
def _row_scale(P: int, noise: float, t_noise: float) -> np.ndarray:
    """sqrt(noise) for f = [x0, y0, p_1..], times sqrt(t_noise) on every (t0, mu, sigma)."""
    return np.sqrt(noise) * timing_scale((P - 2) // 6, t_noise)


def _choose(cdf: np.ndarray, n: int, rng: np.random.Generator) -> np.ndarray:
    """n indices drawn with the probabilities whose cumulative sum is `cdf`."""
    if n == 1:  # the same uniform draw and search, as scalars
        i = int(np.searchsorted(cdf, rng.random() * cdf[-1], side="right"))
        return np.array([min(i, len(cdf) - 1)])
    return np.minimum(np.searchsorted(cdf, rng.random(n) * cdf[-1], side="right"), len(cdf) - 1)


@lru_cache(maxsize=16)
def _grid(end: float) -> np.ndarray:
    return np.linspace(0.0, end, N_GRID)


def draw(
    model: CharacterModel,
    n: int,
    random_state=None,
    deform: Iterable[Deformity] = (),
    noise: float | None = None,
    timing_noise: float | None = None,
    style_noise: float | None = None,
    covariance: bool = True,
) -> list[Draw]:
    """n letters in normalized units; deformities apply where the letter has kinematics.

    noise scales the feature-space spread (None: NOISE), timing_noise that of (t0, mu,
    sigma) (None: TIMING_NOISE), see sample_features; style_noise the letter's style map
    (None: STYLE_NOISE, 0: none), see _style. covariance=False leaves the points'
    covariances out (Draw.covs None; the letters are the same: they use no random draw)."""
    rng = np.random.default_rng(random_state)
    noise = NOISE if noise is None else noise
    style_noise = STYLE_NOISE if style_noise is None else style_noise
    specs = list(deform)
    if len(model.stroke_counts_) == 1:  # one stroke count: no draw of it, one group
        S = int(model.stroke_counts_[0])
        return _draw_group(
            model, S, n, rng, specs, noise, timing_noise, style_noise, covariance=covariance
        )
    counts = _stroke_counts(model, n, rng)
    out: list[Draw | None] = [None] * n
    for S in sorted(set(counts.tolist())):
        idx = np.flatnonzero(counts == S) if len(counts) > 1 else [0]
        group = _draw_group(
            model, S, len(idx), rng, specs, noise, timing_noise, style_noise, covariance=covariance
        )
        for i, d in zip(idx, group, strict=True):
            out[i] = d
    return out  # type: ignore[return-value]


def draw_from_anchors(
    model: CharacterModel, S: int, units: np.ndarray, random_state=None
) -> list[Draw]:
    """Natural letters of S strokes, the k-th from anchor units[k] (the legibility guard
    reads each anchor's letters this way); default noise and style."""
    rng = np.random.default_rng(random_state)
    units = np.asarray(units, dtype=int)
    return _draw_group(model, S, len(units), rng, [], NOISE, None, STYLE_NOISE, units)


def draw_anchor_centres(model: CharacterModel, S: int) -> np.ndarray:
    """(A, 200 S) the letter of every anchor of S strokes with no spread (noise 0) and no
    style, in the joint layout of quill.character_model.letter_vectors (x-block, y-block per
    stroke): the anchors' centres as their kinematic models reproduce them."""
    units = np.arange(len(model.anchors_[S].factor))
    draws = _draw_group(model, S, len(units), np.random.default_rng(0), [], 0.0, None, 0.0, units)
    return np.array([np.concatenate([p.T.reshape(-1) for p in d.strokes]) for d in draws])


def _draw_group(
    model,
    S: int,
    n: int,
    rng,
    specs,
    noise,
    timing_noise,
    style_noise,
    units=None,
    covariance: bool = True,
) -> list[Draw]:
    """n letters of S strokes: kinematic from anchors where the model has them, else drawn
    in position space; deformed, styled, one Draw each (covariances only with `covariance`)."""
    got = _draw_kinematic(model, S, n, rng, specs, noise, timing_noise, units, covariance)
    if got is not None:
        strokes, scales = got
    else:
        strokes, scales = _draw_positions(model, S, n, rng, covariance), None
    M = _letter_deform(strokes, specs)
    W = model.writer_map_ if got is not None else None  # position draws: already the writer's
    _style(strokes, rng, style_noise * (WRITER_STYLE_SHARE if W is not None else 1.0), M, W)
    strokes = _rearrange(strokes, specs)
    durations = np.array([b.durations for b in strokes]).T
    return [
        Draw(
            [b.pts[a] for b in strokes],
            durations[a],
            [None if b.covs is None else b.covs[a] for b in strokes],
            [None if b.params is None else b.params[a] for b in strokes],
            None if scales is None else float(scales[a]),
        )
        for a in range(n)
    ]


def _stroke_counts(model: CharacterModel, n: int, rng: np.random.Generator) -> np.ndarray:
    """(n,) stroke counts S ~ P(S) (no draw when the character has one count)."""
    if len(model.stroke_counts_) == 1:
        return np.repeat(model.stroke_counts_, n)
    return model.stroke_counts_[_choose(np.cumsum(model.stroke_count_probs_), n, rng)]


def _style(
    strokes: list[StrokeBatch],
    rng: np.random.Generator,
    sd: float,
    M: np.ndarray | None = None,
    W: np.ndarray | None = None,
) -> None:
    """Points p -> A p and covariances C -> A C A^T, A = W (I + E), E ~ N(0, sd^2) per letter,
    W the writer's style map of an adapted model (quill.adaptation; None: I).

    A letter slanted or resized by M (in parameter space, before this) gets M A M^-1, so it is
    the styled natural letter, slanted or resized (M A p, up to a shift)."""
    if not sd and W is None:
        return
    A = sd * rng.standard_normal((len(strokes[0].pts), 2, 2))
    A[:, 0, 0] += 1.0
    A[:, 1, 1] += 1.0
    if W is not None:
        A = W @ A
    if M is not None:
        A = M @ A @ np.linalg.inv(M)
    At = A.transpose(0, 2, 1)
    if any(b.covs is not None for b in strokes):
        AA = (A[:, :, None, :, None] * A[:, None, :, None, :]).reshape(len(A), 4, 4)  # A (x) A
        AAt = AA.transpose(0, 2, 1)
    for b in strokes:
        b.pts = np.matmul(b.pts, At)
        if b.covs is not None:
            C = np.reshape(b.covs, (len(A), -1, 4))  # vec(A C A^T) = (A (x) A) vec(C)
            b.covs = np.matmul(C, AAt).reshape(len(A), -1, 2, 2)


def _rearrange(strokes: list[StrokeBatch], specs: list[Deformity]) -> list[StrokeBatch]:
    """The finished strokes in the order and directions the `order` and `direction`
    deformities ask (quill.deformities.rearrangement); a reversed stroke loses its
    lognormal parameters, which describe the forward path."""
    got = rearrangement(specs, len(strokes))
    if got is None:
        return strokes
    out = []
    for j, flip in zip(*got, strict=True):
        b = strokes[j]
        if flip:
            covs = None if b.covs is None else b.covs[:, ::-1]
            b = StrokeBatch(None, None, None, b.pts[:, ::-1], b.grid_end, b.durations, covs)
        out.append(b)
    return out


def _residual(kin: StrokeKinematics, leaves: np.ndarray, eps: np.ndarray, noise: float):
    """(B, 100, 2) offset_k + sqrt(noise) R_k eps of the drawn units, or None (old snapshots)."""
    if kin.offset is None:
        return None
    L, N, _, q = kin.residual.shape
    res = kin.residual.reshape(L, 2 * N, q)
    if len(leaves) == 1:  # one letter: its unit's product, no grouping
        k = int(leaves[0])
        flat = (eps @ kin.residual_map[k].T) @ res[k].T
    else:
        flat = np.empty((len(leaves), 2 * N))
        for k in np.unique(leaves).tolist():  # per drawn unit: no (B, 200, q) gather
            sel = leaves == k
            flat[sel] = (eps[sel] @ kin.residual_map[k].T) @ res[k].T
    out = flat.reshape(len(leaves), N, 2)
    out *= math.sqrt(noise)  # the same correctly rounded root as np.sqrt
    out += kin.offset[int(leaves[0])] if len(leaves) == 1 else kin.offset[leaves]
    return out


def _path_progress(params: np.ndarray, t: np.ndarray) -> np.ndarray:
    """(B, N) share of the components' length drawn by t: sum_j D_j Lambda_j(t) / sum_j D_j."""
    D = params[..., 0]
    return np.einsum("bk,bkn->bn", D, lgn.progress(params, t)) / D.sum(-1, keepdims=True)


def _follow_progress(residual, natural, deformed, grid: np.ndarray) -> np.ndarray:
    """The residual at the same share of the path: r'(t) = r(P^-1(P'(t))), P = _path_progress."""
    return _interp_rows(
        _path_progress(deformed, grid), _path_progress(natural, _grid(PHASE_END)), residual
    )


def _interp_rows(x_new: np.ndarray, x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Row-wise linear interpolation: y_b(x_new_b) for non-decreasing x_b in [0, 1]; y (B, N, d)."""
    B, N = x.shape
    off = 2.0 * np.arange(B)[:, None]  # rows in disjoint ranges: one sorted search for all
    xs = (x + off).ravel()
    lo = np.repeat(np.arange(B) * N, x_new.shape[1])
    i = np.clip(np.searchsorted(xs, (x_new + off).ravel(), side="right") - 1, lo, lo + N - 2)
    gap = xs[i + 1] - xs[i]
    w = np.clip(((x_new + off).ravel() - xs[i]) / np.where(gap > 0, gap, 1.0), 0.0, 1.0)
    ys = y.reshape(B * N, -1)
    out = ys[i] * (1.0 - w)[:, None] + ys[i + 1] * w[:, None]
    return out.reshape(y.shape[0], x_new.shape[1], -1)


def _draw_positions(
    model: CharacterModel, S: int, n: int, rng: np.random.Generator, covariance: bool = True
) -> list[StrokeBatch]:
    """Position-space letters: a leaf of the joint model and a draw from its Gaussian."""
    est = model.models_[S]
    X, leaves = est.sample(n, rng)
    pts = stroke_points(X.reshape(n, S, -1))
    T = model.durations(S, leaves, rng)
    covs = _leaf_covs(est, S, leaves) if covariance else None
    return [
        StrokeBatch(
            None, None, None, pts[:, j], PHASE_END, T[:, j], None if covs is None else covs[:, j]
        )
        for j in range(S)
    ]


def usable_anchors(model: CharacterModel, S: int) -> np.ndarray:
    """Indices of the anchors of stroke count S that every stroke's kinematics can draw."""
    return model.usable_anchors(S)


def _anchor_units(anchors, usable: np.ndarray, n: int, rng) -> np.ndarray:
    """n anchors among the usable ones, in proportion to their guard weights (uniform when
    the guard set none, or ruled all of them out)."""
    return _units(usable, _weights_cdf(anchors, usable), n, rng)


def _weights_cdf(anchors, usable: np.ndarray) -> np.ndarray | None:
    """The cumulative guard weights of the usable anchors (None: draw them uniformly)."""
    w = None if anchors.weight is None else anchors.weight[usable]
    return None if w is None or not w.sum() > 0 else np.cumsum(w)


def _units(usable: np.ndarray, cdf: np.ndarray | None, n: int, rng) -> np.ndarray:
    if cdf is None:
        return usable[rng.integers(len(usable), size=n)]
    return usable[_choose(cdf, n, rng)]


@dataclass(eq=False)
class _Plan:
    """What every draw of S strokes from one model reads, made once per model (the first
    draw, the synthesizer's warm-up at load) instead of once per letter: the anchors, the
    strokes' kinematics and the joint estimator it was made from (a plan whose objects are
    no longer the model's is made again: the guard and adaptation replace them, never edit
    them in place), the usable anchors and their cumulative weights, 0.1 x the duration SD
    (and whether none is negative), per stroke the floored sigmas of sample_features, and per
    stroke the points' covariances + lam I (made when first asked)."""

    anchors: object
    kins: tuple
    est: object
    usable: np.ndarray
    cdf: np.ndarray | None
    duration_spread: np.ndarray | None
    sd_ok: bool = False  # no duration SD is negative (rng.normal would refuse it)
    covs: dict[int, np.ndarray] = field(default_factory=dict)
    sigma_floors: tuple = ()  # per stroke max(kin.sigma, SIGMA_RANGE[0]) (sample_features)

    def holds(self, model: CharacterModel, S: int) -> bool:
        return (
            self.anchors is model.anchors_.get(S)
            and self.est is model.models_.get(S)
            and all(k is model.kinematics_.get((S, j)) for j, k in enumerate(self.kins))
        )

    def point_covs(self, j: int) -> np.ndarray:
        """(A, 100, 2, 2) stroke j's point covariances of every anchor, + lam I."""
        covs = self.covs.get(j)
        if covs is None:
            lam = self.est.reg_covar  # type: ignore[attr-defined]
            covs = self.covs[j] = self.anchors.point_covariances(j) + lam * np.eye(2)  # type: ignore[attr-defined]
        return covs


_PLANS = "_synthesis_plans"  # the model's attribute holding its plans by stroke count


def _plan(model: CharacterModel, S: int) -> _Plan:
    """The model's draw plan for S strokes (made on first use, see _Plan)."""
    plans = model.__dict__.get(_PLANS)
    if plans is None:
        plans = model.__dict__.setdefault(_PLANS, {})
    plan = plans.get(S)
    if plan is not None and plan.holds(model, S):
        return plan
    anchors = model.anchors_.get(S)
    kins = tuple(model.kinematics_.get((S, j)) for j in range(S))
    usable = usable_anchors(model, S)
    spread = None if anchors is None else 0.1 * anchors.duration_sd
    plan = plans[S] = _Plan(
        anchors,
        kins,
        model.models_.get(S),
        usable,
        None if anchors is None or not len(usable) else _weights_cdf(anchors, usable),
        spread,
        spread is not None and not bool(np.less(spread, 0).any()),
        sigma_floors=tuple(
            None if k is None else np.maximum(k.sigma, SIGMA_RANGE[0]) for k in kins
        ),
    )
    return plan


def _draw_kinematic(
    model: CharacterModel,
    S: int,
    n: int,
    rng,
    specs,
    noise,
    timing_noise,
    units=None,
    covariance: bool = True,
) -> tuple[list[StrokeBatch], np.ndarray] | None:
    """Letters from anchors: one anchor and one eps per letter, shared by all its strokes, and
    the anchors' mm scales (n,); None when the stroke count has no kinematic anchors. `units`
    forces the anchors (the guard draws from each one in turn)."""
    plan = _plan(model, S)
    anchors, kins = plan.anchors, plan.kins
    if units is None:
        if not len(plan.usable):
            return None
        units = _units(plan.usable, plan.cdf, n, rng)
    eps = rng.standard_normal((n, kins[0].factor.shape[2]))
    mean, sd = anchors.duration_mean[units], plan.duration_spread[units]
    if plan.sd_ok:  # rng.normal(mean, sd) draw for draw (mean + sd z), without its checks
        T = np.maximum(0.05, mean + sd * rng.standard_normal(mean.shape))
    else:
        T = np.maximum(0.05, rng.normal(mean, sd))  # raises on a negative SD
    out = []
    for j, kin in enumerate(kins):
        params, start = sample_features(
            kin, units, rng, noise, timing_noise, eps, plan.sigma_floors[j]
        )
        natural = params
        for d in specs:
            if d.kind in COMPONENT_KINDS:
                params = apply_component(params, d)  # a copy: `natural` stays
        grid_end = PHASE_END + extra_time(specs, kin.k_max) if specs else PHASE_END
        residual = _residual(kin, units, eps, noise)
        if residual is not None and grid_end != PHASE_END:  # retimed: follow the path
            residual = _follow_progress(residual, natural, params, _grid(grid_end))
        covs = plan.point_covs(j)[units] if covariance else None
        out.append(
            StrokeBatch(
                params, start, residual, None, grid_end, T[:, j] * grid_end / PHASE_END, covs
            )
        )
    return out, anchors.scale[units]


def _leaf_covs(est: LeafDensity, S: int, leaves: np.ndarray) -> np.ndarray:
    """(B, S, 100, 2, 2) marginal x-y covariance of the drawn leaves (+ lam I); models
    without leaves give lam I."""
    out = np.broadcast_to(est.reg_covar * np.eye(2), (len(leaves), S, N_GRID, 2, 2)).copy()
    if not isinstance(est, GaussianLeaves):
        return out
    for k in np.unique(leaves).tolist():
        F = est.leaves_[k].factor.reshape(S, 2, N_GRID, -1)  # per stroke: x-block, y-block
        out[leaves == k] += np.einsum("sanr,sbnr->snab", F, F)
    return out


def _letter_deform(strokes: list[StrokeBatch], specs: list[Deformity]) -> np.ndarray | None:
    """Letter-level kinds (slant, placement, size), then evaluate the closed form.

    Returns M, the product of the slant and size maps applied (None: none applied); residuals
    are displacements, so they are mapped by each of them too."""
    kinematic = all(b.params is not None for b in strokes)
    M = None
    if kinematic:
        params = [b.params for b in strokes]
        starts = [b.start for b in strokes]
        for d in specs:
            if d.kind in ("slant", "size"):
                apply_letter(params, starts, d)
                L = linear_map(d)
                M = L if M is None else L @ M
                for b in strokes:
                    if b.residual is not None:
                        b.residual = b.residual @ L.T
    for b in strokes:
        if b.params is not None:
            b.pts = lgn.positions(b.params, b.start, _grid(b.grid_end), TRIG_DTYPE)
            if b.residual is not None:  # on the grid's 100 points, however long it runs
                b.pts += b.residual

    if kinematic:
        for d in specs:
            if d.kind == "placement":
                apply_placement([b.pts for b in strokes], d)
    return M


def synthesize(
    model: CharacterModel,
    count: int = 1,
    seed: int | None = None,
    deform: Mapping[str, float] | Iterable[Deformity | str] | None = None,
    height_mm: float | None = None,
    speed: float = 1.0,
    noise: float | None = None,
    timing_noise: float | None = None,
    style_noise: float | None = None,
    covariance: bool = True,
) -> list[Trajectory]:
    """`count` letters in mm, seeded and reproducible, with optional named deformities.

    noise / timing_noise: feature-space spread, see sample_features (None: NOISE and
    TIMING_NOISE = 0); style_noise: the letter's style map, see _style (None: STYLE_NOISE);
    covariance: give each point its 2x2 covariance (`StrokeMsg.cov`)."""
    specs = normalize(deform)
    if specs and not model.kinematics_:
        raise ValueError(
            "deformities need the kinematic (sigma-lognormal) model: retrain with kinematics "
            "(`quill train` does so unless --no-kinematics)"
        )
    if speed <= 0:
        raise ValueError("speed must be > 0")
    return [
        place(
            model.char_,
            d.strokes,
            d.durations,
            d.scale_mm or model.scale_mm_,
            height_mm,
            speed,
            d.covs if covariance else None,
        )
        for d in draw(model, count, seed, specs, noise, timing_noise, style_noise, covariance)
    ]

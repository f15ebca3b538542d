"""One character's model: P(S) over stroke counts, and per S one density over whole letters.

The paper models strokes independently given S, one forest per (S, stroke index j); drawn
independently, the strokes of one letter then come from different writers' styles (the second
stroke of a 'k' away from its stem). Here a letter of S strokes is one joint vector (S x 200,
stroke after stroke) and one ensemble partitions whole letters, so a leaf's members (and the
anchors drawn in it, quill.anchors) carry all strokes of one letter together.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from quill.anchors import Anchors, find_anchors
from quill.blas import one_blas_thread
from quill.estimator import LeafDensity, MemberDensity
from quill.gaussian import LeafMixture, LowRankGaussian
from quill.kinematic_model import StrokeKinematics, derive, fit_kinematics
from quill.preprocessing import Prepared, group_by_stroke_count, stroke_points

LAYOUT = "letters/2"  # the full state: training letters, partitions, every anchor (train store)
SERVED_LAYOUT = "letters/3"  # what a snapshot holds: what synthesis draws from, no letters
MAX_ANCHORS = 160  # anchors per stroke count (a seeded subset of larger groups)
ANCHOR_SIZE = 3  # members averaged into an anchor's centre (no one person's letter)
N_NEIGHBOURS = 6  # members whose spread an anchor carries
RADIUS = 1.5  # neighbours no further than this many times the nearest one
OUTLIER_SHARE = 0.1  # least likely members, which anchor nothing


__all__ = [
    "ESTIMATORS",
    "LAYOUT",
    "SERVED_LAYOUT",
    "AnchorDrawn",
    "estimator_class",
    "CharacterModel",
    "StrokeDraw",
    "letter_vectors",
    "make_estimator",
]

ESTIMATORS = ("ensemble", "single", "gmm", "maxent")
"""The estimators a snapshot can name (state["estimator"])."""


def estimator_class(kind: str) -> type[LeafDensity]:
    """The class of an ESTIMATORS name (imported on first use: scikit-learn takes seconds, and
    a model loaded from a snapshot draws without it)."""
    if kind == "ensemble":
        from quill.ensemble import EnsembleIOC

        return EnsembleIOC
    if kind == "single":
        from quill.baselines import SingleGaussian

        return SingleGaussian
    if kind == "gmm":
        from quill.baselines import BICGaussianMixture

        return BICGaussianMixture
    if kind == "maxent":
        from quill.maxent import MaxEntIOC

        return MaxEntIOC
    raise ValueError(f"unknown estimator {kind!r}; use one of {', '.join(ESTIMATORS)}")


def make_estimator(kind: str, params: Mapping[str, Any] | None = None) -> LeafDensity:
    """An unfitted estimator of `kind` with the parameters it accepts from `params` (the
    others are ignored, so one flat training dict serves every kind)."""
    cls = estimator_class(kind)
    accepted = cls().get_params()
    return cls(**{k: v for k, v in (params or {}).items() if k in accepted})


def estimator_kind(estimator: LeafDensity) -> str:
    """The ESTIMATORS name of an estimator's class (what a snapshot records)."""
    for kind in ESTIMATORS:
        if type(estimator) is estimator_class(kind):
            return kind
    raise ValueError(
        f"a snapshot can hold only the estimators {', '.join(ESTIMATORS)}; "
        f"got {type(estimator).__name__}"
    )


@dataclass(frozen=True)
class StrokeDraw:
    """Synthesized strokes of one character in normalized units, with durations in s."""

    strokes: list[np.ndarray]  # each (100, 2)
    durations: np.ndarray  # (S,)
    leaf: int  # the leaf of the joint model the letter was drawn from


def letter_vectors(items: Sequence[Prepared]) -> np.ndarray:
    """(n, 200 S) joint vectors of letters with S strokes: stroke after stroke, each 200-vector
    x-block then y-block."""
    return np.array([p.strokes.reshape(-1) for p in items])


_OWN_PARAMS = (
    "min_group",
    "random_state",
    "kinematics",
    "max_anchors",
    "anchor_size",
    "n_neighbours",
    "radius",
)


class CharacterModel:
    """P(S), and per stroke count S one density over whole letters (all S strokes jointly).

    estimator: the density of each stroke count, an unfitted `quill.estimator.LeafDensity`
    (cloned per stroke count, with this model's random_state) or the name of one in
    ESTIMATORS with its default hyper-parameters. See quill.anchors for max_anchors,
    anchor_size, n_neighbours and radius (used with kinematics, which needs a
    `MemberDensity`). `from_params` builds one from a flat training dict (`quill train`)."""

    def __init__(
        self,
        estimator: LeafDensity | str = "ensemble",
        min_group: int = 3,
        random_state: int | None = 0,
        kinematics: bool = False,
        max_anchors: int = MAX_ANCHORS,
        anchor_size: int = ANCHOR_SIZE,
        n_neighbours: int = N_NEIGHBOURS,
        radius: float = RADIUS,
    ) -> None:
        self.estimator = estimator
        self.min_group = min_group
        self.random_state = random_state
        self.kinematics = kinematics
        self.max_anchors = max_anchors
        self.anchor_size = anchor_size
        self.n_neighbours = n_neighbours
        self.radius = radius

    @classmethod
    def from_params(cls, params: Mapping[str, Any]) -> CharacterModel:
        """A model from one flat dict (DEFAULT_PARAMS of quill.training, snapshot headers):
        `estimator` names the kind, this model's own parameters are taken by name and the
        rest go to the estimator, which ignores those it does not accept."""
        rest = {k: v for k, v in params.items() if k not in (*_OWN_PARAMS, "estimator")}
        own = {k: params[k] for k in _OWN_PARAMS if k in params}
        return cls(make_estimator(params.get("estimator", "ensemble"), rest), **own)

    def _prototype(self) -> LeafDensity:
        """An unfitted copy of the estimator (a name: that estimator with its defaults)."""
        from sklearn.base import clone

        if isinstance(self.estimator, str):
            return make_estimator(self.estimator, getattr(self, "estimator_params_", None))
        if not isinstance(self.estimator, LeafDensity):
            raise TypeError(
                f"estimator must be a name ({', '.join(ESTIMATORS)}) or a LeafDensity "
                f"(fit, score_samples, sample, get_state); got {type(self.estimator).__name__}"
            )
        return clone(self.estimator)

    def fit(self, items: Sequence[Prepared]) -> CharacterModel:
        """Group by stroke count, drop groups smaller than min_group, fit one joint model each."""
        with one_blas_thread():
            return self._fit(items)

    def _fit(self, items: Sequence[Prepared]) -> CharacterModel:
        chars = {p.char for p in items}
        if len(chars) != 1:
            raise ValueError(f"CharacterModel.fit needs instances of one character, got {chars}")
        groups = {S: g for S, g in group_by_stroke_count(items).items() if len(g) >= self.min_group}
        if not groups:
            raise ValueError(
                f"{chars.pop()!r}: no stroke count has >= {self.min_group} instances "
                f"({len(items)} instances in all)"
            )
        self.char_ = chars.pop()
        self.stroke_counts_ = np.array(sorted(groups))
        counts = np.array([len(groups[S]) for S in self.stroke_counts_], dtype=float)
        self.stroke_count_probs_ = counts / counts.sum()
        self.models_: dict[int, LeafDensity] = {}
        self.durations_: dict[int, np.ndarray] = {}
        self.scales_: dict[int, np.ndarray] = {}
        from sklearn.base import clone

        proto = self._prototype()
        for S, g in groups.items():
            est = clone(proto).set_params(random_state=self.random_state)
            self.models_[S] = est.fit(letter_vectors(g))
            self.durations_[S] = np.array([p.durations for p in g])
            self.scales_[S] = np.array([p.norm.scale for p in g])
        self.scale_mm_ = float(np.median([p.norm.scale for g in groups.values() for p in g]))
        self.writer_, self.writer_map_ = None, None  # set by quill.adaptation
        self.n_train_ = int(counts.sum())
        self._set_duration_stats()
        self.anchors_: dict[int, Anchors] = {}
        self.kinematics_: dict[tuple[int, int], StrokeKinematics] = {}
        if self.kinematics:
            self.fit_kinematics()
        return self

    def fit_kinematics(self) -> CharacterModel:
        """Anchors of every stroke count, and the sigma-lognormal parameters and spread of
        every anchor's strokes (quill.anchors, quill.kinematic_model)."""
        for S, model in self.models_.items():
            if not isinstance(model, MemberDensity):
                continue  # the GMM baseline keeps no members: position-space only
            anchors = find_anchors(
                model.X_,
                self.durations_[S],
                self.scales_[S],
                model.leaf_members_,
                model.leaf_of_,
                log_density=model.score_samples(model.X_),
                outlier_share=OUTLIER_SHARE,
                max_anchors=self.max_anchors,
                anchor_size=self.anchor_size,
                n_neighbours=self.n_neighbours,
                radius=self.radius,
                random_state=self.random_state,
            )
            self.anchors_[S] = anchors
            for j in range(S):
                self.kinematics_[S, j] = fit_kinematics(*anchors.stroke(j))
        return self

    def score_samples(self, items: Sequence[Prepared]) -> np.ndarray:
        """log P(S) + log p_S(letter); -inf where S was never seen."""
        out = np.full(len(items), -np.inf)
        for S, logp in zip(
            self.stroke_counts_.tolist(), np.log(self.stroke_count_probs_), strict=True
        ):
            idx = [i for i, p in enumerate(items) if p.n_strokes == S]
            if idx:
                X = letter_vectors([items[i] for i in idx])
                density = self.models_[S]
                held = density.anchors if isinstance(density, AnchorDrawn) else None
                if held is not None and held.centre is None:  # a snapshot keeps no centre
                    density.anchors = replace(held, centre=self._centres(S))
                out[idx] = logp + density.score_samples(X)
        return out

    def _centres(self, S: int) -> np.ndarray:
        """(A, 200 S) every anchor's letter drawn with no spread and no style: its centre as
        the kinematic model holds it (a snapshot keeps no centre)."""
        from quill.synthesis import draw_anchor_centres  # synthesis builds on this module

        return draw_anchor_centres(self, S)

    def duration_stats(self, S: int) -> tuple[np.ndarray, np.ndarray]:
        """Per-leaf (mean, std) (L, S) of the members' stroke durations (Algorithm 2's mu_T,
        Sigma_T). Models without members get one group-level entry (the reference's fallback)."""
        return self.duration_stats_[S]

    def _set_duration_stats(self) -> None:
        """duration_stats_: derived from models_ and durations_ whenever they are set (fit,
        from_state), so it is never stale and never snapshotted."""
        self.duration_stats_: dict[int, tuple[np.ndarray, np.ndarray]] = {}
        for S, d in self.durations_.items():
            model = self.models_[S]
            members = (
                model.leaf_members_ if isinstance(model, MemberDensity) else [np.arange(len(d))]
            )
            self.duration_stats_[S] = (
                np.array([d[m].mean(axis=0) for m in members]),
                np.array([d[m].std(axis=0) for m in members]),
            )

    def durations(self, S: int, leaves: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        """(n, S) T ~ N(mu_T, (0.1 sigma_T)^2) of each drawn leaf, clipped to >= 50 ms."""
        mean, std = self.duration_stats(S)
        k = leaves if len(mean) > 1 else np.zeros_like(leaves)
        return np.maximum(0.05, rng.normal(mean[k], 0.1 * std[k]))

    def sample(self, n: int = 1, random_state: Any = None) -> list[StrokeDraw]:
        """n characters in position space: S from P(S), then a tree, a leaf and a joint draw."""
        rng = np.random.default_rng(random_state)
        counts = self.stroke_counts_[
            rng.choice(len(self.stroke_counts_), size=n, p=self.stroke_count_probs_)
        ]
        out: list[StrokeDraw | None] = [None] * n
        for S in np.unique(counts).tolist():
            idx = np.flatnonzero(counts == S)
            X, leaves = self.models_[S].sample(len(idx), rng)
            pts = stroke_points(X.reshape(len(idx), S, -1))
            T = self.durations(S, leaves, rng)
            for a, i in enumerate(idx.tolist()):
                out[i] = StrokeDraw(list(pts[a]), T[a], int(leaves[a]))
        return out  # type: ignore[return-value]

    def usable_anchors(self, S: int) -> np.ndarray:
        """Indices of the anchors of stroke count S that every stroke's kinematics can draw."""
        kins = [self.kinematics_.get((S, j)) for j in range(S)]
        if S not in self.anchors_ or any(k is None for k in kins):
            return np.zeros(0, dtype=int)
        return np.flatnonzero(np.logical_and.reduce([k.ok for k in kins]))

    def _kind_params(self) -> tuple[str, dict[str, Any]]:
        """The estimator's ESTIMATORS name and hyper-parameters (without random_state)."""
        if isinstance(self.estimator, str) and hasattr(self, "estimator_params_"):
            return self.estimator, dict(self.estimator_params_)
        proto = self._prototype()
        params = proto.get_params()
        return estimator_kind(proto), {k: v for k, v in params.items() if k != "random_state"}

    def _header(self, layout: str) -> dict[str, Any]:
        kind, params = self._kind_params()
        return {
            "layout": layout,
            "kinematics": bool(self.kinematics_),
            "estimator": kind,
            "min_group": self.min_group,
            "random_state": self.random_state,
            "anchors": {
                "max_anchors": self.max_anchors,
                "anchor_size": self.anchor_size,
                "n_neighbours": self.n_neighbours,
                "radius": self.radius,
            },
            "params": params,
            "scale_mm": self.scale_mm_,
            "n_train": self.n_train_,
            "groups": [],
            **self._writer_state(),
        }

    def _writer_state(self) -> dict[str, Any]:
        """{"writer": {id, map}} for a model adapted to one writer (quill.adaptation), else {}."""
        if getattr(self, "writer_", None) is None:
            return {}
        return {"writer": {"id": self.writer_, "map": np.asarray(self.writer_map_).tolist()}}

    def get_state(self) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
        """What a snapshot holds (SERVED_LAYOUT): JSON-able description plus named arrays of
        exactly what synthesis draws from, and no training letter, partition or member index.

        Per stroke count S, one of three `draw` kinds:
        - "anchors" (S has kinematic anchors): the anchors synthesis can start from (the
          guard's weight > 0), with their spread factors, durations, sizes and weights, and per
          stroke their sigma-lognormal parameters and offset; the push-forward and residual
          are recomputed from these at load (quill.kinematic_model.derive);
        - "leaves" (ensemble or single Gaussian without anchors): the leaves as
          quill.gaussian.LeafMixture samples and scores them, and per leaf the duration mean
          and sd;
        - "estimator" (the GMM baseline): its fitted weights, means and covariances.
        from_state() rebuilds a model that draws the same letters (float32 arrays: to ~1e-6).
        """
        state = self._header(SERVED_LAYOUT)
        arrays: dict[str, np.ndarray] = {
            "stroke_counts": self.stroke_counts_,
            "stroke_count_probs": self.stroke_count_probs_,
        }
        for S, model in sorted(self.models_.items()):
            group: dict[str, Any] = {"S": S, "params": model.get_params()}
            arrs: dict[str, np.ndarray] = {}
            usable = self.usable_anchors(S)
            if len(usable):
                anchors = self.anchors_[S]
                keep = anchors.drawable(usable)
                group["draw"] = "anchors"
                arrs.update(anchors.served(keep).arrays())
                for j in range(S):
                    kin = self.kinematics_[S, j].served(keep)
                    arrs.update({f"{j}.{k}": v for k, v in kin.items()})
            elif hasattr(model, "mixture_"):
                mixture = model.mixture_
                group["draw"], group["mixture"] = "leaves", mixture.state()
                arrs.update(mixture.arrays())
            else:
                group["draw"] = "estimator"
                arrs.update(model.get_state()[1])
            if group["draw"] != "anchors":
                mean, sd = self.duration_stats(S)
                arrs.update(duration_mean=mean, duration_sd=sd)
            state["groups"].append(group)
            arrays.update({f"{S}.{k}": v for k, v in arrs.items()})
        return state, arrays

    def get_full_state(self) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
        """The whole fit (LAYOUT): the training letters, partitions, durations, every anchor
        and its kinematics. For the learner's own store (quill.train_store), never a
        snapshot: from_state() rebuilds this model exactly (refitting every leaf)."""
        state = self._header(LAYOUT)
        arrays: dict[str, np.ndarray] = {
            "stroke_counts": self.stroke_counts_,
            "stroke_count_probs": self.stroke_count_probs_,
        }
        for S, model in sorted(self.models_.items()):
            params, arrs = model.get_state()
            state["groups"].append({"S": S, "params": params})
            arrays.update({f"{S}.{k}": v for k, v in arrs.items()})
            arrays[f"{S}.durations"] = self.durations_[S]
            arrays[f"{S}.scales"] = self.scales_[S]
            if S in self.anchors_:
                arrays.update({f"{S}.{k}": v for k, v in self.anchors_[S].arrays().items()})
            for j in range(S):
                if (S, j) in self.kinematics_:
                    kin = self.kinematics_[S, j].arrays()
                    arrays.update({f"{S}.{j}.{k}": v for k, v in kin.items()})
        return state, arrays

    @classmethod
    def from_state(
        cls, char: str, state: dict[str, Any], arrays: dict[str, np.ndarray]
    ) -> CharacterModel:
        """Inverse of get_state() (a snapshot) or get_full_state() (the train store); raises
        ValueError/KeyError on inconsistent state."""
        layout = state.get("layout")
        if layout not in (LAYOUT, SERVED_LAYOUT):
            raise ValueError(
                "the snapshot is from an older quill (one model per stroke, before whole-letter "
                "models): retrain it with `quill train`"
            )
        model = cls(
            state["estimator"], state["min_group"], state["random_state"], **state["anchors"]
        )
        model.estimator_params_ = dict(state["params"])
        model.char_ = char
        model.stroke_counts_ = np.asarray(arrays["stroke_counts"]).astype(int)
        model.stroke_count_probs_ = np.asarray(arrays["stroke_count_probs"], dtype=float)
        if not np.isclose(model.stroke_count_probs_.sum(), 1.0):
            raise ValueError("stroke-count probabilities do not sum to 1")
        if len(model.stroke_counts_) != len(model.stroke_count_probs_):
            raise ValueError("stroke counts and their probabilities differ in length")
        model.scale_mm_, model.n_train_ = float(state["scale_mm"]), int(state["n_train"])
        writer = state.get("writer")
        model.writer_ = None if writer is None else str(writer["id"])
        model.writer_map_ = None if writer is None else np.array(writer["map"], dtype=float)
        if model.writer_map_ is not None and model.writer_map_.shape != (2, 2):
            raise ValueError("a writer's style map must be 2 x 2")
        model.models_, model.durations_, model.scales_ = {}, {}, {}
        model.anchors_, model.kinematics_ = {}, {}
        model.kinematics = bool(state.get("kinematics", False))
        if layout == SERVED_LAYOUT:
            model.duration_stats_ = {}
            for g in state["groups"]:
                model._served_group(g, arrays)
        else:
            for g in state["groups"]:
                model._full_group(g, arrays)
            model._set_duration_stats()
        missing = [S for S in model.stroke_counts_.tolist() if S not in model.models_]
        if missing:
            raise ValueError(f"state lacks the models of stroke counts {missing}")
        return model

    def _served_group(self, g: dict[str, Any], arrays: dict[str, np.ndarray]) -> None:
        S = int(g["S"])
        prefix = f"{S}."
        arrs = {k[len(prefix) :]: v for k, v in arrays.items() if k.startswith(prefix)}
        draw = g.get("draw")
        params = g["params"]
        if draw == "anchors":
            anchors = Anchors.from_arrays(arrs)
            if anchors.n_strokes != S or len(anchors) == 0:
                raise ValueError(f"the anchors of {S} strokes have {anchors.n_strokes}")
            self.anchors_[S] = anchors
            for j in range(S):
                own = {k[len(f"{j}.") :]: v for k, v in arrs.items() if k.startswith(f"{j}.")}
                self.kinematics_[S, j] = derive(own, anchors.stroke_factor(j))
            self.models_[S] = AnchorDrawn(float(params["reg_covar"]), anchors)
            return
        if draw == "leaves":
            self.models_[S] = LeafMixture.from_arrays(g["mixture"], arrs)
        elif draw == "estimator":
            self.models_[S] = estimator_class(self.estimator).from_state(params, arrs)
        else:
            raise ValueError(f"unknown draw {draw!r} for {S} strokes")
        mean = np.asarray(arrs["duration_mean"], dtype=float)
        sd = np.asarray(arrs["duration_sd"], dtype=float)
        if mean.shape != sd.shape or mean.ndim != 2 or mean.shape[1] != S:
            raise ValueError(f"duration arrays of {S} strokes have inconsistent shapes")
        n_leaves = len(getattr(self.models_[S], "leaves_", ()))
        if draw == "leaves" and len(mean) not in (1, n_leaves):
            raise ValueError(f"{len(mean)} duration rows for {n_leaves} leaves")
        self.duration_stats_[S] = (mean, sd)

    def _full_group(self, g: dict[str, Any], arrays: dict[str, np.ndarray]) -> None:
        S = int(g["S"])
        prefix = f"{S}."
        arrs = {k[len(prefix) :]: v for k, v in arrays.items() if k.startswith(prefix)}
        self.durations_[S] = np.asarray(arrs.pop("durations"), dtype=float)
        self.scales_[S] = np.asarray(arrs.pop("scales"), dtype=float)
        anchor = {k: arrs.pop(k) for k in list(arrs) if k.startswith("anchor_")}
        kin = {k: arrs.pop(k) for k in list(arrs) if k[:1].isdigit()}
        arrs = {k: np.asarray(v) for k, v in arrs.items()}
        self.models_[S] = estimator_class(self.estimator).from_state(g["params"], arrs)
        if anchor:
            self.anchors_[S] = Anchors.from_arrays(anchor)
        for j in range(S):
            p = f"{j}."
            own = {k[len(p) :]: np.asarray(v) for k, v in kin.items() if k.startswith(p)}
            if own:
                self.kinematics_[S, j] = StrokeKinematics.from_arrays(own)


class AnchorDrawn:
    """The density of a stroke count that a snapshot draws from anchors only: its ridge (for
    the synthesized covariances) and its anchors. Its leaves, and so its Eq. 4 cost, stay with
    the learner (quill.train_store); `score_samples` is the anchors' own mixture (each anchor
    a Gaussian: its centre, its neighbourhood's spread F F^T plus the ridge; weighted as
    synthesis draws them), enough to compare ways of writing one letter (quill.stroke_order);
    drawing in position space raises a ValueError."""

    def __init__(self, reg_covar: float, anchors: Anchors | None = None) -> None:
        self.reg_covar = reg_covar
        self.anchors = anchors
        self._leaves: tuple[Anchors, list[LowRankGaussian]] | None = None  # of these anchors

    def get_params(self, deep: bool = True) -> dict[str, Any]:
        return {"reg_covar": self.reg_covar}

    def _no(self, what: str) -> ValueError:
        return ValueError(
            f"a model loaded from a snapshot draws this stroke count from its anchors and "
            f"cannot {what}; load the learner's full model (quill.train_store) for that"
        )

    def score_samples(self, X: np.ndarray) -> np.ndarray:
        """(n,) log density of the anchors' mixture at the rows of X: each anchor a
        LowRankGaussian (quill.gaussian; its factor's SVD), weighted as synthesis draws them."""
        if self.anchors is None:
            raise self._no("score letters")
        from scipy.special import logsumexp

        a = self.anchors
        if self._leaves is None or self._leaves[0] is not a:  # the centres may come later
            U, sv, _ = np.linalg.svd(a.factor.astype(float), full_matrices=False)
            self._leaves = (
                a,
                [LowRankGaussian(c, u, v) for c, u, v in zip(a.centre, U, sv, strict=True)],
            )
        X = np.atleast_2d(np.asarray(X, dtype=float))
        lam = max(self.reg_covar, 1e-9)
        logpdf = np.stack([g.logpdf(X, lam) for g in self._leaves[1]])  # (A, n)
        w = a.weight
        w = np.full(len(logpdf), 1.0 / len(logpdf)) if w is None or not w.sum() > 0 else w / w.sum()
        with np.errstate(divide="ignore"):
            return logsumexp(logpdf + np.log(w)[:, None], axis=0)

    def sample(self, n_samples: int = 1, random_state: Any = None):
        raise self._no("draw in position space")

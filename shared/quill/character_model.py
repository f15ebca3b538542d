"""One character's model: P(S) over stroke counts, and per S one density over whole letters.

The paper models strokes independently given S, one forest per (S, stroke index j); drawn
independently, the strokes of one letter then come from different writers' styles (the second
stroke of a 'k' away from its stem). Here a letter of S strokes is one joint vector (S x 200,
stroke after stroke) and one ensemble partitions whole letters, so a leaf's members (and the
anchors drawn in it, quill.anchors) carry all strokes of one letter together.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from sklearn.base import clone

from quill.anchors import Anchors, find_anchors
from quill.baselines import BICGaussianMixture, SingleGaussian
from quill.blas import one_blas_thread
from quill.ensemble import EnsembleIOC
from quill.estimator import LeafDensity, MemberDensity
from quill.kinematic_model import StrokeKinematics, fit_kinematics
from quill.maxent import MaxEntIOC
from quill.preprocessing import Prepared, group_by_stroke_count, stroke_points

LAYOUT = "letters/2"  # one joint model per stroke count, with anchors (state["layout"])
MAX_ANCHORS = 160  # anchors per stroke count (a seeded subset of larger groups)
ANCHOR_SIZE = 3  # members averaged into an anchor's centre (no one person's letter)
N_NEIGHBOURS = 6  # members whose spread an anchor carries
RADIUS = 1.5  # neighbours no further than this many times the nearest one
OUTLIER_SHARE = 0.1  # least likely members, which anchor nothing


__all__ = [
    "ESTIMATORS",
    "LAYOUT",
    "CharacterModel",
    "StrokeDraw",
    "letter_vectors",
    "make_estimator",
]

ESTIMATORS: dict[str, type[LeafDensity]] = {
    "ensemble": EnsembleIOC,
    "single": SingleGaussian,
    "gmm": BICGaussianMixture,
    "maxent": MaxEntIOC,
}
"""The estimators a snapshot can name (state["estimator"])."""


def make_estimator(kind: str, params: Mapping[str, Any] | None = None) -> LeafDensity:
    """An unfitted estimator of `kind` with the parameters it accepts from `params` (the
    others are ignored, so one flat training dict serves every kind)."""
    if kind not in ESTIMATORS:
        raise ValueError(f"unknown estimator {kind!r}; use one of {', '.join(ESTIMATORS)}")
    cls = ESTIMATORS[kind]
    accepted = cls().get_params()
    return cls(**{k: v for k, v in (params or {}).items() if k in accepted})


def estimator_kind(estimator: LeafDensity) -> str:
    """The ESTIMATORS name of an estimator's class (what a snapshot records)."""
    for kind, cls in ESTIMATORS.items():
        if type(estimator) is cls:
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
        if isinstance(self.estimator, str):
            return make_estimator(self.estimator)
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
        proto = self._prototype()
        for S, g in groups.items():
            est = clone(proto).set_params(random_state=self.random_state)
            self.models_[S] = est.fit(letter_vectors(g))
            self.durations_[S] = np.array([p.durations for p in g])
            self.scales_[S] = np.array([p.norm.scale for p in g])
        self.scale_mm_ = float(np.median([p.norm.scale for g in groups.values() for p in g]))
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
                out[idx] = logp + self.models_[S].score_samples(X)
        return out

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

    def get_state(self) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
        """JSON-able description plus named arrays; from_state() rebuilds the model exactly."""
        proto = self._prototype()
        state: dict[str, Any] = {
            "layout": LAYOUT,
            "kinematics": bool(self.kinematics_),
            "estimator": estimator_kind(proto),
            "min_group": self.min_group,
            "random_state": self.random_state,
            "anchors": {
                "max_anchors": self.max_anchors,
                "anchor_size": self.anchor_size,
                "n_neighbours": self.n_neighbours,
                "radius": self.radius,
            },
            "params": {k: v for k, v in proto.get_params().items() if k != "random_state"},
            "scale_mm": self.scale_mm_,
            "n_train": self.n_train_,
            "groups": [],
        }
        arrays: dict[str, np.ndarray] = {
            "stroke_counts": self.stroke_counts_,
            "stroke_count_probs": self.stroke_count_probs_,
        }
        for S, model in sorted(self.models_.items()):
            params, arrs = model.get_state()
            state["groups"].append({"S": S, "params": params})
            arrays.update({f"{S}.{k}": v for k, v in arrs.items()})
            arrays[f"{S}.durations"] = self.durations_[S]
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
        """Inverse of get_state(); raises ValueError/KeyError on inconsistent state."""
        if state.get("layout") != LAYOUT:
            raise ValueError(
                "the snapshot is from an older quill (one model per stroke, before whole-letter "
                "models): retrain it with `quill train`"
            )
        model = cls(
            make_estimator(state["estimator"], state["params"]),
            state["min_group"],
            state["random_state"],
            **state["anchors"],
        )
        model.char_ = char
        model.stroke_counts_ = arrays["stroke_counts"].astype(int)
        model.stroke_count_probs_ = arrays["stroke_count_probs"]
        if not np.isclose(model.stroke_count_probs_.sum(), 1.0):
            raise ValueError("stroke-count probabilities do not sum to 1")
        model.scale_mm_, model.n_train_ = float(state["scale_mm"]), int(state["n_train"])
        est = ESTIMATORS[state["estimator"]]
        model.models_, model.durations_, model.anchors_, model.kinematics_ = {}, {}, {}, {}
        model.kinematics = bool(state.get("kinematics", False))
        for g in state["groups"]:
            S = int(g["S"])
            prefix = f"{S}."
            arrs = {k[len(prefix) :]: v for k, v in arrays.items() if k.startswith(prefix)}
            model.durations_[S] = arrs.pop("durations")
            anchor = {k: arrs.pop(k) for k in list(arrs) if k.startswith("anchor_")}
            kin = {k: arrs.pop(k) for k in list(arrs) if k[:1].isdigit()}
            model.models_[S] = est.from_state(g["params"], arrs)
            if anchor:
                model.anchors_[S] = Anchors.from_arrays(anchor)
            for j in range(S):
                p = f"{j}."
                own = {k[len(p) :]: v for k, v in kin.items() if k.startswith(p)}
                if own:
                    model.kinematics_[S, j] = StrokeKinematics.from_arrays(own)
        missing = [S for S in model.stroke_counts_.tolist() if S not in model.models_]
        if missing:
            raise ValueError(f"state lacks the models of stroke counts {missing}")
        model._set_duration_stats()
        return model

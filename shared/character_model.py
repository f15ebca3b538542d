"""One character's model: P(S) over stroke counts, and one density per (S, stroke index j).

Strokes are independent given S (the paper's assumption); relative placement survives because
every stroke keeps absolute coordinates in the character's normalized frame.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from shared.baselines import BICGaussianMixture, SingleGaussian
from shared.blas import one_blas_thread
from shared.ensemble import EnsembleIOC
from shared.preprocessing import Prepared, group_by_stroke_count

ESTIMATORS: dict[str, type] = {
    "ensemble": EnsembleIOC,
    "single": SingleGaussian,
    "gmm": BICGaussianMixture,
}


def make_estimator(kind: str, params: dict[str, Any]):
    """An unfitted estimator of `kind` with the parameters it accepts from `params`."""
    if kind not in ESTIMATORS:
        raise ValueError(f"unknown estimator {kind!r}; use one of {', '.join(ESTIMATORS)}")
    cls = ESTIMATORS[kind]
    accepted = cls().get_params()
    return cls(**{k: v for k, v in params.items() if k in accepted})


@dataclass(frozen=True)
class StrokeDraw:
    """Synthesized strokes of one character in normalized units, with durations in s."""

    strokes: list[np.ndarray]  # each (100, 2)
    durations: np.ndarray  # (S,)
    leaves: np.ndarray  # (S,) leaf index per stroke


class CharacterModel:
    """P(S) and per-(S, j) densities of one character. Hyper-parameters go to the estimators."""

    def __init__(
        self,
        estimator: str = "ensemble",
        min_group: int = 3,
        random_state: int | None = 0,
        kinematics: bool = False,
        **params: Any,
    ) -> None:
        self.estimator = estimator
        self.min_group = min_group
        self.random_state = random_state
        self.kinematics = kinematics
        self.params = params

    def fit(self, items: Sequence[Prepared]) -> CharacterModel:
        """Group by stroke count, drop groups smaller than min_group, fit one model per stroke."""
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
        self.models_: dict[tuple[int, int], Any] = {}
        self.durations_: dict[tuple[int, int], np.ndarray] = {}
        params = {"random_state": self.random_state, **self.params}
        for S, g in groups.items():
            for j in range(S):
                X = np.array([p.strokes[j] for p in g])
                self.models_[S, j] = make_estimator(self.estimator, params).fit(X)
                self.durations_[S, j] = np.array([p.durations[j] for p in g])
        self.scale_mm_ = float(np.median([p.norm.scale for g in groups.values() for p in g]))
        self.n_train_ = int(counts.sum())
        self.kinematics_ = {}
        if self.kinematics:
            self.fit_kinematics()
        return self

    def fit_kinematics(self) -> CharacterModel:
        """Sigma-lognormal parameters and their covariance for every leaf (kinematic_model)."""
        from shared.gaussian import LowRankGaussian
        from shared.kinematic_model import fit_kinematics

        for key, model in self.models_.items():
            if not hasattr(model, "X_"):
                continue  # the GMM baseline has no leaves: position-space only
            members = getattr(model, "leaf_members_", None) or [np.arange(len(model.X_))]
            own = [LowRankGaussian.fit(model.X_[idx]) for idx in members]
            self.kinematics_[key] = fit_kinematics(own)
        return self

    def score_samples(self, items: Sequence[Prepared]) -> np.ndarray:
        """log P(S) + sum_j log p_{S,j}(stroke j); -inf where S was never seen."""
        out = np.full(len(items), -np.inf)
        logp = dict(
            zip(self.stroke_counts_.tolist(), np.log(self.stroke_count_probs_), strict=True)
        )
        for i, p in enumerate(items):
            S = p.n_strokes
            if S in logp:
                out[i] = logp[S] + sum(
                    float(self.models_[S, j].score_samples(p.strokes[j][None])[0]) for j in range(S)
                )
        return out

    def duration_stats(self, S: int, j: int) -> tuple[np.ndarray, np.ndarray]:
        """Per-leaf (mean, std) of the members' durations (Algorithm 2's mu_T, Sigma_T).

        Models without leaves get one group-level entry (the reference's fallback).
        """
        cache = self.__dict__.setdefault("_duration_stats", {})
        if (S, j) not in cache:
            d, model = self.durations_[S, j], self.models_[S, j]
            members = getattr(model, "leaf_members_", None) or [np.arange(len(d))]
            cache[S, j] = (
                np.array([d[m].mean() for m in members]),
                np.array([d[m].std() for m in members]),
            )
        return cache[S, j]

    def durations(self, S: int, j: int, leaves: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        """T ~ N(mu_T, (0.1 sigma_T)^2) of each drawn leaf, clipped to >= 50 ms."""
        mean, std = self.duration_stats(S, j)
        k = leaves if len(mean) > 1 else np.zeros_like(leaves)
        return np.maximum(0.05, rng.normal(mean[k], 0.1 * std[k]))

    def sample(self, n: int = 1, random_state: Any = None) -> list[StrokeDraw]:
        """n characters: S from P(S), then per stroke a tree, a leaf and a draw (batched)."""
        rng = np.random.default_rng(random_state)
        counts = self.stroke_counts_[
            rng.choice(len(self.stroke_counts_), size=n, p=self.stroke_count_probs_)
        ]
        out: list[StrokeDraw | None] = [None] * n
        for S in np.unique(counts).tolist():
            idx = np.flatnonzero(counts == S)
            draws = []
            for j in range(S):
                X, leaves = self.models_[S, j].sample(len(idx), rng)
                pts = X.reshape(len(idx), 2, -1).transpose(0, 2, 1)
                draws.append((pts, self.durations(S, j, leaves, rng), leaves))
            for a, i in enumerate(idx.tolist()):
                out[i] = StrokeDraw(
                    [d[0][a] for d in draws],
                    np.array([d[1][a] for d in draws]),
                    np.array([d[2][a] for d in draws]),
                )
        return out  # type: ignore[return-value]

    def get_state(self) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
        """JSON-able description plus named arrays; from_state() rebuilds the model exactly."""
        state: dict[str, Any] = {
            "kinematics": bool(self.kinematics_),
            "estimator": self.estimator,
            "min_group": self.min_group,
            "random_state": self.random_state,
            "params": self.params,
            "scale_mm": self.scale_mm_,
            "n_train": self.n_train_,
            "groups": [],
        }
        arrays: dict[str, np.ndarray] = {
            "stroke_counts": self.stroke_counts_,
            "stroke_count_probs": self.stroke_count_probs_,
        }
        for (S, j), model in sorted(self.models_.items()):
            params, arrs = model.get_state()
            state["groups"].append({"S": S, "j": j, "params": params})
            arrays.update({f"{S}.{j}.{k}": v for k, v in arrs.items()})
            arrays[f"{S}.{j}.durations"] = self.durations_[S, j]
            if (S, j) in self.kinematics_:
                arrays.update(
                    {f"{S}.{j}.{k}": v for k, v in self.kinematics_[S, j].arrays().items()}
                )
        return state, arrays

    @classmethod
    def from_state(
        cls, char: str, state: dict[str, Any], arrays: dict[str, np.ndarray]
    ) -> CharacterModel:
        """Inverse of get_state(); raises ValueError/KeyError on inconsistent state."""
        model = cls(
            state["estimator"], state["min_group"], state["random_state"], **state["params"]
        )
        model.char_ = char
        model.stroke_counts_ = arrays["stroke_counts"].astype(int)
        model.stroke_count_probs_ = arrays["stroke_count_probs"]
        if not np.isclose(model.stroke_count_probs_.sum(), 1.0):
            raise ValueError("stroke-count probabilities do not sum to 1")
        model.scale_mm_, model.n_train_ = float(state["scale_mm"]), int(state["n_train"])
        est = ESTIMATORS[state["estimator"]]
        model.models_, model.durations_, model.kinematics_ = {}, {}, {}
        model.kinematics = bool(state.get("kinematics", False))
        for g in state["groups"]:
            S, j = int(g["S"]), int(g["j"])
            prefix = f"{S}.{j}."
            arrs = {k[len(prefix) :]: v for k, v in arrays.items() if k.startswith(prefix)}
            model.durations_[S, j] = arrs.pop("durations")
            kin = {k: arrs.pop(k) for k in list(arrs) if k.startswith("kin_")}
            model.models_[S, j] = est.from_state(g["params"], arrs)
            if kin:
                from shared.kinematic_model import StrokeKinematics

                model.kinematics_[S, j] = StrokeKinematics.from_arrays(kin)
        missing = [
            (S, j) for S in model.stroke_counts_ for j in range(S) if (S, j) not in model.models_
        ]
        if missing:
            raise ValueError(f"state lacks stroke models {missing}")
        return model

"""The typed result of `quill eval`: `Report`, written as report.json and read back by the HTML
report and by `quill bench eval`.

Every measured number is a `Metric`: a float, or None where it could not be measured (NaN and
infinities become None, as JSON has neither). The JSON layout is the one report.json always
had: the known-bad calibration sets sit beside the natural comparison as `known_bad_<name>`
and the model-fit summary is flat (`nll_median_<estimator>`, `ensemble_beats_<baseline>_share`),
while in Python they are typed mappings (`JudgeReport.known_bad`, `ModelFit.nll_median`).
"""

from __future__ import annotations

import math
from typing import Annotated, Any

from pydantic import (
    AfterValidator,
    BaseModel,
    ConfigDict,
    Field,
    model_serializer,
    model_validator,
)

from quill.evaluation.config import EvalConfig

__all__ = [
    "TARGETS",
    "CharReading",
    "Comparison",
    "DataSummary",
    "Deformities",
    "DiversityReport",
    "Environment",
    "FoldWriters",
    "JudgeBrief",
    "JudgeReport",
    "KinematicCompare",
    "KinematicsReport",
    "LegibilityReport",
    "Metric",
    "ModelFit",
    "Participants",
    "Report",
    "Spread",
    "Sweep",
    "Target",
    "Tost",
    "TrialsSummary",
]


def _finite(v: float | None) -> float | None:
    return None if v is None or not math.isfinite(v) else v


Metric = Annotated[float | None, AfterValidator(_finite)]
"""A measured value; None where it is undefined (no trials, no letters)."""

TARGETS = {
    "judge5_accuracy": ("<=", 0.30),
    "c2st_auc": ("<=", 0.65),
    "legibility_ratio": (">=", 0.95),
    "legibility_worst_decile_ratio": (">=", 0.85),
    "memorization_share": ("<=", 0.05),
    "recognizer_real_accuracy": (">=", 0.85),
    "judge5_accuracy_real_vs_real": ("<=", 0.26),
}
"""The headline metrics' targets (algorithms.md §6): (comparison, bound)."""


class _Model(BaseModel):
    model_config = ConfigDict(extra="forbid", protected_namespaces=())


class Tost(_Model):
    """Two one-sided tests against chance (quill.evaluation.tost.Tost, with its verdict)."""

    estimate: Metric
    chance: float
    delta: float
    stat_lower: Metric
    stat_upper: Metric
    p_lower: Metric
    p_upper: Metric
    alpha: float
    method: str
    df: int | None = None
    p_value: Metric
    equivalent: bool


class Spread(_Model):
    """Mean, SD and t-based 95% interval of a measure over writer splits (sd and the interval
    need at least two splits)."""

    n: int
    mean: Metric
    sd: Metric = None
    t_ci95: tuple[Metric, Metric] | None = None


class TrialsSummary(_Model):
    """One judge's 5-choice trials on one comparison, pooled over folds, with its C2ST."""

    judge: str
    per_fold_accuracy: list[Metric]
    fold_spread: Spread
    trials: int
    correct: int
    accuracy: Metric
    wilson_95: tuple[Metric, Metric]
    clopper_pearson_95: tuple[Metric, Metric]
    tost_binomial: Tost | None
    c2st_accuracy: Metric
    c2st_auc: Metric
    c2st_auc_per_fold: list[Metric]


class JudgeBrief(_Model):
    """One judge of the panel on one comparison."""

    accuracy: Metric
    c2st_auc: Metric
    trials: int


class Comparison(TrialsSummary):
    """A comparison (e.g. the natural letters against the held-out writers): the best judge's
    pooled trials (highest 5-choice accuracy), the highest AUC of the panel, every judge."""

    best_judge: str
    best_auc: Metric
    judges: dict[str, JudgeBrief]


class Participants(_Model):
    """Virtual participants (the paper's design) and their t-based TOST against chance."""

    n: int
    items: int
    mean: Metric
    sd: Metric
    tost_t: Tost


_KNOWN_BAD = "known_bad_"


class JudgeReport(_Model):
    """The Turing-like test: the natural comparison, its references, virtual participants, the
    best judge's accuracy per character and the AUC of a judge that sees one feature group."""

    natural: Comparison
    real_vs_real: Comparison
    replay: Comparison
    known_bad: dict[str, Comparison] = Field(default_factory=dict)  # JSON: known_bad_<name>
    participants: Participants | None = None
    per_char: dict[str, Metric] = Field(default_factory=dict)
    ablation_auc: dict[str, Metric] = Field(default_factory=dict)

    def comparisons(self) -> dict[str, Comparison]:
        """Every comparison by its report.json name: natural, real_vs_real, replay,
        known_bad_<name>."""
        return {
            "natural": self.natural,
            "real_vs_real": self.real_vs_real,
            "replay": self.replay,
            **{f"{_KNOWN_BAD}{k}": v for k, v in self.known_bad.items()},
        }

    @model_serializer(mode="wrap")
    def _flat(self, handler) -> dict[str, Any]:
        doc = handler(self)
        out = {k: doc.pop(k) for k in ("natural", "real_vs_real", "replay")}
        out.update({f"{_KNOWN_BAD}{k}": v for k, v in doc.pop("known_bad").items()})
        if doc.get("participants") is None:
            doc.pop("participants", None)
        return {**out, **doc}

    @model_validator(mode="before")
    @classmethod
    def _nest(cls, data: Any) -> Any:
        if isinstance(data, dict) and any(k.startswith(_KNOWN_BAD) for k in data):
            data = dict(data)
            bad = {
                k[len(_KNOWN_BAD) :]: data.pop(k) for k in list(data) if k.startswith(_KNOWN_BAD)
            }
            data["known_bad"] = {**bad, **data.get("known_bad", {})}
        return data


class CharReading(_Model):
    """The recognizer's case-folded accuracy on one character: human, quill, their ratio."""

    real: Metric
    synth: Metric
    ratio: Metric


class LegibilityReport(_Model):
    """Readings of the other-corpus recognizer, case-folded (the headline) and exact."""

    recognizer: str
    real_accuracy: Metric
    synth_accuracy: Metric
    ratio_exact_case: Metric
    real_accuracy_casefold: Metric
    synth_accuracy_casefold: Metric
    ratio: Metric
    worst_decile_ratio: Metric
    real_worst_decile: Metric
    synth_worst_decile: Metric
    # the worst-decile ratio between two seeded random halves of people's letters: what the
    # measure gives with no difference at all at these sample sizes (its noise floor)
    real_halves_worst_decile_ratio: Metric = None
    n_real: int
    n_synth: int
    per_char: dict[str, CharReading]


class DiversityReport(_Model):
    """k-NN precision/recall, spread, and how often synthesized letters copy training ones."""

    precision: Metric
    recall: Metric
    spread_real: Metric
    spread_synth: Metric
    spread_ratio: Metric
    memorization_share: Metric
    memorization_threshold_per_fold: list[Metric]
    nearest_train_median_real: Metric
    nearest_train_median_synth: Metric
    k: int
    percentile: float
    n_chars: int


class KinematicCompare(_Model):
    """One kinematic metric of human and synthesized strokes, and their KS statistic."""

    real_median: Metric
    synth_median: Metric
    real_mean: Metric
    synth_mean: Metric
    ks: Metric
    ks_p: Metric
    n_real: int
    n_synth: int


class KinematicsReport(_Model):
    """Whether strokes were re-fitted (sigma-lognormal) and the comparison per metric."""

    refit: bool
    compare: dict[str, KinematicCompare]


_NLL, _BEATS, _SHARE = "nll_median_", "ensemble_beats_", "_share"


class ModelFit(_Model):
    """Median held-out NLL per estimator and the share of characters where the ensemble's is
    lower than each baseline's; empty when no character could be compared. JSON: flat
    `nll_median_<estimator>`, `ensemble_beats_<baseline>_share`, `n_chars`."""

    nll_median: dict[str, Metric] = Field(default_factory=dict)
    ensemble_beats_share: dict[str, Metric] = Field(default_factory=dict)
    n_chars: int = 0

    def flat(self) -> dict[str, float | int | None]:
        """The report.json names and values, in order."""
        if not self.n_chars:
            return {}
        return {
            **{f"{_NLL}{k}": v for k, v in self.nll_median.items()},
            **{f"{_BEATS}{k}{_SHARE}": v for k, v in self.ensemble_beats_share.items()},
            "n_chars": self.n_chars,
        }

    @model_serializer(mode="plain")
    def _flat(self) -> dict[str, Any]:
        return self.flat()

    @model_validator(mode="before")
    @classmethod
    def _nest(cls, data: Any) -> Any:
        if not isinstance(data, dict) or not any(k.startswith((_NLL, _BEATS)) for k in data):
            return data
        return {
            "nll_median": {k[len(_NLL) :]: v for k, v in data.items() if k.startswith(_NLL)},
            "ensemble_beats_share": {
                k[len(_BEATS) : -len(_SHARE)]: v for k, v in data.items() if k.startswith(_BEATS)
            },
            "n_chars": data.get("n_chars", 0),
        }


class Sweep(_Model):
    """One deformity kind: judge accuracy and legibility at each amount (0 = the natural
    letters of the same splits), and their Spearman correlation with the amount."""

    amount: list[float] = Field(default_factory=list)
    judge5_accuracy: list[Metric] = Field(default_factory=list)
    legibility: list[Metric] = Field(default_factory=list)
    trials: list[int] = Field(default_factory=list)
    spearman_judge5_accuracy: Metric = None
    spearman_legibility: Metric = None


class Deformities(_Model):
    """The deformity sweep, per kind (empty when synthesize() refused every kind)."""

    kinds: list[str] = Field(default_factory=list)
    sweep: dict[str, Sweep] = Field(default_factory=dict)


class FoldWriters(_Model):
    """The writers one split trains on and tests on."""

    train: list[str]
    test: list[str]


class DataSummary(_Model):
    """What was evaluated: instances, writers, characters, splits."""

    n_instances: int
    dropped_in_preparation: int
    writers: list[str]
    chars: list[str]
    vocabulary: list[str]
    folds: list[FoldWriters]


class Environment(_Model):
    machine: str
    processor: str
    python: str


class Target(_Model):
    """A headline metric against its target; met is None when the value is undefined."""

    value: Metric
    target: str
    met: bool | None


class Report(_Model):
    """Everything `quill eval` measured (report.json). `headline` holds the headline metrics by
    their names (judge5_accuracy, c2st_auc, ..., judge5_accuracy_known_bad_<name>), `targets`
    those with a target."""

    headline: dict[str, Metric]
    targets: dict[str, Target]
    config: EvalConfig
    data: DataSummary
    judge: JudgeReport
    legibility: LegibilityReport
    diversity: DiversityReport
    kinematics: KinematicsReport
    model_fit: ModelFit
    deformities: Deformities
    notes: list[str] = Field(default_factory=list)
    environment: Environment
    figures_answer_key: dict[str, list[str]] = Field(default_factory=dict)
    blind_grid_key: dict[str, list[str]] = Field(default_factory=dict)
    timings_s: dict[str, float] = Field(default_factory=dict)


def targets(headline: dict[str, float | None]) -> dict[str, Target]:
    """Each targeted headline metric with its target and whether it is met."""
    out = {}
    for k, (op, bound) in TARGETS.items():
        v = _finite(headline.get(k))
        met = None if v is None else (v <= bound if op == "<=" else v >= bound)
        out[k] = Target(value=v, target=f"{op} {bound}", met=met)
    return out

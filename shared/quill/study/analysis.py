"""The paper's analysis of its Turing-like study (Section 5), on a study's stored answers.

Per participant who answered every item: accuracy (share of items where the robot's sample
was picked) and mean confidence. Then, over participants:
- accuracy: mean and SD, a 95 % t-interval of the mean, and the pooled trials with a Wilson
  interval;
- H1, accuracy equivalent to chance c = 0.2 within delta = 0.089: the two one-sided t-tests
  of quill.evaluation.tost (the paper's t1 is `stat_upper`, (c + delta - mean) / se; its t2
  is `stat_lower`, (mean - c + delta) / se), and the exact binomial TOST on pooled trials;
- H2, confidence below neutral (3): a one-sample t-test of the participants' mean confidences;
- confidence on correct answers (pooled trials) against the overall mean confidence;
- Pearson's r between participants' accuracy and mean confidence;
- per character: accuracy with a Wilson interval and mean confidence.

`PAPER` holds the summary statistics the paper reports (docs/algorithms.md §6), and
`reproduce_paper` recomputes its tests from them. Undefined values (fewer than two
participants, no spread) are None, never NaN.
"""

from __future__ import annotations

import math
from collections import Counter
from pathlib import Path

import numpy as np
from pydantic import BaseModel, ConfigDict
from scipy import stats

from quill.evaluation.tost import CHANCE_5AFC, tost_binomial, tost_t, wilson_interval
from quill.messages.study import StudyResponse, StudyStart
from quill.study.questionnaire import (
    AnswerKey,
    StudyError,
    load_key,
    load_questionnaire,
)
from quill.study.store import PARTICIPANTS_FILE, RESPONSES_FILE, read_lines

__all__ = [
    "NEUTRAL",
    "PAPER_DELTA",
    "PaperSummary",
    "PAPER",
    "TTest",
    "t_one_sample",
    "pearson_p",
    "PaperReproduction",
    "reproduce_paper",
    "Interval",
    "Accuracy",
    "Equivalence",
    "ConfidenceTest",
    "CorrectConfidence",
    "Correlation",
    "CharResult",
    "ParticipantResult",
    "DemographicsSummary",
    "StudyAnalysis",
    "Trial",
    "score",
    "analyze_responses",
    "analyze",
]

NEUTRAL = 3.0  # the middle of the 1-5 confidence scale
PAPER_DELTA = 0.089  # the paper's margin as printed (sqrt(0.2 * 0.8 / 20) = 0.0894)


class PaperSummary(BaseModel):
    """What the paper reports of its study (Yin et al. 2016, Sec. 5; algorithms.md §6)."""

    model_config = ConfigDict(frozen=True)
    n: int = 68
    n_items: int = 20
    chance: float = CHANCE_5AFC
    delta: float = PAPER_DELTA
    accuracy_mean: float = 0.226
    accuracy_sd: float = 0.086
    t1: float = 6.04
    t2: float = 11.03
    confidence_mean: float = 2.71
    confidence_sd: float = 0.70
    confidence_t: float = 3.38
    correct_confidence_mean: float = 2.71
    correct_confidence_sd: float = 0.98
    rho: float = 0.126
    age_mean: float = 28.7
    age_sd: float = 8.7


PAPER = PaperSummary()


class TTest(BaseModel):
    """A t statistic, its degrees of freedom and two-sided p-value."""

    t: float
    df: int
    p: float


def t_one_sample(mean: float, sd: float, n: int, mu0: float) -> TTest:
    """(mean - mu0) / (sd / sqrt n) with n - 1 degrees of freedom, from summary statistics."""
    t = (mean - mu0) / (sd / math.sqrt(n))
    return TTest(t=t, df=n - 1, p=float(2 * stats.t.sf(abs(t), n - 1)))


def pearson_p(r: float, n: int) -> float:
    """Two-sided p-value of a Pearson r over n pairs (t = r sqrt((n-2) / (1-r^2)))."""
    t = r * math.sqrt((n - 2) / (1 - r * r))
    return float(2 * stats.t.sf(abs(t), n - 2))


class PaperReproduction(BaseModel):
    """The paper's tests recomputed from its own summary statistics."""

    t1: float  # upper one-sided test, (c + delta - mean) / se
    t2: float  # lower one-sided test, (mean - (c - delta)) / se
    tost_p: float
    delta_exact: float
    confidence: TTest
    rho_p: float


def reproduce_paper(p: PaperSummary = PAPER) -> PaperReproduction:
    tost = tost_t(p.accuracy_mean, p.accuracy_sd, p.n, p.chance, p.delta)
    return PaperReproduction(
        t1=tost.stat_upper,
        t2=tost.stat_lower,
        tost_p=tost.p_value,
        delta_exact=math.sqrt(p.chance * (1 - p.chance) / p.n_items),
        confidence=t_one_sample(p.confidence_mean, p.confidence_sd, p.n, NEUTRAL),
        rho_p=pearson_p(p.rho, p.n),
    )


class Interval(BaseModel):
    low: float
    high: float


class Accuracy(BaseModel):
    """Participants' accuracy: mean, SD, a t-interval of the mean; pooled trials and Wilson."""

    mean: float | None
    sd: float | None
    n: int
    ci95: Interval | None
    pooled_correct: int
    pooled_trials: int
    pooled_ci95: Interval


class Equivalence(BaseModel):
    """H1: two one-sided tests of |accuracy - chance| < delta."""

    method: str
    chance: float
    delta: float
    stat_lower: float | None
    stat_upper: float | None
    p_lower: float | None
    p_upper: float | None
    df: int | None
    equivalent: bool | None


class ConfidenceTest(BaseModel):
    """H2: participants' mean confidence against neutral."""

    mean: float | None
    sd: float | None
    n: int
    neutral: float = NEUTRAL
    t: float | None
    df: int | None
    p: float | None
    below_neutral: bool | None


class CorrectConfidence(BaseModel):
    """Confidence on correct answers (pooled trials) against the overall mean confidence."""

    mean: float | None
    sd: float | None
    n: int
    overall_mean: float | None
    t: float | None
    p: float | None


class Correlation(BaseModel):
    r: float | None
    p: float | None
    n: int


class CharResult(BaseModel):
    char: str
    item_id: str
    n: int
    correct: int
    accuracy: float | None
    ci95: Interval
    mean_confidence: float | None


class ParticipantResult(BaseModel):
    participant: str
    answered: int
    correct: int
    accuracy: float
    mean_confidence: float
    complete: bool


class DemographicsSummary(BaseModel):
    n_age: int
    age_mean: float | None
    age_sd: float | None
    age_min: int | None
    age_max: int | None
    gender: dict[str, int]
    handedness: dict[str, int]


class StudyAnalysis(BaseModel):
    """`analysis.json`: everything `quill study analyze` found."""

    study_id: str
    n_items: int
    n_participants: int  # who answered every item: the tests use these
    n_incomplete: int
    bad_lines: int
    accuracy: Accuracy
    tost: Equivalence
    tost_binomial: Equivalence
    confidence: ConfidenceTest
    correct_confidence: CorrectConfidence
    correlation: Correlation
    per_char: list[CharResult]
    participants: list[ParticipantResult]
    demographics: DemographicsSummary
    notes: list[str]


class Trial(BaseModel):
    participant: str
    item_id: str
    char: str
    correct: bool
    confidence: int


def _f(x: float | np.floating | None) -> float | None:
    if x is None:
        return None
    x = float(x)
    return x if math.isfinite(x) else None


def score(responses: list[StudyResponse], key: AnswerKey) -> list[Trial]:
    """One trial per (participant, item), the first answer kept; correct = the robot's pick."""
    synthetic = key.synthetic_of()
    seen: set[tuple[str, str]] = set()
    out = []
    for r in responses:
        if r.study_id != key.study_id or r.item_id not in synthetic:
            continue
        if (r.participant, r.item_id) in seen:
            continue
        seen.add((r.participant, r.item_id))
        out.append(
            Trial(
                participant=r.participant,
                item_id=r.item_id,
                char=r.char,
                correct=r.chosen == synthetic[r.item_id],
                confidence=r.confidence,
            )
        )
    return out


def _sd(x: np.ndarray) -> float | None:
    return _f(np.std(x, ddof=1)) if len(x) >= 2 else None


def _equivalence_t(acc: np.ndarray, chance: float, delta: float) -> Equivalence:
    n = len(acc)
    sd = float(np.std(acc, ddof=1)) if n >= 2 else 0.0
    if n < 2 or sd == 0.0:
        return Equivalence(
            method="t", chance=chance, delta=delta, stat_lower=None, stat_upper=None,
            p_lower=None, p_upper=None, df=n - 1 if n else None, equivalent=None,
        )  # fmt: skip
    t = tost_t(float(acc.mean()), sd, n, chance, delta)
    return Equivalence(
        method="t", chance=chance, delta=delta, stat_lower=t.stat_lower, stat_upper=t.stat_upper,
        p_lower=t.p_lower, p_upper=t.p_upper, df=t.df, equivalent=t.equivalent,
    )  # fmt: skip


def _demographics(starts: list[StudyStart], who: set[str]) -> DemographicsSummary:
    d = [s.demographics for s in starts if s.participant in who]
    ages = np.array([x.age for x in d if x.age is not None], dtype=float)
    return DemographicsSummary(
        n_age=len(ages),
        age_mean=_f(ages.mean()) if len(ages) else None,
        age_sd=_sd(ages),
        age_min=int(ages.min()) if len(ages) else None,
        age_max=int(ages.max()) if len(ages) else None,
        gender=dict(sorted(Counter(x.gender for x in d if x.gender).items())),
        handedness=dict(sorted(Counter(x.handedness for x in d if x.handedness).items())),
    )


def analyze_responses(
    key: AnswerKey,
    responses: list[StudyResponse],
    starts: list[StudyStart] | None = None,
    bad_lines: int = 0,
    chance: float = CHANCE_5AFC,
    delta: float = PAPER_DELTA,
) -> StudyAnalysis:
    """The analysis of Section 5 on `responses` scored with `key`."""
    trials = score(responses, key)
    n_items = len(key.items)
    by_p: dict[str, list[Trial]] = {}
    for t in trials:
        by_p.setdefault(t.participant, []).append(t)
    parts = [
        ParticipantResult(
            participant=pid,
            answered=len(ts),
            correct=sum(t.correct for t in ts),
            accuracy=sum(t.correct for t in ts) / len(ts),
            mean_confidence=float(np.mean([t.confidence for t in ts])),
            complete=len(ts) == n_items,
        )
        for pid, ts in sorted(by_p.items())
    ]
    full = [p for p in parts if p.complete]
    who = {p.participant for p in full}
    used = [t for t in trials if t.participant in who]
    acc = np.array([p.accuracy for p in full])
    conf = np.array([p.mean_confidence for p in full])
    n = len(full)
    notes = []
    if n < 2:
        notes.append(f"{n} complete participant(s): the tests need at least 2")

    k = sum(t.correct for t in used)
    lo, hi = wilson_interval(k, len(used))
    ci = None
    if n >= 2 and np.std(acc, ddof=1) > 0:
        half = float(stats.t.ppf(0.975, n - 1) * np.std(acc, ddof=1) / math.sqrt(n))
        ci = Interval(low=float(acc.mean()) - half, high=float(acc.mean()) + half)
    accuracy = Accuracy(
        mean=_f(acc.mean()) if n else None,
        sd=_sd(acc),
        n=n,
        ci95=ci,
        pooled_correct=k,
        pooled_trials=len(used),
        pooled_ci95=Interval(low=lo, high=hi),
    )
    if used:
        b = tost_binomial(k, len(used), chance, delta)
        binom = Equivalence(
            method="binomial", chance=chance, delta=delta, stat_lower=b.stat_lower,
            stat_upper=b.stat_upper, p_lower=b.p_lower, p_upper=b.p_upper, df=None,
            equivalent=b.equivalent,
        )  # fmt: skip
    else:
        binom = Equivalence(
            method="binomial", chance=chance, delta=delta, stat_lower=None, stat_upper=None,
            p_lower=None, p_upper=None, df=None, equivalent=None,
        )  # fmt: skip

    conf_test = ConfidenceTest(
        mean=_f(conf.mean()) if n else None, sd=_sd(conf), n=n, t=None, df=None, p=None,
        below_neutral=None,
    )  # fmt: skip
    if n >= 2 and np.std(conf, ddof=1) > 0:
        tt = t_one_sample(float(conf.mean()), float(np.std(conf, ddof=1)), n, NEUTRAL)
        conf_test = conf_test.model_copy(
            update={"t": tt.t, "df": tt.df, "p": tt.p, "below_neutral": tt.t < 0 and tt.p < 0.05}
        )

    all_conf = np.array([t.confidence for t in used], dtype=float)
    right = np.array([t.confidence for t in used if t.correct], dtype=float)
    overall = _f(all_conf.mean()) if len(all_conf) else None
    cc = CorrectConfidence(
        mean=_f(right.mean()) if len(right) else None, sd=_sd(right), n=len(right),
        overall_mean=overall, t=None, p=None,
    )  # fmt: skip
    if len(right) >= 2 and np.std(right, ddof=1) > 0 and overall is not None:
        tt = t_one_sample(float(right.mean()), float(np.std(right, ddof=1)), len(right), overall)
        cc = cc.model_copy(update={"t": tt.t, "p": tt.p})

    corr = Correlation(r=None, p=None, n=n)
    if n >= 3 and np.std(acc) > 0 and np.std(conf) > 0:
        r, p = stats.pearsonr(acc, conf)
        corr = Correlation(r=_f(r), p=_f(p), n=n)

    per_char = []
    for it in key.items:
        ts = [t for t in used if t.item_id == it.item_id]
        kc = sum(t.correct for t in ts)
        lo, hi = wilson_interval(kc, len(ts))
        per_char.append(
            CharResult(
                char=it.char,
                item_id=it.item_id,
                n=len(ts),
                correct=kc,
                accuracy=kc / len(ts) if ts else None,
                ci95=Interval(low=lo, high=hi),
                mean_confidence=_f(np.mean([t.confidence for t in ts])) if ts else None,
            )
        )
    if bad_lines:
        notes.append(f"{bad_lines} unreadable line(s) in the answer files were skipped")
    return StudyAnalysis(
        study_id=key.study_id,
        n_items=n_items,
        n_participants=n,
        n_incomplete=len(parts) - n,
        bad_lines=bad_lines,
        accuracy=accuracy,
        tost=_equivalence_t(acc, chance, delta),
        tost_binomial=binom,
        confidence=conf_test,
        correct_confidence=cc,
        correlation=corr,
        per_char=per_char,
        participants=parts,
        demographics=_demographics(starts or [], who),
        notes=notes,
    )


def analyze(study_dir: Path) -> StudyAnalysis:
    """Read a study folder (questionnaire, key, answers) and analyze it."""
    study_dir = Path(study_dir)
    q = load_questionnaire(study_dir)
    key = load_key(study_dir)
    if key.study_id != q.study_id:
        raise StudyError(
            f"{study_dir}: the key is of study {key.study_id}, the questionnaire of {q.study_id}"
        )
    responses, bad_r = read_lines(study_dir / RESPONSES_FILE, StudyResponse)
    starts, bad_s = read_lines(study_dir / PARTICIPANTS_FILE, StudyStart)
    return analyze_responses(key, responses, starts, bad_r + bad_s)

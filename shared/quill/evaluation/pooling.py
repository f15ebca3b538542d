"""Pool the folds' measurements into the typed report (`results.Report`).

Trials are concatenated over folds (each fold's judge scored only letters it never saw);
accuracies also get a spread over splits, the honest uncertainty, as trials within a split
share a judge and the same few writers.
"""

from __future__ import annotations

import platform
from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
from scipy import stats

from quill.evaluation import diversity, judge, kinematics, legibility, model_fit, tost
from quill.evaluation.folds import EvalData, FoldData
from quill.evaluation.results import (
    CharReading,
    Comparison,
    DataSummary,
    Deformities,
    DiversityReport,
    Environment,
    FoldWriters,
    JudgeBrief,
    JudgeReport,
    KinematicCompare,
    KinematicsReport,
    LegibilityReport,
    ModelFit,
    Participants,
    Report,
    Spread,
    Sweep,
    Tost,
    TrialsSummary,
    targets,
)

if TYPE_CHECKING:
    from quill.evaluation.config import EvalConfig

__all__ = ["KinematicTables", "kinematics_summary", "pool"]


def _tost(t: tost.Tost) -> Tost:
    return Tost(**t.to_dict())


def trials_summary(folds: Sequence[FoldData], name: str, kind: str) -> TrialsSummary:
    """One judge's pooled trials on one comparison, with CIs, TOST and C2ST."""
    got = [f.judged[name][kind] for f in folds if kind in f.judged.get(name, {})]
    t = judge.concat([r.trials for r in got])
    k = int(t.correct.sum())
    c2 = np.array([r.c2st for r in got])
    per_fold = [r.trials.accuracy for r in got]
    return TrialsSummary(
        judge=kind,
        per_fold_accuracy=per_fold,
        fold_spread=spread(per_fold),
        trials=t.n,
        correct=k,
        accuracy=t.accuracy,
        wilson_95=tost.wilson_interval(k, t.n),
        clopper_pearson_95=tost.clopper_pearson(k, t.n),
        tost_binomial=_tost(tost.tost_binomial(k, t.n)) if t.n else None,
        c2st_accuracy=float(c2[:, 0].mean()),
        c2st_auc=float(c2[:, 1].mean()),
        c2st_auc_per_fold=c2[:, 1].tolist(),
    )


def _comparison(folds: Sequence[FoldData], name: str) -> Comparison:
    """Every judge on one comparison pooled over folds; the best of them (highest 5-choice
    accuracy) gives the comparison's own figures."""
    kinds = list(dict.fromkeys(k for f in folds for k in f.judged.get(name, {})))
    per = {k: trials_summary(folds, name, k) for k in kinds}
    best = max(per, key=lambda k: _order(per[k].accuracy))
    return Comparison(
        **dict(per[best]),
        best_judge=best,
        best_auc=max((v.c2st_auc for v in per.values()), key=_order),
        judges={
            k: JudgeBrief(accuracy=v.accuracy, c2st_auc=v.c2st_auc, trials=v.trials)
            for k, v in per.items()
        },
    )


def _order(v: float | None) -> float:
    """max() key equal to the value, with an undefined value (None, was NaN) ordered as NaN is:
    never greater, never smaller."""
    return float("nan") if v is None else v


def judge_summary(folds: Sequence[FoldData], cfg: EvalConfig) -> JudgeReport:
    """Per comparison: every judge pooled over folds and the best of them; virtual
    participants, per-character accuracy, ablations."""
    names = list(dict.fromkeys(n for f in folds for n in f.judged))
    comps = {name: _comparison(folds, name) for name in names}
    best = comps["natural"].best_judge
    nat = judge.concat([f.judged["natural"][best].trials for f in folds])
    acc = judge.participants(nat, cfg.n_participants, cfg.items_per_participant, cfg.seed)
    participants = None
    if len(acc) > 1:
        sd = float(acc.std(ddof=1))
        participants = Participants(
            n=len(acc),
            items=min(cfg.items_per_participant, len(np.unique(nat.chars))),
            mean=float(acc.mean()),
            sd=sd,
            tost_t=_tost(tost.tost_t(float(acc.mean()), sd, len(acc))),
        )
    return JudgeReport(
        natural=comps.pop("natural"),
        real_vs_real=comps.pop("real_vs_real"),
        replay=comps.pop("replay"),
        known_bad={k.removeprefix("known_bad_"): v for k, v in comps.items()},
        participants=participants,
        per_char={str(c): float(nat.correct[nat.chars == c].mean()) for c in np.unique(nat.chars)},
        ablation_auc={
            g: float(np.mean([f.ablation_auc[g] for f in folds])) for g in folds[0].ablation_auc
        },
    )


def spread(values: Sequence[float]) -> Spread:
    """Mean, SD and t-based 95% interval over splits: trials within a split share a judge and
    writers, so this is the honest uncertainty of the pooled accuracy."""
    v = np.asarray([x for x in values if np.isfinite(x)], dtype=float)
    if len(v) < 2:
        return Spread(n=len(v), mean=float(v.mean()) if len(v) else None)
    sd = float(v.std(ddof=1))
    half = float(stats.t.ppf(0.975, len(v) - 1)) * sd / np.sqrt(len(v))
    return Spread(
        n=len(v),
        mean=float(v.mean()),
        sd=sd,
        t_ci95=(float(v.mean() - half), float(v.mean() + half)),
    )


def halves_worst_decile_ratio(reading: legibility.Reading, seed: int = 0) -> float:
    """Worst-decile ratio of one seeded random half of `reading` to the other, per character
    (the calibration of `worst_decile_ratio`: no generator, only sampling noise)."""
    rng = np.random.default_rng(seed)
    half = np.zeros(len(reading.chars), dtype=bool)
    for c in np.unique(reading.chars):
        idx = rng.permutation(np.flatnonzero(reading.chars == c))
        half[idx[: len(idx) // 2]] = True
    a = legibility.Reading(reading.chars[half], reading.read[half]).per_char(True)
    b = legibility.Reading(reading.chars[~half], reading.read[~half]).per_char(True)
    return legibility.worst_decile({c: a[c] / b[c] for c in a if b.get(c)})


def legibility_summary(folds: Sequence[FoldData], recognizer_note: str) -> LegibilityReport:
    """Readings of the other-corpus recognizer, case-folded (the headline) and exact; per
    character and the worst decile of characters by synthesized / human accuracy."""
    real = legibility.concat([f.readings["real"] for f in folds])
    synth = legibility.concat([f.readings["synth"] for f in folds])
    pr, ps = real.per_char(True), synth.per_char(True)
    ratios = {c: ps[c] / pr[c] for c in ps if pr.get(c)}
    return LegibilityReport(
        recognizer=recognizer_note,
        real_accuracy=real.accuracy(),
        synth_accuracy=synth.accuracy(),
        ratio_exact_case=synth.accuracy() / max(real.accuracy(), 1e-12),
        real_accuracy_casefold=real.accuracy(True),
        synth_accuracy_casefold=synth.accuracy(True),
        ratio=synth.accuracy(True) / max(real.accuracy(True), 1e-12),
        worst_decile_ratio=legibility.worst_decile(ratios),
        real_worst_decile=legibility.worst_decile(pr),
        synth_worst_decile=legibility.worst_decile(ps),
        real_halves_worst_decile_ratio=halves_worst_decile_ratio(real),
        n_real=len(real.chars),
        n_synth=len(synth.chars),
        per_char={
            c: CharReading(real=pr.get(c), synth=ps.get(c), ratio=ratios.get(c))
            for c in sorted(set(pr) | set(ps))
        },
    )


def diversity_summary(folds: Sequence[FoldData]) -> DiversityReport:
    """k-NN precision/recall and spread averaged over characters and folds; the memorization
    share weighted by each fold's synthesized letters."""
    rows = [r for f in folds for r in f.diversity.values()]
    shares, thresholds = [], []
    for f in folds:
        if len(f.memo["d_real"]) and len(f.memo["d_synth"]):
            s, th = diversity.memorization_share(f.memo["d_synth"], f.memo["d_real"])
            shares.append((s, len(f.memo["d_synth"])))
            thresholds.append(th)
    n = sum(w for _, w in shares)

    def mean(k: str) -> float:
        return float(np.nanmean([r[k] for r in rows])) if rows else float("nan")

    d_real = np.concatenate([f.memo["d_real"] for f in folds])
    d_synth = np.concatenate([f.memo["d_synth"] for f in folds])
    return DiversityReport(
        precision=mean("precision"),
        recall=mean("recall"),
        spread_real=mean("spread_real"),
        spread_synth=mean("spread_synth"),
        spread_ratio=mean("spread_synth") / mean("spread_real") if rows else float("nan"),
        memorization_share=sum(s * w for s, w in shares) / n if n else float("nan"),
        memorization_threshold_per_fold=thresholds,
        nearest_train_median_real=float(np.median(d_real)) if len(d_real) else None,
        nearest_train_median_synth=float(np.median(d_synth)) if len(d_synth) else None,
        k=3,
        percentile=diversity.MEMORIZATION_PERCENTILE,
        n_chars=len(rows),
    )


def deform_summary(folds: Sequence[FoldData], amounts: Sequence[float]) -> dict[str, Sweep]:
    """Per kind: judge accuracy and legibility at each amount (0 = the same splits' natural
    letters), and their Spearman correlation with the amount."""
    swept = [f for f in folds if f.deform]
    out = {}
    for kind in swept[0].deform if swept else {}:
        rows = Sweep()
        for amount in amounts:
            if amount == 0:
                t = judge.concat([judge.best_judge(f.judged["natural"])[1].trials for f in swept])
                read = legibility.concat([f.readings["synth"] for f in swept])
            else:
                t = judge.concat([f.deform[kind][amount][0] for f in swept])
                read = legibility.concat([f.deform[kind][amount][1] for f in swept])
            rows.amount.append(float(amount))
            rows.judge5_accuracy.append(t.accuracy)
            rows.legibility.append(read.accuracy())
            rows.trials.append(t.n)
        rho = {
            "spearman_judge5_accuracy": _spearman(rows.amount, rows.judge5_accuracy),
            "spearman_legibility": _spearman(rows.amount, rows.legibility),
        }
        out[kind] = Sweep(**{**dict(rows), **rho})  # validated: NaN -> None
    return out


def _spearman(x: Sequence[float], y: Sequence[float]) -> float | None:
    rho = stats.spearmanr(x, y).statistic
    return float(rho) if np.isfinite(rho) else None


@dataclass(frozen=True)
class KinematicTables:
    """The kinematics section of the report and the per-stroke tables behind it (for the
    figure): metric -> values of the human and of the synthesized strokes."""

    report: KinematicsReport
    real: dict[str, np.ndarray]
    synth: dict[str, np.ndarray]


def kinematics_summary(folds: Sequence[FoldData], cfg: EvalConfig) -> KinematicTables:
    """Sigma-lognormal re-fit of kin_strokes strokes of each set, over all folds, compared."""
    extractor = kinematics.default_extractor()
    real = [p for f in folds for p in f.test]
    synth = [p for f in folds for p in f.synth]
    kr = kinematics.kinematics_table(real, cfg.kin_strokes, extractor, cfg.seed)
    ks = kinematics.kinematics_table(synth, cfg.kin_strokes, extractor, cfg.seed + 1)
    compare = {m: KinematicCompare(**v) for m, v in kinematics.compare(kr, ks).items()}
    return KinematicTables(KinematicsReport(refit=extractor is not None, compare=compare), kr, ks)


def _headline(j: JudgeReport, leg: LegibilityReport, div: DiversityReport) -> dict:
    return {
        "judge5_accuracy": j.natural.accuracy,
        "c2st_auc": j.natural.best_auc,
        "c2st_accuracy": j.natural.c2st_accuracy,
        "legibility_ratio": leg.ratio,
        "legibility_worst_decile_ratio": leg.worst_decile_ratio,
        "memorization_share": div.memorization_share,
        "recognizer_real_accuracy": leg.real_accuracy_casefold,
        "judge5_accuracy_replay": j.replay.accuracy,
        "judge5_accuracy_real_vs_real": j.real_vs_real.accuracy,
        **{f"judge5_accuracy_known_bad_{k}": v.accuracy for k, v in j.known_bad.items()},
    }


def pool(
    folds: Sequence[FoldData],
    data: EvalData,
    cfg: EvalConfig,
    kin: KinematicsReport,
    notes: list[str],
) -> Report:
    """The report (without figure keys and timings), pooled over the folds."""
    j = judge_summary(folds, cfg)
    leg = legibility_summary(folds, data.recognizer)
    div = diversity_summary(folds)
    fit = model_fit.summarize({k: v for f in folds for k, v in f.model_fit.items()})
    sweep = deform_summary(folds, cfg.deform_amounts)
    if not kin.refit:
        notes.append("quill.extraction is not available: no sigma-lognormal re-fit (SNR, K)")
    headline = _headline(j, leg, div)
    return Report(
        headline=headline,
        targets=targets(headline),
        config=cfg,
        data=DataSummary(
            n_instances=len(data.prepared),
            dropped_in_preparation=data.dropped,
            writers=sorted({p.writer for p in data.prepared}),
            chars=data.chars,
            vocabulary=sorted({p.char for p in data.prepared}),
            folds=[FoldWriters(train=f.train_writers, test=f.test_writers) for f in folds],
        ),
        judge=j,
        legibility=leg,
        diversity=div,
        kinematics=kin,
        model_fit=ModelFit.model_validate(fit),
        deformities=Deformities(kinds=list(sweep), sweep=sweep),
        notes=notes,
        environment=Environment(
            machine=platform.machine(),
            processor=platform.processor(),
            python=platform.python_version(),
        ),
    )

"""The whole human-likeness evaluation (algorithms.md §6), split by writer.

Each writer split ("fold") holds out test writers; the models are trained on the others and
every measure compares their synthesized letters with the test writers, whom the models never
saw. A 5-choice trial needs 4 human decoys from 4 *distinct* writers (decoys sharing a writer
share a style and lift the odd one out above chance), so a split tests at least 4 writers:
with UJI v1 (9 writers) and 3 splits, 5 training and 4 test writers per split, the test groups
rotating over a seeded order of the writers (each writer tested once or twice). With many
writers the splits are disjoint folds. Results are pooled over splits. Every judged set is a
trajectory prepared once (`generation` module): synthesized letters, and human letters
rendered from the model's input space.
"""

from __future__ import annotations

import platform
import time
from collections import defaultdict
from collections.abc import Callable, Iterator, Mapping, Sequence
from contextlib import contextmanager
from dataclasses import asdict, dataclass, field

import numpy as np
from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn
from scipy import stats
from threadpoolctl import threadpool_limits

from quill.evaluation import (
    diversity,
    figures,
    judge,
    kinematics,
    known_bad,
    legibility,
    model_fit,
    tost,
)
from quill.evaluation.features import feature_groups, feature_matrix, shape_matrix
from quill.evaluation.fold_models import train_folds
from quill.evaluation.generation import (
    SynthesizeFn,
    render_all,
    supports_deform,
    synthesize_prepared,
)
from quill.preprocessing import Prepared, prepare_all
from quill.samples import Sample
from quill.training import by_char

DEFORM_KINDS = (
    "proportion",
    "alignment",
    "curvature",
    "continuity",
    "slant",
    "placement",
    "size",
)
DEFORM_AMOUNTS = (0.0, 0.25, 0.5, 0.75, 1.0)
QUICK_CHARS = "abc"
N_CHARS = 20  # the paper's Turing-like test showed 20 characters
TARGETS = {
    "judge5_accuracy": ("<=", 0.30),
    "c2st_auc": ("<=", 0.65),
    "legibility_ratio": (">=", 0.95),
    "legibility_worst_decile_ratio": (">=", 0.85),
    "memorization_share": ("<=", 0.05),
    "recognizer_real_accuracy": (">=", 0.85),
    "judge5_accuracy_real_vs_real": ("<=", 0.26),
}
RESERVE_MIN_WRITERS = 12  # with this many writers, a share of them trains only the recognizer
RESERVE_SHARE = 1 / 3


@dataclass
class EvalConfig:
    """What to evaluate and how much of it; `quick()` is the smoke-test size."""

    chars: str | None = None  # None: n_chars letters of a-z, A-Z drawn with the seed
    n_chars: int = N_CHARS  # 0: every letter in the data
    kinematics: bool = True  # train as `quill train` does (sigma-lognormal per leaf)
    n_jobs: int = 2  # processes for training
    n_folds: int = 3  # writer splits
    min_test_writers: int = 4  # = the decoys of a 5-choice trial, each from its own writer
    max_folds: int | None = None  # run only the first few folds
    n_synth: int = 12  # synthesized letters per character and fold (= 5-choice trials)
    judges: tuple[str, ...] = judge.PANEL  # the headline is the best of them
    judge_folds: int | None = None  # cross-fitting folds over test writers (None: one per
    # writer, at most 5)
    calibrate: bool = True  # known-bad generators judged on the first fold (judge calibration)
    recognizer_per_char: int = 600  # recognizer training letters per character (seeded cap)
    judged_per_char: int = 40  # human letters per character and side a fold judges (seeded cap)
    deform_judged_per_char: int = 20  # held-out letters per character in the deformity sweep
    n_participants: int = 68  # virtual participants for the paper's t-based TOST
    items_per_participant: int = 20
    kin_strokes: int = 120  # strokes re-fitted per set (human, quill), over all folds
    deform_kinds: tuple[str, ...] = field(default_factory=lambda: default_deform_kinds())
    deform_amounts: tuple[float, ...] = DEFORM_AMOUNTS
    n_deform: int = 6  # per character, fold and amount
    deform_folds: int | None = 1  # folds the deformity sweep runs on (None: all)
    figures: bool = True
    seed: int = 0
    max_per_char: int | None = None  # cap instances per character (large sets such as UNIPEN)
    train_params: dict = field(default_factory=dict)  # passed to train_prepared

    @classmethod
    def quick(cls, **overrides) -> EvalConfig:
        """Smoke-test size: 3 characters, one split, 10 trees instead of 30."""
        base = dict(
            train_params={"n_estimators": 10},
            chars=QUICK_CHARS,
            max_folds=1,
            n_synth=8,
            n_participants=30,
            kin_strokes=12,
            deform_amounts=(0.0, 0.5, 1.0),
            n_deform=4,
            recognizer_per_char=120,
        )
        return cls(**{**base, **overrides})


@dataclass(frozen=True)
class Evaluation:
    """report.json content and named PNG figures."""

    result: dict
    figures: dict[str, bytes]


@dataclass
class FoldData:
    """Everything one writer fold contributes before pooling."""

    index: int
    train_writers: list[str]
    test_writers: list[str]
    judged: dict[str, dict[str, judge.JudgeResult]] = field(default_factory=dict)
    ablation_auc: dict[str, float] = field(default_factory=dict)
    readings: dict[str, legibility.Reading] = field(default_factory=dict)
    diversity: dict[str, dict[str, float]] = field(default_factory=dict)
    memo: dict[str, np.ndarray] = field(default_factory=dict)
    model_fit: dict[str, dict[str, float]] = field(default_factory=dict)
    deform: dict[str, dict[float, tuple[judge.Trials, legibility.Reading]]] = field(
        default_factory=dict
    )
    test: list[Prepared] = field(default_factory=list)
    synth: list[Prepared] = field(default_factory=list)


class Stages:
    """A rich progress bar over the evaluation's steps, with wall time per stage."""

    def __init__(self, total: int, enabled: bool) -> None:
        cols = [TextColumn("{task.description}"), BarColumn(), TimeElapsedColumn()]
        self.bar = Progress(*cols, disable=not enabled, transient=True)
        self.task = self.bar.add_task("evaluating", total=total)
        self.timings: dict[str, float] = defaultdict(float)

    @contextmanager
    def step(self, name: str, label: str = "") -> Iterator[None]:
        self.bar.update(self.task, description=f"{name} {label}".strip())
        t0 = time.perf_counter()
        try:
            yield
        finally:
            self.timings[name] += time.perf_counter() - t0
            self.bar.advance(self.task)


def writer_folds(
    writers: Sequence[str], n_folds: int = 3, min_test: int = 4, random_state: int | None = 0
) -> list[tuple[list[str], list[str]]]:
    """(train, test) writer lists of n_folds splits over a seeded order of the writers.

    Split k tests the next n_test writers of that order, wrapping around, with
    n_test = max(min_test, round(n / n_folds)) but at least 2 writers left to train on: disjoint
    folds when there are enough writers, rotating overlapping test groups otherwise.
    """
    uniq = np.array(sorted(set(writers)))
    n = len(uniq)
    if n < 3:
        raise ValueError(f"a writer split needs at least 3 writers, the data has {n}")
    n_test = int(min(n - 2, max(min_test, round(n / n_folds))))
    order = uniq[np.random.default_rng(random_state).permutation(n)].tolist()
    out = []
    for k in range(n_folds):
        test = sorted({order[(k * n_test + i) % n] for i in range(n_test)})
        out.append((sorted(set(order) - set(test)), test))
    return out


def _cap_per_char(
    items: Sequence[Prepared], limit: int | None, rng: np.random.Generator
) -> list[Prepared]:
    """At most `limit` items of each character (seeded), grouped by character."""
    return [p for g in by_char(items).values() for p in _cap(g, limit, rng)]


def _cap(items: list[Prepared], limit: int | None, rng: np.random.Generator) -> list[Prepared]:
    if limit is None or len(items) <= limit:
        return items
    return [items[i] for i in sorted(rng.choice(len(items), limit, replace=False))]


def _panel(
    real: Sequence[Prepared],
    synth: Sequence[Prepared],
    cfg: EvalConfig,
    seed: int,
    judges: Sequence[str] | None = None,
    **kwargs,
) -> dict[str, judge.JudgeResult]:
    """Every judge of the panel (or `judges`) on real against synth, cross-fitted."""
    return judge.judge_panel(
        real, synth, seed, cfg.judge_folds, judges=tuple(judges or cfg.judges), **kwargs
    )


def nearest_writers(items: Sequence[Prepared], pool: Sequence[Prepared]) -> list[str]:
    """For every letter the writer of its nearest letter of the same character in `pool`
    (shape distance): the training writer a synthesized letter most resembles."""
    out = [""] * len(items)
    for c in {p.char for p in items}:
        mine = [i for i, p in enumerate(items) if p.char == c]
        theirs = [p for p in pool if p.char == c]
        if not theirs:
            continue
        A, B = shape_matrix([items[i] for i in mine]), shape_matrix(theirs)
        near = ((A[:, None, :] - B[None, :, :]) ** 2).sum(-1).argmin(axis=1)
        for i, k in zip(mine, near, strict=True):
            out[i] = theirs[k].writer
    return out


def _fold_judges(fd: FoldData, test, synth, replay, train_p, cfg: EvalConfig, seed: int):
    """The natural test and its references: real vs real, replay, known-bad generators.

    The training writers' own letters are extra real rows of every judge (never scored): a
    judge that knows only the few test writers as 'real' finds any new writer a little less
    real. Synthesized letters are grouped by the training writer they resemble most (and
    known-bad ones by their source writer), so that writer's real rows leave a judge's
    training together with them: its style cannot vouch for letters made from it."""
    X = (feature_matrix(test), feature_matrix(synth))
    X_extra = feature_matrix(replay)
    resembles = nearest_writers(synth, replay)
    fd.judged["natural"] = _panel(
        test,
        synth,
        cfg,
        seed,
        X=X,
        synth_groups=resembles,
        extra_real=replay,
        X_extra=X_extra,
    )
    best, _ = judge.best_judge(fd.judged["natural"])
    writers = sorted({p.writer for p in replay})
    side = set(writers[: max(1, len(writers) // 2 + 1)])
    fake = [p for p in replay if p.writer in side]
    fd.judged["real_vs_real"] = _panel(
        test,
        fake,
        cfg,
        seed,
        synth_groups=[p.writer for p in fake],
        extra_real=[p for p in replay if p.writer not in side],
    )
    fd.judged["replay"] = _panel(test, replay, cfg, seed, judges=(best,))
    if cfg.calibrate and fd.index == 0:
        rng = np.random.default_rng(seed)
        for name in CALIBRATION:
            made = known_bad.GENERATORS[name](train_p, rng)
            fd.judged[f"known_bad_{name}"] = _panel(
                test,
                made,
                cfg,
                seed,
                synth_groups=known_bad.source_writers(made),
                extra_real=replay,
                X_extra=X_extra,
            )
    for name, cols in feature_groups().items():
        res = _panel(
            test,
            synth,
            cfg,
            seed,
            judges=(best,),
            X=X,
            columns=cols,
            synth_groups=resembles,
            extra_real=replay,
            X_extra=X_extra,
        )
        fd.ablation_auc[name] = res[best].c2st[1]


CALIBRATION = ("smoothed", "blend", "displaced", "narrow", "constant_speed")


def _fold_diversity(fd: FoldData, test, synth, train_chars) -> None:
    """Per-character k-NN precision/recall and spread; nearest-training distances."""
    d_real, d_synth = [], []
    for c in sorted({p.char for p in synth}):
        R = shape_matrix([p for p in test if p.char == c])
        G = shape_matrix([p for p in synth if p.char == c])
        T = shape_matrix([p for p in train_chars if p.char == c])
        if len(R) < 2 or len(G) < 2 or len(T) == 0:
            continue
        prec, rec = diversity.precision_recall(R, G)
        fd.diversity[c] = {
            "precision": prec,
            "recall": rec,
            "spread_real": diversity.mean_pairwise(R),
            "spread_synth": diversity.mean_pairwise(G),
        }
        d_real.append(diversity.nearest(R, T))
        d_synth.append(diversity.nearest(G, T))
    fd.memo = {
        "d_real": np.concatenate(d_real) if d_real else np.array([]),
        "d_synth": np.concatenate(d_synth) if d_synth else np.array([]),
    }


def _fold_model_fit(fd: FoldData, models, train_p, test_p, cfg: EvalConfig) -> None:
    train_c, test_c = by_char(train_p), by_char(test_p)
    for c, model in models.items():
        res = model_fit.compare_estimators(
            train_c.get(c, []), test_c.get(c, []), model, random_state=cfg.seed
        )
        if res:
            fd.model_fit[f"{c}@{fd.index}"] = res


def _fold_deform(fd, models, test, recognizer, cfg, kinds, synthesize, seed) -> None:
    """Each kind and amount, judged by the natural letters' best judge of this fold against at
    most deform_judged_per_char held-out letters per character (a spotting rate needs fewer)."""
    best, _ = judge.best_judge(fd.judged["natural"])
    rng = np.random.default_rng(seed)
    test = _cap_per_char(test, cfg.deform_judged_per_char, rng)
    for kind in kinds:
        fd.deform[kind] = {}
        for amount in cfg.deform_amounts:
            if amount == 0:
                continue
            synth = synthesize_prepared(
                models, cfg.n_deform, seed + int(1000 * amount), {kind: amount}, synthesize
            )
            trials = _panel(test, synth, cfg, seed, judges=(best,))[best].trials
            fd.deform[kind][amount] = (trials, legibility.read(recognizer, synth))


def _fold_sets(fd: FoldData, data: dict, cfg: EvalConfig) -> dict[str, list[Prepared]]:
    """The fold's instances of the evaluated characters: prepared once and rendered; the
    judged human sets capped at judged_per_char per character (seeded per fold)."""
    tr_w, te_w = set(fd.train_writers), set(fd.test_writers)
    prep, rend = data["prepared"], data["rendered"]
    sel = [i for i, p in enumerate(prep) if p.char in data["chars"]]
    rng = np.random.default_rng(cfg.seed + 7 * fd.index)

    n = cfg.judged_per_char
    return {
        "train_p": [prep[i] for i in sel if prep[i].writer in tr_w],
        "test_p": [prep[i] for i in sel if prep[i].writer in te_w],
        "test": _cap_per_char([rend[i] for i in sel if rend[i].writer in te_w], n, rng),
        "replay": _cap_per_char([rend[i] for i in sel if rend[i].writer in tr_w], n, rng),
    }


def _run_fold(
    fd: FoldData,
    data: dict,
    models: dict,
    cfg: EvalConfig,
    stages: Stages,
    synthesize: SynthesizeFn | None,
    deform_kinds: list[str],
    recognizer: legibility.Recognizer,
) -> None:
    """Measure the fold's models against its test writers."""
    sets, seed = _fold_sets(fd, data, cfg), cfg.seed + 1000 * fd.index
    label = f"(fold {fd.index + 1})"
    with stages.step("synthesize", label):
        synth = synthesize_prepared(models, cfg.n_synth, seed, None, synthesize)
    test = sets["test"]
    fd.test, fd.synth = test, synth
    with stages.step("judge", label):
        _fold_judges(fd, test, synth, sets["replay"], sets["train_p"], cfg, seed)
    with stages.step("legibility", label):
        fd.readings["real"] = legibility.read(recognizer, test)
        fd.readings["synth"] = legibility.read(recognizer, synth)
    with stages.step("diversity", label):
        _fold_diversity(fd, test, synth, sets["replay"])
    with stages.step("model_fit", label):
        _fold_model_fit(fd, models, sets["train_p"], sets["test_p"], cfg)
    if deform_kinds and (cfg.deform_folds is None or fd.index < cfg.deform_folds):
        with stages.step("deformities", label):
            _fold_deform(fd, models, test, recognizer, cfg, deform_kinds, synthesize, seed)


def _train(folds: Sequence[FoldData], data: dict, cfg: EvalConfig, stages: Stages):
    """Models of every (fold, character), trained in parallel; failures become notes."""
    jobs = []
    for fd in folds:
        train_p = _fold_sets(fd, data, cfg)["train_p"]
        groups = by_char(train_p)
        jobs += [(fd.index, c, groups[c]) for c in data["chars"] if c in groups]
    params = {"kinematics": cfg.kinematics, **cfg.train_params}
    with stages.step("train", f"({len(jobs)} models, {cfg.n_jobs} processes)"):
        models, failed = train_folds(
            jobs, params, cfg.n_jobs, lambda f, c: stages.bar.advance(stages.task)
        )
    return models, failed


# ---------------------------------------------------------------------------------- pooling


def _trials_summary(folds: Sequence[FoldData], name: str, kind: str) -> dict:
    """One judge's pooled trials on one comparison, with CIs, TOST and C2ST."""
    got = [f.judged[name][kind] for f in folds if kind in f.judged.get(name, {})]
    t = judge.concat([r.trials for r in got])
    k = int(t.correct.sum())
    c2 = np.array([r.c2st for r in got])
    per_fold = [r.trials.accuracy for r in got]
    return {
        "judge": kind,
        "per_fold_accuracy": per_fold,
        "fold_spread": _spread(per_fold),
        "trials": t.n,
        "correct": k,
        "accuracy": t.accuracy,
        "wilson_95": tost.wilson_interval(k, t.n),
        "clopper_pearson_95": tost.clopper_pearson(k, t.n),
        "tost_binomial": tost.tost_binomial(k, t.n).to_dict() if t.n else None,
        "c2st_accuracy": float(c2[:, 0].mean()),
        "c2st_auc": float(c2[:, 1].mean()),
        "c2st_auc_per_fold": c2[:, 1].tolist(),
    }


def _judge_summary(folds: Sequence[FoldData], cfg: EvalConfig) -> dict:
    """Per comparison: every judge pooled over folds, and the best of them (highest 5-choice
    accuracy) as the comparison's own figures; virtual participants, ablations."""
    out: dict = {}
    names = list(dict.fromkeys(n for f in folds for n in f.judged))
    for name in names:
        kinds = list(dict.fromkeys(k for f in folds for k in f.judged.get(name, {})))
        per = {k: _trials_summary(folds, name, k) for k in kinds}
        best = max(per, key=lambda k: per[k]["accuracy"])
        out[name] = {
            **per[best],
            "best_judge": best,
            "best_auc": max(v["c2st_auc"] for v in per.values()),
            "judges": {
                k: {"accuracy": v["accuracy"], "c2st_auc": v["c2st_auc"], "trials": v["trials"]}
                for k, v in per.items()
            },
        }
    best = out["natural"]["best_judge"]
    nat = judge.concat([f.judged["natural"][best].trials for f in folds])
    acc = judge.participants(nat, cfg.n_participants, cfg.items_per_participant, cfg.seed)
    if len(acc) > 1:
        sd = float(acc.std(ddof=1))
        out["participants"] = {
            "n": len(acc),
            "items": min(cfg.items_per_participant, len(np.unique(nat.chars))),
            "mean": float(acc.mean()),
            "sd": sd,
            "tost_t": tost.tost_t(float(acc.mean()), sd, len(acc)).to_dict(),
        }
    out["per_char"] = {
        str(c): float(nat.correct[nat.chars == c].mean()) for c in np.unique(nat.chars)
    }
    out["ablation_auc"] = {
        g: float(np.mean([f.ablation_auc[g] for f in folds])) for g in folds[0].ablation_auc
    }
    return out


def _spread(values: Sequence[float]) -> dict:
    """Mean, SD and t-based 95% interval over splits: trials within a split share a judge and
    writers, so this is the honest uncertainty of the pooled accuracy."""
    v = np.asarray([x for x in values if np.isfinite(x)], dtype=float)
    if len(v) < 2:
        return {"n": len(v), "mean": float(v.mean()) if len(v) else None}
    sd = float(v.std(ddof=1))
    half = float(stats.t.ppf(0.975, len(v) - 1)) * sd / np.sqrt(len(v))
    return {
        "n": len(v),
        "mean": float(v.mean()),
        "sd": sd,
        "t_ci95": (float(v.mean() - half), float(v.mean() + half)),
    }


def _legibility_summary(folds: Sequence[FoldData], recognizer_note: str) -> dict:
    """Readings of the other-corpus recognizer, case-folded (the headline) and exact; per
    character and the worst decile of characters by synthesized / human accuracy."""
    real = legibility.concat([f.readings["real"] for f in folds])
    synth = legibility.concat([f.readings["synth"] for f in folds])
    pr, ps = real.per_char(True), synth.per_char(True)
    ratios = {c: ps[c] / pr[c] for c in ps if pr.get(c)}
    return {
        "recognizer": recognizer_note,
        "real_accuracy": real.accuracy(),
        "synth_accuracy": synth.accuracy(),
        "ratio_exact_case": synth.accuracy() / max(real.accuracy(), 1e-12),
        "real_accuracy_casefold": real.accuracy(True),
        "synth_accuracy_casefold": synth.accuracy(True),
        "ratio": synth.accuracy(True) / max(real.accuracy(True), 1e-12),
        "worst_decile_ratio": legibility.worst_decile(ratios),
        "real_worst_decile": legibility.worst_decile(pr),
        "synth_worst_decile": legibility.worst_decile(ps),
        "n_real": len(real.chars),
        "n_synth": len(synth.chars),
        "per_char": {
            c: {"real": pr.get(c), "synth": ps.get(c), "ratio": ratios.get(c)}
            for c in sorted(set(pr) | set(ps))
        },
    }


def _diversity_summary(folds: Sequence[FoldData]) -> dict:
    rows = [r for f in folds for r in f.diversity.values()]
    shares, thresholds = [], []
    for f in folds:
        if len(f.memo["d_real"]) and len(f.memo["d_synth"]):
            s, th = diversity.memorization_share(f.memo["d_synth"], f.memo["d_real"])
            shares.append((s, len(f.memo["d_synth"])))
            thresholds.append(th)
    n = sum(w for _, w in shares)
    mean = lambda k: float(np.nanmean([r[k] for r in rows])) if rows else float("nan")  # noqa: E731
    d_real = np.concatenate([f.memo["d_real"] for f in folds])
    d_synth = np.concatenate([f.memo["d_synth"] for f in folds])
    return {
        "precision": mean("precision"),
        "recall": mean("recall"),
        "spread_real": mean("spread_real"),
        "spread_synth": mean("spread_synth"),
        "spread_ratio": mean("spread_synth") / mean("spread_real") if rows else float("nan"),
        "memorization_share": sum(s * w for s, w in shares) / n if n else float("nan"),
        "memorization_threshold_per_fold": thresholds,
        "nearest_train_median_real": float(np.median(d_real)) if len(d_real) else None,
        "nearest_train_median_synth": float(np.median(d_synth)) if len(d_synth) else None,
        "k": 3,
        "percentile": diversity.MEMORIZATION_PERCENTILE,
        "n_chars": len(rows),
    }


def _deform_summary(folds: Sequence[FoldData], cfg: EvalConfig) -> dict:
    """Per kind: judge accuracy and legibility at each amount (0 = the same splits' natural
    letters), and their Spearman correlation with the amount."""
    swept = [f for f in folds if f.deform]
    out = {}
    for kind in swept[0].deform if swept else {}:
        rows: dict = {"amount": [], "judge5_accuracy": [], "legibility": [], "trials": []}
        for amount in cfg.deform_amounts:
            if amount == 0:
                t = judge.concat([judge.best_judge(f.judged["natural"])[1].trials for f in swept])
                read = legibility.concat([f.readings["synth"] for f in swept])
            else:
                t = judge.concat([f.deform[kind][amount][0] for f in swept])
                read = legibility.concat([f.deform[kind][amount][1] for f in swept])
            rows["amount"].append(float(amount))
            rows["judge5_accuracy"].append(t.accuracy)
            rows["legibility"].append(read.accuracy())
            rows["trials"].append(t.n)
        for key in ("judge5_accuracy", "legibility"):
            rho = stats.spearmanr(rows["amount"], rows[key]).statistic
            rows[f"spearman_{key}"] = float(rho) if np.isfinite(rho) else None
        out[kind] = rows
    return out


def _kinematics_summary(folds, cfg: EvalConfig) -> tuple[dict, dict, dict]:
    extractor = kinematics.default_extractor()
    real = [p for f in folds for p in f.test]
    synth = [p for f in folds for p in f.synth]
    kr = kinematics.kinematics_table(real, cfg.kin_strokes, extractor, cfg.seed)
    ks = kinematics.kinematics_table(synth, cfg.kin_strokes, extractor, cfg.seed + 1)
    out = {"refit": extractor is not None, "compare": kinematics.compare(kr, ks)}
    return out, kr, ks


def _targets(headline: Mapping[str, float]) -> dict:
    out = {}
    for k, (op, bound) in TARGETS.items():
        v = headline.get(k)
        met = (
            None if v is None or not np.isfinite(v) else (v <= bound if op == "<=" else v >= bound)
        )
        out[k] = {"value": v, "target": f"{op} {bound}", "met": met}
    return out


# ---------------------------------------------------------------------------------- figures


def _figures(folds: Sequence[FoldData], result: dict, kin: tuple, cfg: EvalConfig) -> dict:
    figs: dict[str, bytes] = {}
    rng = np.random.default_rng(cfg.seed)
    keys = {}
    f0 = folds[0]
    for c in result["data"]["chars"]:
        real = [p for p in f0.test if p.char == c]
        synth = [p for p in f0.synth if p.char == c]
        if not real or not synth:
            continue
        real = [real[i] for i in rng.permutation(len(real))]
        un, lab, key = figures.char_grids(c, real, synth, rng)
        figs[f"grid_{_safe(c)}_unlabelled"], figs[f"grid_{_safe(c)}_labelled"] = un, lab
        keys[c] = key
    result["figures_answer_key"] = keys
    s_r, s_s = f0.judged["natural"][result["judge"]["natural"]["best_judge"]].scores
    figs["judge_scores"] = figures.score_histogram(s_r, s_s)
    figs["blind_grid"], result["blind_grid_key"] = figures.blind_grid(
        f0.test, f0.synth, result["data"]["chars"], rng
    )
    per = result["legibility"]["per_char"]
    labels = sorted(per)
    figs["legibility_per_char"] = figures.bars(
        {
            "human (held-out)": [per[c]["real"] or 0 for c in labels],
            "quill": [per[c]["synth"] or 0 for c in labels],
        },
        labels,
        "other-corpus recognizer, case-folded accuracy per character",
        "accuracy",
        (0, 1),
    )
    abl = result["judge"]["ablation_auc"]
    figs["judge_ablation"] = figures.bars(
        {"C2ST AUC": list(abl.values())},
        list(abl),
        "judge on one feature group",
        "AUC",
        (0, 1),
        0.5,
    )
    _, kr, ks = kin
    shown = [m for m in kinematics.METRICS if m != "fit_ok"]
    figs["kinematics"] = figures.histograms(kr, ks, shown)
    if result["deformities"].get("sweep"):
        figs["deformities"] = figures.deformity_curves(result["deformities"]["sweep"])
    return figs


def _safe(c: str) -> str:
    return c if c.islower() or c.isdigit() else f"U{c}" if c.isupper() else f"x{ord(c):x}"


# ---------------------------------------------------------------------------------- driver


def _load(samples: Sequence[Sample], cfg: EvalConfig) -> dict:
    """Prepared and rendered instances of every symbol; the characters to evaluate."""
    rng = np.random.default_rng(cfg.seed)
    prepared, dropped = prepare_all(samples)
    groups = {c: _cap(g, cfg.max_per_char, rng) for c, g in by_char(prepared).items()}
    prepared = [p for g in groups.values() for p in g]
    if cfg.chars:
        chars = [c for c in dict.fromkeys(cfg.chars) if c in groups]
    else:
        letters = [c for c in groups if c.isascii() and c.isalpha()]
        if 0 < cfg.n_chars < len(letters):
            pick = np.random.default_rng(cfg.seed).choice(len(letters), cfg.n_chars, replace=False)
            letters = [letters[i] for i in sorted(pick)]
        chars = letters
    if not chars:
        raise ValueError(f"none of the characters {cfg.chars!r} is in the data")
    return {
        "prepared": prepared,
        "rendered": render_all(prepared),
        "chars": chars,
        "dropped": dropped,
    }


def reserve_writers(samples: Sequence[Sample], cfg: EvalConfig) -> set[str]:
    """Writers kept out of every fold to train the recognizer only (a seeded RESERVE_SHARE of
    them), when the data has at least RESERVE_MIN_WRITERS; else none."""
    writers = sorted({s.writer for s in samples})
    if len(writers) < RESERVE_MIN_WRITERS:
        return set()
    rng = np.random.default_rng(cfg.seed + 17)
    n = int(round(RESERVE_SHARE * len(writers)))
    return {writers[i] for i in rng.choice(len(writers), n, replace=False)}


def recognizer_training(
    other: Sequence[Sample], reserved: Sequence[Sample], cfg: EvalConfig
) -> tuple[list[Prepared], str]:
    """Rendered letters (a-z, A-Z) the recognizer learns from, none of a writer the models or
    the judges see: another corpus and/or reserved writers of this one; and a note saying so."""
    pool = [s for s in [*other, *reserved] if s.char in legibility.LETTERS]
    if not pool:
        raise ValueError(
            "legibility needs a recognizer that never saw the evaluated writers: give "
            "--recognizer-data PATH (another corpus, e.g. UNIPEN for UJI), or evaluate data "
            f"with at least {RESERVE_MIN_WRITERS} writers so that some train it alone"
        )
    prepared, _ = prepare_all(pool)
    rng = np.random.default_rng(cfg.seed + 29)
    items = _cap_per_char(prepared, cfg.recognizer_per_char, rng)
    sources = sorted({s.source for s in other})
    parts = [f"{', '.join(sources)} ({len({s.writer for s in other})} writers)"] if other else []
    if reserved:
        parts.append(f"{len({s.writer for s in reserved})} reserved writers of the evaluated data")
    return render_all(items), f"trained on {' and '.join(parts)}, {len(items)} letters"


def _deform_kinds(models: Mapping, cfg: EvalConfig, synthesize, notes: list[str]) -> list[str]:
    """The deformity kinds `synthesize` accepts, checked by calling it once per kind."""
    if not cfg.deform_kinds or not models:
        return []
    model = next(iter(models.values()))
    kinds, why = [], {}
    for kind in cfg.deform_kinds:
        err = supports_deform(model, kind, synthesize)
        if err is None:
            kinds.append(kind)
        else:
            why[kind] = err
    if why:
        msgs = sorted(set(why.values()))
        notes.append(
            f"deformity sweep skipped for {', '.join(why)}: synthesize(..., deform=...) "
            f"refused ({'; '.join(msgs)})"
        )
    return kinds


def default_deform_kinds() -> tuple[str, ...]:
    """quill.deformities.KINDS when that module exists, else DEFORM_KINDS."""
    try:
        from quill.deformities import KINDS
    except ImportError:
        return DEFORM_KINDS
    return tuple(KINDS)


def evaluate(
    samples: Sequence[Sample],
    config: EvalConfig | None = None,
    synthesize: SynthesizeFn | None = None,
    progress: bool = True,
    recognizer_samples: Sequence[Sample] = (),
) -> Evaluation:
    """Run every measure on `samples` (see the module docstring) and return the report.

    recognizer_samples: letters of another corpus for the legibility recognizer (it never
    learns from the evaluated writers; with many writers a reserved share adds to it)."""
    cfg = config or EvalConfig()
    t_start = time.perf_counter()
    notes: list[str] = []
    with threadpool_limits(limits=1):
        reserved = reserve_writers(samples, cfg)
        rec_items, rec_note = recognizer_training(
            recognizer_samples, [s for s in samples if s.writer in reserved], cfg
        )
        samples = [s for s in samples if s.writer not in reserved]
        data = _load(samples, cfg)
        data["recognizer"] = rec_note
        folds_w = writer_folds(
            [p.writer for p in data["prepared"]], cfg.n_folds, cfg.min_test_writers, cfg.seed
        )
        if min(len(te) for _, te in folds_w) < judge.N_DECOYS:
            notes.append(
                f"fewer than {judge.N_DECOYS} test writers: 5-choice decoys share writers, "
                "which lifts the judge's accuracy above the 0.2 chance level"
            )
        folds_w = folds_w[: cfg.max_folds] if cfg.max_folds else folds_w
        folds = [FoldData(k, tr, te) for k, (tr, te) in enumerate(folds_w)]
        n_deform = sum(1 for f in folds if cfg.deform_kinds and (cfg.deform_folds or 99) > f.index)
        total = len(folds) * (len(data["chars"]) + 5) + n_deform + 4
        stages = Stages(total, progress)
        with stages.bar:
            with stages.step("recognizer", f"({len(rec_items)} letters)"):
                recognizer = legibility.fit_recognizer(rec_items, cfg.seed)
            models, failed = _train(folds, data, cfg, stages)
            if failed:
                notes.append(f"not fitted (too few instances): {failed}")
            kinds = _deform_kinds(models.get(0, {}), cfg, synthesize, notes)
            for fd in folds:
                _run_fold(fd, data, models[fd.index], cfg, stages, synthesize, kinds, recognizer)
            with stages.step("kinematics", "(sigma-lognormal re-fit)"):
                kin = _kinematics_summary(folds, cfg)
            result = _pool(folds, data, cfg, kin[0], notes)
            with stages.step("figures"):
                figs = _figures(folds, result, kin, cfg) if cfg.figures else {}
            stages.bar.advance(stages.task)
    result["timings_s"] = {k: round(v, 2) for k, v in stages.timings.items()}
    result["timings_s"]["total"] = round(time.perf_counter() - t_start, 2)
    return Evaluation(result, figs)


def _pool(folds, data, cfg: EvalConfig, kin: dict, notes: list[str]) -> dict:
    """The report.json document (without timings)."""
    j = _judge_summary(folds, cfg)
    leg = _legibility_summary(folds, data["recognizer"])
    div = _diversity_summary(folds)
    fit = model_fit.summarize({k: v for f in folds for k, v in f.model_fit.items()})
    sweep = _deform_summary(folds, cfg)
    if not kin["refit"]:
        notes.append("quill.extraction is not available: no sigma-lognormal re-fit (SNR, K)")
    headline = {
        "judge5_accuracy": j["natural"]["accuracy"],
        "c2st_auc": j["natural"]["best_auc"],
        "c2st_accuracy": j["natural"]["c2st_accuracy"],
        "legibility_ratio": leg["ratio"],
        "legibility_worst_decile_ratio": leg["worst_decile_ratio"],
        "memorization_share": div["memorization_share"],
        "recognizer_real_accuracy": leg["real_accuracy_casefold"],
        "judge5_accuracy_replay": j["replay"]["accuracy"],
        "judge5_accuracy_real_vs_real": j["real_vs_real"]["accuracy"],
        **{
            f"judge5_accuracy_{k}": v["accuracy"]
            for k, v in j.items()
            if k.startswith("known_bad_")
        },
    }
    writers = sorted({p.writer for p in data["prepared"]})
    return {
        "headline": headline,
        "targets": _targets(headline),
        "config": asdict(cfg),
        "data": {
            "n_instances": len(data["prepared"]),
            "dropped_in_preparation": data["dropped"],
            "writers": writers,
            "chars": data["chars"],
            "vocabulary": sorted({p.char for p in data["prepared"]}),
            "folds": [{"train": f.train_writers, "test": f.test_writers} for f in folds],
        },
        "judge": j,
        "legibility": leg,
        "diversity": div,
        "kinematics": kin,
        "model_fit": fit,
        "deformities": {"kinds": list(sweep), "sweep": sweep},
        "notes": notes,
        "environment": {
            "machine": platform.machine(),
            "processor": platform.processor(),
            "python": platform.python_version(),
        },
    }


def other_corpus(
    samples: Sequence[Sample], paths: Sequence[str] | None, load: Callable
) -> list[Sample]:
    """Samples of `paths` (None: the configured default data) from sources other than those of
    `samples`: for UJI letters, UNIPEN's, and the other way round."""
    from quill.datasets import default_data_paths

    own = {s.source for s in samples}
    found = paths if paths is not None else [str(p) for p in default_data_paths()]
    if not found:
        return []
    return [s for s in load(found).samples if s.source not in own]


def run(
    paths: Sequence[str] | None,
    out_dir: str | None,
    config: EvalConfig | None = None,
    synthesize: SynthesizeFn | None = None,
    progress: bool = True,
    load: Callable | None = None,
    recognizer_paths: Sequence[str] | None = None,
) -> Evaluation:
    """Load data, evaluate, and write report.json, report.html and figures/ into out_dir.

    The legibility recognizer learns from recognizer_paths (None: the other corpora among the
    configured default data) plus, with many writers, a reserved share of the evaluated ones."""
    from quill.datasets import load_paths
    from quill.evaluation import report

    load = load or load_paths
    samples = load(paths).samples
    other = other_corpus(samples, recognizer_paths, load)
    ev = evaluate(samples, config, synthesize, progress, recognizer_samples=other)
    if out_dir:
        report.write(ev, out_dir)
    return ev

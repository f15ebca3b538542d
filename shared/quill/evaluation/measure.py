"""Measure one writer fold: its models' letters against its test writers, whom they never saw.

Every judged set is a trajectory prepared once (`generation` module): synthesized letters, and
human letters rendered from the model's input space. Each function fills its part of the
fold's `FoldData`; `pooling` pools them over folds.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import TYPE_CHECKING

import numpy as np
from joblib import Parallel, delayed, parallel_config

from quill.blas import one_blas_thread
from quill.evaluation import diversity, judge, known_bad, legibility, model_fit
from quill.evaluation.features import (
    feature_groups,
    feature_matrices,
    feature_matrix,
    shape_matrix,
)
from quill.evaluation.folds import FoldData, cap_per_char_index, nearest_writers
from quill.evaluation.generation import SynthesizeFn, synthesize_prepared
from quill.preprocessing import Prepared
from quill.training import by_char

if TYPE_CHECKING:
    from quill.character_model import CharacterModel
    from quill.evaluation.config import EvalConfig

__all__ = [
    "CALIBRATION",
    "comparison",
    "fold_deform",
    "fold_diversity",
    "fold_judges",
    "fold_legibility",
    "fold_model_fit",
    "panel",
]

CALIBRATION = ("smoothed", "blend", "displaced", "narrow", "constant_speed")


def comparison(
    real: Sequence[Prepared],
    synth: Sequence[Prepared],
    cfg: EvalConfig,
    seed: int,
    judges: Sequence[str] | None = None,
    **kwargs,
) -> judge.Comparison:
    """Every judge of the panel (or `judges`) on real against synth (`judge.Comparison`)."""
    return judge.Comparison(
        real, synth, seed, cfg.judge_folds, judges=tuple(judges or cfg.judges), **kwargs
    )


def panel(
    real: Sequence[Prepared],
    synth: Sequence[Prepared],
    cfg: EvalConfig,
    seed: int,
    judges: Sequence[str] | None = None,
    **kwargs,
) -> dict[str, judge.JudgeResult]:
    """Every judge of the panel (or `judges`) on real against synth, cross-fitted, the
    judges' outer folds in cfg.n_jobs processes."""
    return judge.judge_panels([comparison(real, synth, cfg, seed, judges, **kwargs)], cfg.n_jobs)[0]


def fold_judges(
    fd: FoldData,
    test: Sequence[Prepared],
    synth: Sequence[Prepared],
    replay: Sequence[Prepared],
    train_p: Sequence[Prepared],
    cfg: EvalConfig,
    seed: int,
) -> None:
    """The natural test and its references: real vs real, replay, known-bad generators.

    The training writers' own letters are extra real rows of every judge (never scored): a
    judge that knows only the few test writers as 'real' finds any new writer a little less
    real. Synthesized letters are grouped by the training writer they resemble most (and
    known-bad ones by their source writer), so that writer's real rows leave a judge's
    training together with them: its style cannot vouch for letters made from it.

    Each letter set's features are computed once (`fd.test_features` keeps the test
    letters'); the comparisons that do not need the natural one's best judge are judged in
    one pool of cfg.n_jobs processes, then those that do (replay, feature-group ablations)."""
    made: dict[str, list[Prepared]] = {}
    if cfg.calibrate and fd.index == 0:
        rng = np.random.default_rng(seed)
        made = {name: known_bad.GENERATORS[name](train_p, rng) for name in CALIBRATION}
    sets = [test, synth, replay, *made.values()]
    F_test, F_synth, F_replay, *F_made = feature_matrices(sets, cfg.n_jobs)
    fd.test_features = F_test
    X = (F_test, F_synth)
    resembles = nearest_writers(synth, replay)
    writers = sorted({p.writer for p in replay})
    side = set(writers[: max(1, len(writers) // 2 + 1)])
    in_side = np.array([p.writer in side for p in replay], dtype=bool)
    fake = [p for p in replay if p.writer in side]
    first = {
        "natural": comparison(
            test,
            synth,
            cfg,
            seed,
            X=X,
            synth_groups=resembles,
            extra_real=replay,
            X_extra=F_replay,
        ),
        "real_vs_real": comparison(
            test,
            fake,
            cfg,
            seed,
            X=(F_test, F_replay[in_side]),
            synth_groups=[p.writer for p in fake],
            extra_real=[p for p in replay if p.writer not in side],
            X_extra=F_replay[~in_side],
        ),
    }
    for (name, bad), F_bad in zip(made.items(), F_made, strict=True):
        first[f"known_bad_{name}"] = comparison(
            test,
            bad,
            cfg,
            seed,
            X=(F_test, F_bad),
            synth_groups=known_bad.source_writers(bad),
            extra_real=replay,
            X_extra=F_replay,
        )
    judged = dict(zip(first, judge.judge_panels(list(first.values()), cfg.n_jobs), strict=True))
    best, _ = judge.best_judge(judged["natural"])
    groups = feature_groups()
    then = [comparison(test, replay, cfg, seed, judges=(best,), X=(F_test, F_replay))]
    then += [
        comparison(
            test,
            synth,
            cfg,
            seed,
            judges=(best,),
            X=X,
            columns=cols,
            synth_groups=resembles,
            extra_real=replay,
            X_extra=F_replay,
        )
        for cols in groups.values()
    ]
    replayed, *ablations = judge.judge_panels(then, cfg.n_jobs)
    for name in ("natural", "real_vs_real"):  # the report's order
        fd.judged[name] = judged.pop(name)
    fd.judged["replay"] = replayed
    fd.judged.update(judged)
    for name, res in zip(groups, ablations, strict=True):
        fd.ablation_auc[name] = res[best].c2st[1]


def fold_legibility(
    fd: FoldData, test: Sequence[Prepared], synth: Sequence[Prepared], recognizer
) -> None:
    """The other-corpus recognizer's readings of the held-out and the synthesized letters."""
    fd.readings["real"] = legibility.read(recognizer, test)
    fd.readings["synth"] = legibility.read(recognizer, synth)


def fold_diversity(
    fd: FoldData,
    test: Sequence[Prepared],
    synth: Sequence[Prepared],
    train_chars: Sequence[Prepared],
) -> None:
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


def fold_model_fit(
    fd: FoldData,
    models: Mapping[str, CharacterModel],
    train_p: Sequence[Prepared],
    test_p: Sequence[Prepared],
    seed: int,
    n_jobs: int = 1,
) -> None:
    """Held-out cost of every character's ensemble against the baselines (`model_fit`), the
    characters in n_jobs processes (each seeded: the same numbers as in one)."""
    train_c, test_c = by_char(train_p), by_char(test_p)
    args = [(train_c.get(c, []), test_c.get(c, []), m) for c, m in models.items()]
    if n_jobs > 1 and len(args) > 1:
        with parallel_config(backend="loky", inner_max_num_threads=1):
            got = Parallel(n_jobs=n_jobs)(delayed(_compare)(*a, seed) for a in args)
    else:
        got = [_compare(*a, seed) for a in args]
    for c, res in zip(models, got, strict=True):
        if res:
            fd.model_fit[f"{c}@{fd.index}"] = res


def _compare(train, test, model, seed) -> dict[str, float] | None:
    with one_blas_thread():
        return model_fit.compare_estimators(train, test, model, random_state=seed)


def fold_deform(
    fd: FoldData,
    models: Mapping[str, CharacterModel],
    test: Sequence[Prepared],
    recognizer,
    cfg: EvalConfig,
    kinds: Sequence[str],
    synthesize: SynthesizeFn | None,
    seed: int,
) -> None:
    """Each kind and amount, judged by the natural letters' best judge of this fold, with the
    hyper-parameters it chose there (not re-tuned per kind and amount), against at most
    deform_judged_per_char held-out letters per character (a spotting rate needs fewer).
    All kinds and amounts are judged in one pool of cfg.n_jobs processes, on the test letters'
    features of `fold_judges` (`fd.test_features`) when there."""
    best, natural = judge.best_judge(fd.judged["natural"])
    rng = np.random.default_rng(seed)
    rows = cap_per_char_index(test, cfg.deform_judged_per_char, rng)
    test = [test[i] for i in rows]
    F_test = fd.test_features[rows] if fd.test_features is not None else feature_matrix(test)
    made: dict[tuple[str, float], list[Prepared]] = {}
    for kind in kinds:
        for amount in cfg.deform_amounts:
            if amount == 0:
                continue
            made[(kind, amount)] = synthesize_prepared(
                models, cfg.n_deform, seed + int(1000 * amount), {kind: amount}, synthesize
            )
    comparisons = [
        comparison(
            test, synth, cfg, seed, judges=(best,), X=(F_test, F), tuned={best: natural.tuned}
        )
        for synth, F in zip(
            made.values(), feature_matrices(list(made.values()), cfg.n_jobs), strict=True
        )
    ]
    judged = judge.judge_panels(comparisons, cfg.n_jobs)
    for kind in kinds:
        fd.deform[kind] = {}
    for (kind, amount), synth, res in zip(made, made.values(), judged, strict=True):
        fd.deform[kind][amount] = (res[best].trials, legibility.read(recognizer, synth))

"""The whole human-likeness evaluation (algorithms.md §6), split by writer.

Each writer split ("fold", `folds`) holds out test writers; the models are trained on the
others and every measure (`measure`) compares their synthesized letters with the test writers,
whom the models never saw. Results are pooled over splits (`pooling`) into the typed report
(`results.Report`), drawn (`figures`) and written (`report`).
"""

from __future__ import annotations

import time
from collections import defaultdict
from collections.abc import Callable, Iterator, Mapping, Sequence
from contextlib import contextmanager
from dataclasses import dataclass

import numpy as np
from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn
from threadpoolctl import threadpool_limits

from quill.character_model import CharacterModel
from quill.datasets import load_paths
from quill.evaluation import figures, judge, legibility, measure, report
from quill.evaluation.config import EvalConfig
from quill.evaluation.fold_models import guard_folds, train_folds
from quill.evaluation.folds import (
    EvalData,
    FoldData,
    cap,
    fold_sets,
    other_corpus,
    recognizer_training,
    reserve_writers,
    writer_folds,
)
from quill.evaluation.generation import (
    SynthesizeFn,
    render_all,
    supports_deform,
    synthesize_prepared,
)
from quill.evaluation.pooling import kinematics_summary, pool
from quill.evaluation.results import Report
from quill.preprocessing import prepare_all
from quill.samples import Sample
from quill.training import DEFAULT_PARAMS, by_char

__all__ = ["EvalConfig", "Evaluation", "evaluate", "run"]


@dataclass(frozen=True)
class Evaluation:
    """The report (report.json) and named PNG figures."""

    report: Report
    figures: dict[str, bytes]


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


def _run_fold(
    fd: FoldData,
    data: EvalData,
    models: Mapping[str, CharacterModel],
    cfg: EvalConfig,
    stages: Stages,
    synthesize: SynthesizeFn | None,
    deform_kinds: list[str],
    recognizer: legibility.Recognizer,
) -> None:
    """Measure the fold's models against its test writers."""
    sets, seed = fold_sets(fd, data, cfg.judged_per_char, cfg.seed), cfg.seed + 1000 * fd.index
    label = f"(fold {fd.index + 1})"
    with stages.step("synthesize", label):
        synth = synthesize_prepared(models, cfg.n_synth, seed, None, synthesize)
    test = sets.test
    fd.test, fd.synth = test, synth
    with stages.step("judge", label):
        measure.fold_judges(fd, test, synth, sets.replay, sets.train_p, cfg, seed)
    with stages.step("legibility", label):
        more = cfg.n_legible - cfg.n_synth
        extra = synthesize_prepared(models, more, seed + 500, None, synthesize) if more > 0 else []
        measure.fold_legibility(fd, test, [*synth, *extra], recognizer)
    with stages.step("diversity", label):
        measure.fold_diversity(fd, test, synth, sets.replay)
    with stages.step("model_fit", label):
        measure.fold_model_fit(fd, models, sets.train_p, sets.test_p, cfg.seed, cfg.n_jobs)
    if deform_kinds and (cfg.deform_folds is None or fd.index < cfg.deform_folds):
        with stages.step("deformities", label):
            measure.fold_deform(fd, models, test, recognizer, cfg, deform_kinds, synthesize, seed)


def _train(folds: Sequence[FoldData], data: EvalData, cfg: EvalConfig, stages: Stages):
    """Models of every (fold, character), trained in parallel; failures become notes."""
    jobs, readers = [], {}
    for fd in folds:
        readers[fd.index] = train_p = fold_sets(fd, data, cfg.judged_per_char, cfg.seed).train_p
        groups = by_char(train_p)
        jobs += [(fd.index, c, groups[c]) for c in data.chars if c in groups]
    params = {**DEFAULT_PARAMS, "kinematics": cfg.kinematics, **cfg.train_params}
    with stages.step("train", f"({len(jobs)} models, {cfg.n_jobs} processes)"):
        models, failed = train_folds(
            jobs,
            {**params, "guard": False},
            cfg.n_jobs,
            lambda f, c: stages.bar.advance(stages.task),
        )
    if params["guard"] and params["kinematics"]:
        with stages.step("guard", "(a recognizer of each fold's training letters reads anchors)"):
            guard_folds(models, readers, params["random_state"], cfg.n_jobs)
    return models, failed


def _load(samples: Sequence[Sample], cfg: EvalConfig, recognizer_note: str) -> EvalData:
    """Prepared and rendered instances of every symbol; the characters to evaluate."""
    rng = np.random.default_rng(cfg.seed)
    prepared, dropped = prepare_all(samples)
    groups = {c: cap(g, cfg.max_per_char, rng) for c, g in by_char(prepared).items()}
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
    return EvalData(prepared, render_all(prepared), chars, dropped, recognizer_note)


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
        reserved = reserve_writers(samples, cfg.seed)
        rec_items, rec_note = recognizer_training(
            recognizer_samples,
            [s for s in samples if s.writer in reserved],
            cfg.recognizer_per_char,
            cfg.seed,
        )
        samples = [s for s in samples if s.writer not in reserved]
        data = _load(samples, cfg, rec_note)
        folds_w = writer_folds(
            [p.writer for p in data.prepared], cfg.n_folds, cfg.min_test_writers, cfg.seed
        )
        if min(len(te) for _, te in folds_w) < judge.N_DECOYS:
            notes.append(
                f"fewer than {judge.N_DECOYS} test writers: 5-choice decoys share writers, "
                "which lifts the judge's accuracy above the 0.2 chance level"
            )
        folds_w = folds_w[: cfg.max_folds] if cfg.max_folds else folds_w
        folds = [FoldData(k, tr, te) for k, (tr, te) in enumerate(folds_w)]
        n_deform = sum(1 for f in folds if cfg.deform_kinds and (cfg.deform_folds or 99) > f.index)
        total = len(folds) * (len(data.chars) + 5) + n_deform + 5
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
                kin = kinematics_summary(folds, cfg)
            result = pool(folds, data, cfg, kin.report, notes)
            figs: dict[str, bytes] = {}
            with stages.step("figures"):
                if cfg.figures:
                    figs, result.figures_answer_key, result.blind_grid_key = figures.report_figures(
                        folds, result, kin, cfg.seed
                    )
            stages.bar.advance(stages.task)
    result.timings_s = {k: round(v, 2) for k, v in stages.timings.items()}
    result.timings_s["total"] = round(time.perf_counter() - t_start, 2)
    return Evaluation(result, figs)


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
    load = load or load_paths
    samples = load(paths).samples
    other = other_corpus(samples, recognizer_paths, load)
    ev = evaluate(samples, config, synthesize, progress, recognizer_samples=other)
    if out_dir:
        report.write(ev, out_dir)
    return ev

"""`quill bench eval`: human-likeness figures from the evaluation protocol (quill.evaluation).

The full protocol (3 writer folds, 20 letters, kinematic model) unless --quick, on UJI (writer
split) and on UNIPEN (donor split; metrics end in `_unipen`), then the README walkthrough's
legibility; no report is written, figures are skipped. Each row says what it is compared with
where a reference exists (real against real; the paper's 0.226 for people).
"""

from __future__ import annotations

from collections.abc import Iterator

import numpy as np

from quill.benchmark import BenchOptions, load_by_source, row
from quill.evaluation import legibility
from quill.evaluation.folds import recognizer_training, reserve_writers
from quill.evaluation.generation import synthesize_prepared
from quill.evaluation.results import Report
from quill.evaluation.runner import EvalConfig, evaluate
from quill.preprocessing import prepare_all
from quill.training import by_char, train_prepared


def _r(x, digits: int = 4):
    return None if x is None or x != x else round(float(x), digits)


WALKTHROUGH_CHARS = "agkREtx"
WALKTHROUGH_COUNT = 8
WALKTHROUGH_MORE = 200  # per character: the reading of more synthesized and of people's letters
UNIPEN_MAX_PER_CHAR = 200


def _uji(data: dict) -> tuple[str, list]:
    for source in ("uji-v2", "uji-v1"):
        if data.get(source):
            return source, data[source]
    return "", []


def run(args: BenchOptions) -> Iterator[dict]:
    """UJI (writer split, recognizer from UNIPEN) and UNIPEN (donor split, `_unipen`,
    recognizer from UJI and reserved donors), then the README walkthrough's legibility."""
    quick = args.quick
    data = load_by_source(args.data)
    source, uji = _uji(data)
    unipen = data.get("unipen", [])
    make = (
        (lambda **kw: EvalConfig.quick(figures=False, **kw))
        if quick
        else (lambda **kw: EvalConfig(figures=False, **kw))
    )
    if uji:
        cfg = make(max_per_char=40) if source == "uji-v2" else make()
        ev = evaluate(uji, cfg, progress=not args.json, recognizer_samples=unipen)
        yield from rows(ev.report, source)
    if unipen:
        cfg = make(max_per_char=UNIPEN_MAX_PER_CHAR)
        ev = evaluate(unipen, cfg, progress=not args.json, recognizer_samples=uji)
        yield from rows(ev.report, "unipen", suffix="_unipen")
    if unipen and not quick:
        yield walkthrough_row([*uji, *unipen])


def walkthrough_row(samples: list) -> dict:
    """`readme_walkthrough_legible_share`: the recognizer's reading of 8 natural letters each
    of a, g, k, R, E, t, x from models trained as `quill train` does (default parameters, all
    data) but for a reserved share of the writers, who alone train the recognizer; beside it
    (`share_of_more`, `people_share`) the same recognizer's reading of WALKTHROUGH_MORE more
    letters a character and of as many of people's (the models' writers, never the
    recognizer's), the ceiling the 8-letter figure is measured against."""
    cfg = EvalConfig()
    reserved = reserve_writers(samples, cfg.seed)
    train_writers = [s for s in samples if s.writer not in reserved]
    rec_items, note = recognizer_training(
        [], [s for s in samples if s.writer in reserved], cfg.recognizer_per_char, cfg.seed
    )
    prepared, _ = prepare_all(train_writers)  # every letter teaches the guard, as in `quill train`
    groups = {c: g for c, g in by_char(prepared).items() if c in WALKTHROUGH_CHARS}
    trained = train_prepared(groups, {"kinematics": True}, progress=False, reader_items=prepared)
    models = trained.models
    recognizer = legibility.fit_recognizer(rec_items, 0)
    synth = synthesize_prepared(models, WALKTHROUGH_COUNT, 0)
    reading = legibility.read(recognizer, synth)
    # 8 letters a character is a small sample (SE ~0.04 on 56): the same reading of more
    # letters, and of people's letters (the models' writers; the recognizer never saw them)
    more = legibility.read(recognizer, synthesize_prepared(models, WALKTHROUGH_MORE, 1))
    rng = np.random.default_rng(0)
    people = []
    for c in WALKTHROUGH_CHARS:
        pool = groups.get(c, [])
        people += [pool[i] for i in rng.permutation(len(pool))[:WALKTHROUGH_MORE]]
    people_reading = legibility.read(recognizer, people)
    return row(
        "readme_walkthrough_legible_share",
        reading.accuracy(True),
        "",
        n=len(synth),
        per_char={c: round(v, 3) for c, v in reading.per_char(True).items()},
        share_of_more=round(more.accuracy(True), 3),
        n_more=WALKTHROUGH_MORE * len(WALKTHROUGH_CHARS),
        people_share=round(people_reading.accuracy(True), 3),
        people_per_char={c: round(v, 3) for c, v in people_reading.per_char(True).items()},
        recognizer=note,
        guard=trained.guard.summary() if trained.guard else "not asked",
    )


def rows(r: Report, source: str = "", suffix: str = "") -> Iterator[dict]:
    """Benchmark rows from an evaluation report (the content of report.json); metric names
    end in `suffix` (e.g. `_unipen`)."""
    for out in _rows(r, source):
        yield {**out, "metric": out["metric"] + suffix}


def _rows(r: Report, source: str) -> Iterator[dict]:
    j, leg, div, kin = r.judge, r.legibility, r.diversity, r.kinematics.compare
    nat = j.natural
    info = {
        "source": source,
        "chars": "".join(r.data.chars),
        "folds": len(r.data.folds),
    }
    yield row(
        "judge5_accuracy",
        nat.accuracy,
        "",
        n=nat.trials,
        ci95=nat.wilson_95,
        ci95_over_splits=nat.fold_spread.t_ci95,
        chance=0.2,
        paper_people=0.226,
        best_judge=nat.best_judge,
        judges={k: _r(v.accuracy) for k, v in nat.judges.items()},
        tost_equivalent=nat.tost_binomial.equivalent if nat.tost_binomial else None,
        **info,
    )
    yield row(
        "c2st_auc",
        r.headline["c2st_auc"],
        "",
        chance=0.5,
        judges={k: _r(v.c2st_auc) for k, v in nat.judges.items()},
    )
    yield row("c2st_accuracy", nat.c2st_accuracy, "", chance=0.5)
    yield row("judge5_accuracy_replay", j.replay.accuracy, "", n=j.replay.trials)
    yield row("judge5_accuracy_real_vs_real", j.real_vs_real.accuracy, "", chance=0.2)
    for name, v in j.known_bad.items():
        yield row(f"judge5_accuracy_known_bad_{name}", v.accuracy, "", best_judge=v.best_judge)
    p = j.participants
    if p:
        t = p.tost_t
        yield row(
            "participants_accuracy_mean",
            p.mean,
            "",
            n=p.n,
            sd=_r(p.sd),
            t_lower=round(t.stat_lower, 3),
            t_upper=round(t.stat_upper, 3),
            equivalent=t.equivalent,
        )
    yield row(
        "legibility_ratio",
        leg.ratio,
        "",
        real=_r(leg.real_accuracy_casefold),
        synth=_r(leg.synth_accuracy_casefold),
        n=leg.n_synth,
        casefold=True,
        recognizer=leg.recognizer,
    )
    yield row("legibility_ratio_exact_case", leg.ratio_exact_case, "")
    yield row(
        "legibility_worst_decile_ratio",
        leg.worst_decile_ratio,
        "",
        real=_r(leg.real_worst_decile),
        synth=_r(leg.synth_worst_decile),
        real_halves=_r(leg.real_halves_worst_decile_ratio),
    )
    yield row("recognizer_real_accuracy", leg.real_accuracy_casefold, "", n=leg.n_real)
    yield row(
        "memorization_share",
        div.memorization_share,
        "",
        precision=_r(div.precision),
        recall=_r(div.recall),
        spread_ratio=_r(div.spread_ratio),
    )
    yield row("knn_precision", div.precision, "")
    yield row("knn_recall", div.recall, "")
    for metric in ("snr_db", "n_components", "beta", "duration"):
        if metric in kin:
            k = kin[metric]
            yield row(
                f"kin_{metric}_median_synth",
                k.synth_median,
                "",
                real=_r(k.real_median),
                ks=_r(k.ks),
            )
    fit = r.model_fit
    for name, value in fit.ensemble_beats_share.items():
        yield row(f"heldout_ensemble_beats_{name}_share", value, "", n=fit.n_chars)
    for kind, sweep in r.deformities.sweep.items():
        rho = sweep.spearman_judge5_accuracy
        if rho is not None:
            yield row(f"deform_spotted_spearman_{kind}", rho, "", top=sweep.judge5_accuracy[-1])
    yield row("eval_total_s", r.timings_s["total"], "s", **r.timings_s)

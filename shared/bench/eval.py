"""`quill bench eval`: human-likeness figures from the evaluation protocol (shared.evaluation).

The full protocol (3 writer folds, 20 letters, kinematic model) unless --quick; no report is
written, figures are skipped. Each row says what it is compared with where a reference exists
(replay of the training writers' own letters; the paper's 0.226 for people).
"""

from __future__ import annotations

import argparse
from collections.abc import Iterator

from shared.bench.common import load_by_source
from shared.bench.common import row as _row


def row(metric: str, value, unit: str = "", **extra) -> dict:
    """A benchmark row; a missing value (None or NaN in report.json) stays null."""
    if value is None or value != value:
        return {"metric": metric, "value": None, "unit": unit, **extra}
    return _row(metric, value, unit, **extra)


def _r(x, digits: int = 4):
    return None if x is None or x != x else round(float(x), digits)


def _data(paths):
    """UJI (v1 or v2) when present, as the paper's data; else everything loaded."""
    data = load_by_source(paths)
    for source in ("uji-v2", "uji-v1"):
        if data.get(source):
            return source, data[source]
    return "all", [s for v in data.values() for s in v]


def run(args: argparse.Namespace) -> Iterator[dict]:
    from shared.evaluation.runner import EvalConfig, evaluate

    quick = getattr(args, "quick", False)
    source, samples = _data(args.data)
    cfg = EvalConfig.quick(figures=False) if quick else EvalConfig(figures=False)
    if source == "uji-v2":
        cfg.max_per_char = 40  # 60 writers: keep the run within minutes
    ev = evaluate(samples, cfg, progress=not args.json)
    yield from rows(ev.result, source)


def rows(r: dict, source: str = "") -> Iterator[dict]:
    """Benchmark rows from an evaluation result (the content of report.json)."""
    j, leg, div, kin = r["judge"], r["legibility"], r["diversity"], r["kinematics"]["compare"]
    nat = j["natural"]
    info = {
        "source": source,
        "chars": "".join(r["data"]["chars"]),
        "folds": len(r["data"]["folds"]),
    }
    yield row(
        "judge5_accuracy",
        nat["accuracy"],
        "",
        n=nat["trials"],
        ci95=nat["wilson_95"],
        ci95_over_splits=nat["fold_spread"].get("t_ci95"),
        chance=0.2,
        paper_people=0.226,
        replay=_r(j["replay"]["accuracy"]),
        tost_equivalent=(nat["tost_binomial"] or {}).get("equivalent"),
        **info,
    )
    yield row("c2st_auc", nat["c2st_auc"], "", chance=0.5, replay=_r(j["replay"]["c2st_auc"]))
    yield row("c2st_accuracy", nat["c2st_accuracy"], "", chance=0.5)
    yield row("judge5_accuracy_replay", j["replay"]["accuracy"], "", n=j["replay"]["trials"])
    yield row("judge5_accuracy_real_vs_real", j["real_vs_real"]["accuracy"], "", chance=0.2)
    yield row("judge5_accuracy_unrendered", j["unrendered"]["accuracy"], "")
    p = j.get("participants")
    if p:
        t = p["tost_t"]
        yield row(
            "participants_accuracy_mean",
            p["mean"],
            "",
            n=p["n"],
            sd=_r(p["sd"]),
            t_lower=round(t["stat_lower"], 3),
            t_upper=round(t["stat_upper"], 3),
            equivalent=t["equivalent"],
        )
    yield row(
        "legibility_ratio",
        leg["ratio"],
        "",
        real=_r(leg["real_accuracy"]),
        synth=_r(leg["synth_accuracy"]),
        n=leg["n_synth"],
    )
    yield row("legibility_ratio_casefold", leg["ratio_casefold"], "")
    yield row(
        "memorization_share",
        div["memorization_share"],
        "",
        precision=_r(div["precision"]),
        recall=_r(div["recall"]),
        spread_ratio=_r(div["spread_ratio"]),
    )
    yield row("knn_precision", div["precision"], "")
    yield row("knn_recall", div["recall"], "")
    for metric in ("snr_db", "n_components", "beta", "duration"):
        if metric in kin:
            k = kin[metric]
            yield row(
                f"kin_{metric}_median_synth",
                k["synth_median"],
                "",
                real=_r(k["real_median"]),
                ks=_r(k["ks"]),
            )
    for key, value in r["model_fit"].items():
        if key.startswith("ensemble_beats"):
            yield row(f"heldout_{key}", value, "", n=r["model_fit"]["n_chars"])
    for kind, sweep in r["deformities"]["sweep"].items():
        rho = sweep["spearman_judge5_accuracy"]
        if rho is not None:
            yield row(f"deform_spotted_spearman_{kind}", rho, "", top=sweep["judge5_accuracy"][-1])
    yield row("eval_total_s", r["timings_s"]["total"], "s", **r["timings_s"])

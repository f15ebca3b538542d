"""report.json, a self-contained report.html (figures embedded as base64 PNG) and figures/."""

from __future__ import annotations

import base64
import html
import json
from collections.abc import Mapping
from pathlib import Path
from typing import TYPE_CHECKING, Any

from quill.evaluation.config import EvalConfig
from quill.evaluation.results import Comparison, Report

if TYPE_CHECKING:
    from quill.evaluation.runner import Evaluation

__all__ = ["html_report", "write"]

CSS = """
body{font:14px/1.45 system-ui,sans-serif;max-width:1100px;margin:2em auto;padding:0 1em;
color:#1b2a49}
h1{font-size:1.6em}h2{border-bottom:1px solid #ccd;padding-bottom:.2em;margin-top:1.8em}
table{border-collapse:collapse;margin:.6em 0}td,th{border:1px solid #ccd;padding:.25em .6em;
text-align:right}th{background:#eef}td:first-child,th:first-child{text-align:left}
.ok{color:#17702a;font-weight:600}.bad{color:#a32020;font-weight:600}
.grids{display:flex;flex-wrap:wrap;gap:.8em}.grids figure{margin:0}
figcaption{font-size:.8em;color:#555}img{max-width:100%}.note{color:#6a4b00}
details{margin:.3em 0}code{background:#f3f3f8;padding:0 .2em}
"""


def write(ev: Evaluation, out_dir: str | Path) -> Path:
    """Write report.json, report.html and figures/*.png; returns the HTML path."""
    out = Path(out_dir)
    (out / "figures").mkdir(parents=True, exist_ok=True)
    (out / "report.json").write_text(ev.report.model_dump_json(indent=1), encoding="utf-8")
    for name, data in ev.figures.items():
        (out / "figures" / f"{name}.png").write_bytes(data)
    path = out / "report.html"
    path.write_text(html_report(ev.report, ev.figures))
    return path


def _fmt(v: Any, digits: int = 3) -> str:
    if v is None:
        return "–"
    if isinstance(v, bool):
        return "yes" if v else "no"
    if isinstance(v, float):
        return f"{v:.{digits}f}"
    if isinstance(v, list | tuple) and len(v) == 2 and all(isinstance(x, float) for x in v):
        return f"[{v[0]:.{digits}f}, {v[1]:.{digits}f}]"
    return html.escape(str(v))


def _table(header: list[str], rows: list[list[Any]]) -> str:
    head = "".join(f"<th>{html.escape(h)}</th>" for h in header)
    body = "".join("<tr>" + "".join(f"<td>{_fmt(c)}</td>" for c in r) + "</tr>" for r in rows)
    return f"<table><tr>{head}</tr>{body}</table>"


def _img(data: bytes | None, caption: str = "") -> str:
    if not data:
        return ""
    b64 = base64.b64encode(data).decode("ascii")
    cap = f"<figcaption>{html.escape(caption)}</figcaption>" if caption else ""
    alt = html.escape(caption)
    return f'<figure><img src="data:image/png;base64,{b64}" alt="{alt}">{cap}</figure>'


def _summary(doc: Report) -> str:
    rows = []
    for name, t in doc.targets.items():
        met = t.met
        cls = "ok" if met else "bad" if met is not None else ""
        verdict = "met" if met else "not met" if met is not None else "n/a"
        rows.append(
            f"<tr><td>{name}</td><td>{_fmt(t.value)}</td><td>{html.escape(t.target)}</td>"
            f'<td class="{cls}">{verdict}</td></tr>'
        )
    head = "<tr><th>metric</th><th>value</th><th>target</th><th></th></tr>"
    other = [[k, v] for k, v in doc.headline.items() if k not in doc.targets]
    return f"<table>{head}{''.join(rows)}</table>" + _table(["reference", "value"], other)


def _judge(doc: Report) -> str:
    j = doc.judge
    comparisons = j.comparisons()
    names = {
        "natural": "quill (natural samples)",
        "real_vs_real": "calibration: real letters of the training writers (must be ~0.2)",
        "known_bad_smoothed": "calibration: real letters smoothed (sigma 2 samples; ~0.2)",
        "known_bad_blend": "calibration: blend of two writers' letters (must be caught)",
        "known_bad_displaced": "calibration: strokes 2.. displaced by 20% (must be caught)",
        "known_bad_narrow": "calibration: letters 20% narrower (must be caught)",
        "known_bad_constant_speed": "calibration: constant-speed strokes (must be caught)",
        "replay": "replay: training writers' own letters, judge not grouped by writer",
    }
    rows = []
    for key, label in names.items():
        r = comparisons.get(key)
        if not r:
            continue
        label = f"{label} [best: {r.best_judge}]"
        tb = r.tost_binomial
        rows.append(
            [
                label,
                r.trials,
                r.accuracy,
                r.wilson_95,
                r.fold_spread.t_ci95,
                tb.p_value if tb else None,
                tb.equivalent if tb else None,
                r.c2st_accuracy,
                r.c2st_auc,
            ]
        )
    out = _table(
        [
            "set",
            "trials",
            "5-choice acc.",
            "Wilson 95% (trials)",
            "95% over splits",
            "TOST p (trials)",
            "≈ chance",
            "C2ST acc.",
            "AUC",
        ],
        rows,
    )
    panel = [
        [key, *[_judge_accuracy(r, k) for k in judges_of(doc)]] for key, r in comparisons.items()
    ]
    out += "<p>Every judge of the panel (5-choice accuracy); the headline is the best.</p>"
    out += _table(["set", *judges_of(doc)], panel)
    out += _excess(j.natural, j.real_vs_real)
    out += (
        "<p>How to read this. Trials within a split share one judge and the same few writers, "
        "so the trial-level Wilson interval and binomial TOST are optimistic; the interval over "
        "splits (t, n - 1 df) is the honest one. The real-vs-real row is the design's own "
        "chance level: cross-fitting leaves a writer out of the judge's human class, so a new "
        "writer looks a little less human than the writers the judge knows (the negative bias "
        "of grouped cross-validation); with few writers this pushes the null below 0.2, i.e. the "
        "judge errs in quill's favour. A lower-capacity judge (5 principal components) is "
        "calibrated at 0.2 but no longer notices constant-speed writing, so it is not used. "
        "Replay (the training writers' own letters as the 'synthetic' set) shows what a "
        "generator that copies its writers would score.</p>"
    )
    p = j.participants
    if p:
        t = p.tost_t
        out += (
            f"<p>Virtual participants (the paper's design): {p.n} judges × {p.items} "
            f"characters, accuracy {p.mean:.3f} ± {p.sd:.3f}; TOST against 0.2 with "
            f"δ = {t.delta:.3f}: t_lower({t.df}) = {t.stat_lower:.2f}, "
            f"t_upper({t.df}) = {t.stat_upper:.2f}, p = {t.p_value:.3g} → "
            f"{'equivalent to chance' if t.equivalent else 'not shown equivalent'}. "
            "The paper's 68 people: 0.226 ± 0.086, t1 = 6.04, t2 = 11.03.</p>"
        )
    abl = j.ablation_auc
    out += "<p>What gives it away: C2ST AUC of a judge that sees one feature group only.</p>"
    out += _table(["feature group", "AUC"], [[k, v] for k, v in abl.items()])
    return out


def judges_of(doc: Report) -> list[str]:
    """The judges of the panel, in the order the natural comparison lists them."""
    return list(doc.judge.natural.judges)


def _judge_accuracy(r: Comparison, judge: str) -> float | None:
    brief = r.judges.get(judge)
    return brief.accuracy if brief else None


def _excess(nat: Comparison, null: Comparison) -> str:
    """The natural letters' excess over real vs real (omitted where either is undefined)."""
    if None in (nat.accuracy, null.accuracy, nat.c2st_auc, null.c2st_auc):
        return ""
    return (
        f"<p>Excess over this design's own null (real vs real): "
        f"{nat.accuracy - null.accuracy:+.3f} in 5-choice accuracy, "
        f"{nat.c2st_auc - null.c2st_auc:+.3f} in AUC.</p>"
    )


def _legibility(doc: Report) -> str:
    g = doc.legibility
    rows = [
        ["held-out human", g.n_real, g.real_accuracy, g.real_accuracy_casefold],
        ["quill", g.n_synth, g.synth_accuracy, g.synth_accuracy_casefold],
        ["ratio quill / human", "", g.ratio_exact_case, g.ratio],
        ["worst decile of characters (ratio)", "", "", g.worst_decile_ratio],
        ["the same, two halves of people's letters", "", "", g.real_halves_worst_decile_ratio],
    ]
    per = [[c, v.real, v.synth, v.ratio] for c, v in g.per_char.items()]
    return (
        _table(["set", "n", "accuracy", "accuracy (case-folded)"], rows)
        + f"<p>Recognizer: letters a-z and A-Z, {html.escape(g.recognizer)}; it never saw "
        "a writer the models or the judges saw. The headline ratio is case-folded.</p>"
        + "<details><summary>per character</summary>"
        + _table(["char", "human", "quill", "ratio"], per)
        + "</details>"
    )


def _diversity(doc: Report) -> str:
    d = doc.diversity
    keys = [
        "precision",
        "recall",
        "spread_real",
        "spread_synth",
        "spread_ratio",
        "memorization_share",
        "nearest_train_median_real",
        "nearest_train_median_synth",
    ]
    return _table(["measure", "value"], [[k, getattr(d, k)] for k in keys])


def _kinematics(doc: Report) -> str:
    rows = [
        [
            m,
            v.real_median,
            v.synth_median,
            v.real_mean,
            v.synth_mean,
            v.ks,
            v.ks_p,
            f"{v.n_real}/{v.n_synth}",
        ]
        for m, v in doc.kinematics.compare.items()
    ]
    head = ["metric", "human median", "quill median", "human mean", "quill mean", "KS", "KS p", "n"]
    return _table(head, rows)


def _model_fit(doc: Report) -> str:
    return _table(["measure", "value"], [[k, v] for k, v in doc.model_fit.flat().items()])


def _deformities(doc: Report, figs: Mapping[str, bytes]) -> str:
    sweep = doc.deformities.sweep
    if not sweep:
        return "<p class=note>Not measured: see the notes.</p>"
    rows = []
    for kind, r in sweep.items():
        for a, acc, leg, n in zip(r.amount, r.judge5_accuracy, r.legibility, r.trials, strict=True):
            rows.append([kind, a, n, acc, leg])
    rho = [[k, r.spearman_judge5_accuracy, r.spearman_legibility] for k, r in sweep.items()]
    return (
        f"<p>Each kind at each amount ({_which(doc)}): synthesized letters judged against the "
        "same held-out writers (a judge cross-fitted for that set) and read by the same "
        "recognizer; amount 0 is the natural letters of the same splits. Every "
        "letter is normalized before judging, so `size` (and part of `placement`) is invisible "
        "here except through its effect on speed.</p>"
        + _img(figs.get("deformities"), "legibility and judge spotting rate against amount")
        + _table(["kind", "amount", "trials", "judge 5-choice acc.", "legibility"], rows)
        + _table(["kind", "Spearman (amount, spotted)", "Spearman (amount, legibility)"], rho)
    )


def _which(doc: Report) -> str:
    n = doc.config.deform_folds
    total = len(doc.data.folds)
    return f"first {n} of {total} splits" if n and n < total else "all splits"


def _blind(doc: Report, figs: Mapping[str, bytes]) -> str:
    """The blind grid, its key behind a toggle."""
    key = doc.blind_grid_key
    answers = "".join(
        f"<li><code>{html.escape(c)}</code>: {', '.join(k)}</li>" for c, k in key.items()
    )
    return (
        "<p>Seeded, unchosen letters of the first split: quill's and the held-out writers' "
        "shuffled in each row. Which are quill's?</p>"
        + _img(figs.get("blind_grid"))
        + f"<details><summary>show the key (cells left to right)</summary><ul>{answers}</ul>"
        "</details>"
    )


def _grids(doc: Report, figs: Mapping[str, bytes]) -> str:
    keys = doc.figures_answer_key
    quiz, labelled = [], []
    for name, data in figs.items():
        if name.startswith("grid_") and name.endswith("_unlabelled"):
            quiz.append(_img(data))
        elif name.startswith("grid_") and name.endswith("_labelled"):
            labelled.append(_img(data))
    answers = "".join(
        f"<li><code>{html.escape(c)}</code>: {', '.join(k)}</li>" for c, k in keys.items()
    )
    return (
        "<h3>Which are quill's? (unlabelled)</h3>"
        f'<div class="grids">{"".join(quiz)}</div>'
        f"<details><summary>answers (cells row by row)</summary><ul>{answers}</ul></details>"
        f'<h3>Labelled</h3><div class="grids">{"".join(labelled)}</div>'
    )


def _params(cfg: EvalConfig) -> str:
    extra = cfg.train_params
    return f", with {html.escape(json.dumps(extra))}" if extra else ""


def _protocol(doc: Report) -> str:
    cfg, data = doc.config, doc.data
    folds = "".join(
        f"<li>fold {i + 1}: train {', '.join(f.train)}; test {', '.join(f.test)}</li>"
        for i, f in enumerate(data.folds)
    )
    return (
        f"<p>{data.n_instances} instances of {len(data.vocabulary)} symbols from "
        f"{len(data.writers)} writers; evaluated characters: "
        f"<code>{html.escape(''.join(data.chars))}</code>"
        f"{' (drawn with the seed)' if not cfg.chars else ''}. Models: "
        f"{'sigma-lognormal kinematic' if cfg.kinematics else 'position-space'} "
        f"CharacterModel as `quill train` makes it{_params(cfg)}. Writer splits (the models "
        f"never see the test writers):</p><ul>{folds}</ul>"
        f"<p>Per fold and character: {cfg.n_synth} synthesized letters, each one 5-choice "
        "trial against 4 held-out human letters of the same character. Judges: "
        f"{html.escape(', '.join(cfg.judges))} (the headline is the best of them) on "
        "size and aspect in mm, resampled trajectory, speed, turning at several time scales, "
        "pauses, stroke relations and timing features, cross-fitted over the test writers "
        "(leave one writer out, at most 5 folds) so no letter is scored by a judge that saw it "
        "or its writer; the 4 decoys of a trial come from 4 distinct writers. Human letters "
        "are rendered (prepared, placed as a trajectory, prepared again) exactly like the "
        "synthesized trajectories. Seed "
        f"{cfg.seed}.</p>"
    )


def html_report(doc: Report, figs: Mapping[str, bytes]) -> str:
    """The whole report as one HTML page."""
    notes = "".join(f"<li class=note>{html.escape(n)}</li>" for n in doc.notes)
    timings = _table(["stage", "s"], [[k, v] for k, v in doc.timings_s.items()])
    sections = [
        ("Summary", _summary(doc)),
        ("Protocol", _protocol(doc)),
        (
            "Turing-like test (automatic judge)",
            _judge(doc)
            + _img(figs.get("judge_scores"), "out-of-fold judge scores, fold 1")
            + _img(figs.get("judge_ablation"), "C2ST AUC per feature group"),
        ),
        ("Legibility", _legibility(doc) + _img(figs.get("legibility_per_char"))),
        ("Diversity and copying", _diversity(doc)),
        ("Kinematic realism", _kinematics(doc) + _img(figs.get("kinematics"))),
        ("Model fit (held-out cost)", _model_fit(doc)),
        ("Deformities", _deformities(doc, figs)),
        ("Blind test", _blind(doc, figs)),
        ("Letters", _grids(doc, figs)),
        ("Notes", f"<ul>{notes or '<li>none</li>'}</ul>"),
        ("Timings", timings),
    ]
    body = "".join(f"<h2>{html.escape(t)}</h2>{c}" for t, c in sections)
    return (
        "<!doctype html><html><head><meta charset='utf-8'><title>quill: human-likeness</title>"
        f"<style>{CSS}</style></head><body><h1>quill: how human is the handwriting?</h1>"
        f"{body}</body></html>"
    )

"""The study's report: a self-contained HTML summary with its figures embedded (matplotlib, Agg).

Figures: per-character accuracy with Wilson intervals against chance and the equivalence
band c +- delta, with each character's mean confidence; and the participants' accuracies
against the binomial spread chance alone would give over the same number of items.
"""

from __future__ import annotations

import base64
import html
import io
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from scipy import stats  # noqa: E402

from quill.study.analysis import PAPER, StudyAnalysis, reproduce_paper  # noqa: E402

__all__ = ["per_char_figure", "participants_figure", "html_report", "write"]

CSS = (
    "body{font-family:system-ui,sans-serif;max-width:60rem;margin:2rem auto;padding:0 1rem;"
    "color:#1b2a49}table{border-collapse:collapse;margin:.5rem 0}td,th{border:1px solid #ccd;"
    "padding:.2rem .6rem;text-align:right}th{background:#eef}td:first-child{text-align:left}"
    "img{max-width:100%}.note{color:#8a4b00}"
)


def _png(fig) -> bytes:
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=90)
    plt.close(fig)
    return buf.getvalue()


def per_char_figure(a: StudyAnalysis) -> bytes:
    """Bars: share of participants who found the robot's sample, per character."""
    rows = a.per_char
    x = np.arange(len(rows))
    accs = np.array([r.accuracy if r.accuracy is not None else np.nan for r in rows])
    lo = np.array([r.ci95.low for r in rows])
    hi = np.array([r.ci95.high for r in rows])
    conf = np.array([r.mean_confidence if r.mean_confidence is not None else np.nan for r in rows])
    fig, (ax, bx) = plt.subplots(
        2, 1, figsize=(8, 5), sharex=True, gridspec_kw={"height_ratios": [2, 1]}
    )
    c, d = a.tost.chance, a.tost.delta
    ax.axhspan(c - d, c + d, color="#dde6f5", label=f"chance ± δ ({c:g} ± {d:g})")
    ax.axhline(c, color="#1b4f9c", lw=1)
    ax.bar(x, np.nan_to_num(accs), color="#1b2a49", width=0.6, label="found the robot's")
    mid = np.nan_to_num(accs)
    ax.errorbar(
        x,
        mid,
        yerr=[np.clip(mid - lo, 0, None), np.clip(hi - mid, 0, None)],
        fmt="none",
        ecolor="#888",
        capsize=2,
    )
    ax.set_ylim(0, 1)
    ax.set_ylabel("accuracy (95 % Wilson)")
    ax.legend(loc="upper right", fontsize=8)
    bx.bar(x, np.nan_to_num(conf), color="#7a8fb5", width=0.6)
    bx.axhline(3, color="#444", lw=0.8, ls="--")
    bx.set_ylim(1, 5)
    bx.set_ylabel("confidence")
    bx.set_xticks(x, [r.char for r in rows])
    bx.set_xlabel("character")
    fig.tight_layout()
    return _png(fig)


def participants_figure(a: StudyAnalysis) -> bytes:
    """Histogram of participants' correct answers against Binomial(items, chance)."""
    n_items = a.n_items
    k = np.array([p.correct for p in a.participants if p.complete])
    fig, ax = plt.subplots(figsize=(6, 3))
    bins = np.arange(n_items + 2) - 0.5
    ax.hist(k, bins=bins, color="#1b2a49", label="participants")
    grid = np.arange(n_items + 1)
    ax.plot(
        grid,
        len(k) * stats.binom.pmf(grid, n_items, a.tost.chance),
        "o-",
        color="#c0392b",
        ms=3,
        label=f"chance alone (Binomial({n_items}, {a.tost.chance:g}))",
    )
    ax.set_xlabel(f"robot's sample found, out of {n_items}")
    ax.set_ylabel("participants")
    ax.legend(fontsize=8)
    fig.tight_layout()
    return _png(fig)


def _fmt(v, digits: int = 3) -> str:
    if v is None:
        return "–"
    if isinstance(v, bool):
        return "yes" if v else "no"
    if isinstance(v, float):
        return f"{v:.{digits}f}"
    return html.escape(str(v))


def _table(header: list[str], rows: list[list]) -> str:
    head = "".join(f"<th>{html.escape(h)}</th>" for h in header)
    body = "".join("<tr>" + "".join(f"<td>{_fmt(c)}</td>" for c in r) + "</tr>" for r in rows)
    return f"<table><tr>{head}</tr>{body}</table>"


def _img(data: bytes, alt: str) -> str:
    b64 = base64.b64encode(data).decode("ascii")
    return f'<figure><img src="data:image/png;base64,{b64}" alt="{html.escape(alt)}"></figure>'


def _ci(iv) -> str:
    return "–" if iv is None else f"[{iv.low:.3f}, {iv.high:.3f}]"


def html_report(a: StudyAnalysis) -> str:
    """The whole report as one HTML page."""
    acc, t, b, cf, cc, r = (
        a.accuracy,
        a.tost,
        a.tost_binomial,
        a.confidence,
        a.correct_confidence,
        a.correlation,
    )
    paper = reproduce_paper()
    summary = _table(
        ["measure", "this study", "paper (n = 68)"],
        [
            ["participants (complete)", a.n_participants, PAPER.n],
            ["accuracy, mean ± SD", f"{_fmt(acc.mean)} ± {_fmt(acc.sd)}",
             f"{PAPER.accuracy_mean} ± {PAPER.accuracy_sd}"],
            ["accuracy, 95 % CI of the mean", _ci(acc.ci95), "–"],
            ["pooled trials, 95 % Wilson", f"{acc.pooled_correct}/{acc.pooled_trials} "
             f"{_ci(acc.pooled_ci95)}", "–"],
            ["H1 t1 (upper, c + δ − mean)", _fmt(t.stat_upper, 2), f"{paper.t1:.2f} "
             f"(reported {PAPER.t1})"],
            ["H1 t2 (lower, mean − c + δ)", _fmt(t.stat_lower, 2), f"{paper.t2:.2f} "
             f"(reported {PAPER.t2})"],
            ["H1 p (larger one-sided)", _fmt(max(t.p_lower, t.p_upper), 4)
             if t.p_lower is not None and t.p_upper is not None else "–", f"{paper.tost_p:.1e}"],
            ["H1 equivalent to chance", t.equivalent, "yes"],
            ["H1 binomial TOST p, equivalent",
             f"{_fmt(max(b.p_lower, b.p_upper), 4)}, {_fmt(b.equivalent)}"
             if b.p_lower is not None and b.p_upper is not None else "–", "–"],
            ["confidence, mean ± SD", f"{_fmt(cf.mean, 2)} ± {_fmt(cf.sd, 2)}",
             f"{PAPER.confidence_mean} ± {PAPER.confidence_sd}"],
            ["H2 t (mean − 3), p", f"{_fmt(cf.t, 2)}, {_fmt(cf.p, 4)}",
             f"{paper.confidence.t:.2f}, {paper.confidence.p:.4f} "
             f"(reported |t| {PAPER.confidence_t})"],
            ["H2 below neutral", cf.below_neutral, "yes"],
            ["confidence on correct answers", f"{_fmt(cc.mean, 2)} ± {_fmt(cc.sd, 2)} "
             f"(n = {cc.n}; t vs overall {_fmt(cc.t, 2)}, p {_fmt(cc.p, 3)})",
             f"{PAPER.correct_confidence_mean} ± {PAPER.correct_confidence_sd}"],
            ["Pearson r (accuracy, confidence)", f"{_fmt(r.r)} (p {_fmt(r.p)})",
             f"{PAPER.rho} (p {paper.rho_p:.2f})"],
        ],
    )  # fmt: skip
    chars = _table(
        ["character", "answers", "robot's found", "accuracy", "95 % Wilson", "confidence"],
        [[c.char, c.n, c.correct, c.accuracy, _ci(c.ci95), c.mean_confidence] for c in a.per_char],
    )
    d = a.demographics
    demo = (
        f"<p>Age given by {d.n_age}: mean {_fmt(d.age_mean, 1)}, SD {_fmt(d.age_sd, 1)}, "
        f"range {_fmt(d.age_min)}–{_fmt(d.age_max)} (paper: 18–60, M = {PAPER.age_mean}, "
        f"SD = {PAPER.age_sd}). Gender: {html.escape(str(d.gender or 'none given'))}. "
        f"Handedness: {html.escape(str(d.handedness or 'none given'))}.</p>"
    )
    notes = "".join(f"<li class=note>{html.escape(n)}</li>" for n in a.notes)
    method = (
        f"<p>Study <code>{html.escape(a.study_id)}</code>: {a.n_items} characters, each "
        "shown as five handwriting motions (played while the pointer is on them), one "
        "synthesized by quill and four by writers its model never saw. Each participant picks "
        "the robot's and gives a confidence from 1 to 5; no skipping, no going back; orders "
        f"randomized per participant. {a.n_participants} participants answered every item "
        f"({a.n_incomplete} stopped early and are left out of the tests). Chance c = "
        f"{t.chance:g}, equivalence margin δ = {t.delta:g} (√(c(1−c)/20) = "
        f"{paper.delta_exact:.4f}).</p>"
    )
    return (
        "<!doctype html><html><head><meta charset='utf-8'><title>quill: Turing-like study"
        f"</title><style>{CSS}</style></head><body><h1>Turing-like study: can people tell the "
        f"robot's handwriting?</h1>{method}<h2>Results</h2>{summary}"
        f"<h2>Per character</h2>{_img(per_char_figure(a), 'accuracy per character')}{chars}"
        f"<h2>Participants</h2>{_img(participants_figure(a), 'participants accuracy')}{demo}"
        f"<h2>Notes</h2><ul>{notes or '<li>none</li>'}</ul></body></html>"
    )


def write(a: StudyAnalysis, out: Path) -> Path:
    """Write the HTML report to `out` and the analysis as JSON beside it (`out` with .json)."""
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(html_report(a))
    out.with_suffix(".json").write_text(a.model_dump_json(indent=1))
    return out

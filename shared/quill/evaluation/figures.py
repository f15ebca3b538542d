"""Figures of the evaluation report as PNG bytes (matplotlib, Agg)."""

from __future__ import annotations

import io
from collections.abc import Mapping, Sequence
from typing import TYPE_CHECKING

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from quill.evaluation.kinematics import METRICS  # noqa: E402
from quill.preprocessing import Prepared, stroke_points  # noqa: E402

__all__ = [
    "INK",
    "HUMAN",
    "QUILL",
    "png",
    "draw_letter",
    "letter_grid",
    "char_grids",
    "blind_grid",
    "deformity_curves",
    "score_histogram",
    "bars",
    "histograms",
    "safe_name",
    "report_figures",
]

if TYPE_CHECKING:
    from quill.evaluation.folds import FoldData
    from quill.evaluation.pooling import KinematicTables
    from quill.evaluation.results import Report, Sweep

INK = "#1b2a49"
HUMAN = "#555555"
QUILL = "#1b4f9c"


def png(fig) -> bytes:
    """The figure as PNG bytes; closes it."""
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=80)
    plt.close(fig)
    return buf.getvalue()


def draw_letter(ax, p: Prepared, color: str = INK, title: str | None = None) -> None:
    """One prepared instance in its normalized frame, start points dotted."""
    for pts in stroke_points(p.strokes):
        ax.plot(pts[:, 0], pts[:, 1], color=color, lw=1.6, solid_capstyle="round")
        ax.plot(pts[0, 0], pts[0, 1], "o", color=color, ms=2.5, alpha=0.6)
    ax.set_aspect("equal", adjustable="datalim")
    ax.axis("off")
    if title:
        ax.set_title(title, fontsize=7, color=color)


def letter_grid(
    cells: Sequence[Prepared | None],
    n_cols: int,
    colors: Sequence[str] | None = None,
    titles: Sequence[str | None] | None = None,
    suptitle: str | None = None,
) -> bytes:
    """Letters in a grid, row by row; None leaves a cell empty."""
    n_rows = max(1, -(-len(cells) // n_cols))
    fig, axes = plt.subplots(n_rows, n_cols, figsize=(1.1 * n_cols, 1.2 * n_rows), squeeze=False)
    for i, ax in enumerate(axes.ravel()):
        if i < len(cells) and cells[i] is not None:
            color = colors[i] if colors else INK
            draw_letter(ax, cells[i], color, titles[i] if titles else None)
        else:
            ax.axis("off")
    if suptitle:
        fig.suptitle(suptitle, fontsize=9)
    fig.subplots_adjust(
        left=0.02, right=0.98, bottom=0.02, top=0.86 if suptitle else 0.98, wspace=0.1, hspace=0.25
    )
    return png(fig)


def char_grids(
    char: str, real: Sequence[Prepared], synth: Sequence[Prepared], rng: np.random.Generator
) -> tuple[bytes, bytes, list[str]]:
    """(unlabelled, labelled, answer key) for one character.

    Unlabelled: the real and synthesized letters shuffled in one ink; labelled: a human row
    above a quill row. The key says which unlabelled cell (row by row) is which.
    """
    n = min(len(real), len(synth), 5)
    items = [*real[:n], *synth[:n]]
    key = ["human"] * n + ["quill"] * n
    order = rng.permutation(len(items))
    unlabelled = letter_grid([items[i] for i in order], n, suptitle=f"{char!r}: which are quill's?")
    labelled = letter_grid(
        items,
        n,
        colors=[HUMAN] * n + [QUILL] * n,
        titles=key,
        suptitle=f"{char!r}: human (top) and quill (bottom)",
    )
    return unlabelled, labelled, [key[i] for i in order]


def blind_grid(
    real: Sequence[Prepared],
    synth: Sequence[Prepared],
    chars: Sequence[str],
    rng: np.random.Generator,
    n_rows: int = 5,
    per_row: int = 10,
) -> tuple[bytes, dict[str, list[str]]]:
    """(PNG, key) of a blind test: n_rows seeded characters, each a row of up to per_row
    synthesized letters (the first drawn, never chosen) and as many held-out human ones,
    shuffled in one ink. The key gives each row's cells, left to right, as human or quill."""
    have = [c for c in chars if any(p.char == c for p in real) and any(p.char == c for p in synth)]
    picked = [have[i] for i in sorted(rng.choice(len(have), min(n_rows, len(have)), False))]
    cells: list[Prepared | None] = []
    key: dict[str, list[str]] = {}
    k = max(
        [
            min(per_row, sum(p.char == c for p in real), sum(p.char == c for p in synth))
            for c in picked
        ]
        + [1]
    )
    for c in picked:
        r = [p for p in real if p.char == c]
        s = [p for p in synth if p.char == c]
        n = min(per_row, len(r), len(s))
        items = [*[r[i] for i in rng.permutation(len(r))[:n]], *s[:n]]
        labels = ["human"] * n + ["quill"] * n
        order = rng.permutation(len(items))
        cells += [items[i] for i in order] + [None] * (2 * k - len(items))
        key[c] = [labels[i] for i in order]
    return letter_grid(cells, 2 * k, suptitle="which are quill's? (one character a row)"), key


def deformity_curves(sweep: Mapping[str, Sweep]) -> bytes:
    """Legibility and judge spotting rate against amount, one line per deformity kind."""
    fig, (a1, a2) = plt.subplots(1, 2, figsize=(8, 3.2))
    for kind, rows in sweep.items():
        a1.plot(rows.amount, _nan(rows.legibility), "o-", label=kind)
        a2.plot(rows.amount, _nan(rows.judge5_accuracy), "o-", label=kind)
    a1.set(xlabel="amount", ylabel="recognizer accuracy", title="legibility", ylim=(0, 1))
    a2.set(xlabel="amount", ylabel="5-choice accuracy", title="judge spots it", ylim=(0, 1))
    a2.axhline(0.2, color="grey", ls=":", lw=1)
    a1.legend(fontsize=7)
    fig.tight_layout()
    return png(fig)


def score_histogram(s_real: np.ndarray, s_synth: np.ndarray) -> bytes:
    """Out-of-fold judge scores of human and synthesized letters."""
    fig, ax = plt.subplots(figsize=(4.5, 2.8))
    bins = np.linspace(0, 1, 26)
    ax.hist(s_real[np.isfinite(s_real)], bins, alpha=0.6, color=HUMAN, label="human", density=True)
    ax.hist(
        s_synth[np.isfinite(s_synth)], bins, alpha=0.6, color=QUILL, label="quill", density=True
    )
    ax.set(xlabel="judge P(synthetic)", ylabel="density", title="judge scores (out of fold)")
    ax.legend(fontsize=7)
    fig.tight_layout()
    return png(fig)


def bars(
    values: Mapping[str, Sequence[float]],
    labels: Sequence[str],
    title: str,
    ylabel: str,
    ylim: tuple[float, float] | None = None,
    ref: float | None = None,
) -> bytes:
    """Grouped bars: one group per label, one bar per series in `values`."""
    fig, ax = plt.subplots(figsize=(max(4.0, 0.22 * len(labels) * len(values) + 1.5), 2.8))
    x = np.arange(len(labels))
    w = 0.8 / max(1, len(values))
    for i, (name, ys) in enumerate(values.items()):
        ax.bar(x + i * w - 0.4 + w / 2, ys, w, label=name)
    ax.set_xticks(x, labels, fontsize=7)
    ax.set(title=title, ylabel=ylabel)
    if ylim:
        ax.set_ylim(*ylim)
    if ref is not None:
        ax.axhline(ref, color="grey", ls=":", lw=1)
    ax.legend(fontsize=7)
    fig.tight_layout()
    return png(fig)


def histograms(
    real: Mapping[str, np.ndarray], synth: Mapping[str, np.ndarray], metrics: Sequence[str]
) -> bytes:
    """One panel per kinematic metric: human and synthesized distributions."""
    metrics = [
        m for m in metrics if np.isfinite(real[m]).sum() > 1 and np.isfinite(synth[m]).sum() > 1
    ]
    fig, axes = plt.subplots(
        1, max(1, len(metrics)), figsize=(2.4 * max(1, len(metrics)), 2.4), squeeze=False
    )
    for ax, m in zip(axes[0], metrics, strict=False):
        a, b = real[m][np.isfinite(real[m])], synth[m][np.isfinite(synth[m])]
        lo, hi = np.percentile(np.concatenate([a, b]), [1, 99])
        bins = np.linspace(lo, hi + 1e-9, 21)
        ax.hist(a, bins, alpha=0.6, color=HUMAN, density=True, label="human")
        ax.hist(b, bins, alpha=0.6, color=QUILL, density=True, label="quill")
        ax.set_title(m, fontsize=8)
        ax.tick_params(labelsize=6)
    axes[0, 0].legend(fontsize=6)
    fig.tight_layout()
    return png(fig)


def _nan(values: Sequence[float | None]) -> list[float]:
    """Undefined values (None in the report) as NaN, which matplotlib leaves out."""
    return [float("nan") if v is None else v for v in values]


def safe_name(c: str) -> str:
    """A character as a file-name part that case-insensitive file systems keep apart."""
    return c if c.islower() or c.isdigit() else f"U{c}" if c.isupper() else f"x{ord(c):x}"


def report_figures(
    folds: Sequence[FoldData], report: Report, kin: KinematicTables, seed: int
) -> tuple[dict[str, bytes], dict[str, list[str]], dict[str, list[str]]]:
    """The report's figures (name -> PNG), the answer key of every character's grids and the
    blind grid's key; drawn from the first fold with a generator seeded by `seed`."""
    figs: dict[str, bytes] = {}
    rng = np.random.default_rng(seed)
    keys = {}
    f0 = folds[0]
    for c in report.data.chars:
        real = [p for p in f0.test if p.char == c]
        synth = [p for p in f0.synth if p.char == c]
        if not real or not synth:
            continue
        real = [real[i] for i in rng.permutation(len(real))]
        un, lab, key = char_grids(c, real, synth, rng)
        figs[f"grid_{safe_name(c)}_unlabelled"], figs[f"grid_{safe_name(c)}_labelled"] = un, lab
        keys[c] = key
    s_r, s_s = f0.judged["natural"][report.judge.natural.best_judge].scores
    figs["judge_scores"] = score_histogram(s_r, s_s)
    figs["blind_grid"], blind_key = blind_grid(f0.test, f0.synth, report.data.chars, rng)
    per = report.legibility.per_char
    labels = sorted(per)
    figs["legibility_per_char"] = bars(
        {
            "human (held-out)": [per[c].real or 0 for c in labels],
            "quill": [per[c].synth or 0 for c in labels],
        },
        labels,
        "other-corpus recognizer, case-folded accuracy per character",
        "accuracy",
        (0, 1),
    )
    abl = report.judge.ablation_auc
    figs["judge_ablation"] = bars(
        {"C2ST AUC": _nan(list(abl.values()))},
        list(abl),
        "judge on one feature group",
        "AUC",
        (0, 1),
        0.5,
    )
    shown = [m for m in METRICS if m != "fit_ok"]
    figs["kinematics"] = histograms(kin.real, kin.synth, shown)
    if report.deformities.sweep:
        figs["deformities"] = deformity_curves(report.deformities.sweep)
    return figs, keys, blind_key

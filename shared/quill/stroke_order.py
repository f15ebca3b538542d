"""Stroke order and direction: does a letter go the ways people write it, and which way was meant.

A character model holds P(S) over stroke counts and, per S, one density over whole letters
(stroke after stroke, each stroke a time-ordered path; quill.character_model). Writing the same
strokes in another order, or one of them backwards, moves the letter far from where people's
letters lie in that space, while the set of points (and so the normalization) stays the same.
So a letter is checked by rearranging its own strokes every way (S! orders x 2^S directions,
up to MAX_STROKES strokes; with more, the order is kept and only directions and swaps of
neighbours are tried) and scoring each rearrangement with the model:

- the written way is right when it is the model's most likely rearrangement, or within
  MARGIN_NATS per stroke of it (people write near-symmetric letters several ways, an 'x'
  begun with either diagonal, and a held-out writer's letter may sit between the ways);
- a dot (a stroke smaller than DOT_SIZE of the letter) has no direction: it keeps the one
  written;
- `score` is the written way's posterior among the rearrangements with log-likelihoods per
  stroke, exp(L_w / S) / sum exp(L_v / S): the share of belief that the child meant what
  they wrote (per stroke, since the joint density over S x 200 numbers is far too sure);
- the intended way is the most likely rearrangement: which stroke comes first, which go the
  other way, and where the pen should have started;
- the stroke count is usual when the model has seen it (P(S) > 0), otherwise no order is
  judged: the letter is "a stroke count people rarely use" and the usual counts are reported.

MARGIN_NATS is not tuned on the letters the figures report: `choose_margin` picks it from the
`gap`s (nats per stroke below the most likely way) of real letters and of their seeded
mistakes, maximizing min(accuracy, detection) (a criterion fixed in advance), on writers no
figure is reported on: `quill bench style` deals the UNIPEN training donors into 4 folds by
donor and judges each fold by models of the others (4609 letters; 2.5 nats scored 0.936 /
0.939 there, 2.0: 0.933 / 0.945, 3.0: 0.939 / 0.934), then reports the test donors at the
chosen margin.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Sequence
from dataclasses import dataclass, replace

import numpy as np
from scipy.special import logsumexp

from quill.blas import one_blas_thread
from quill.character_model import CharacterModel
from quill.preprocessing import Prepared, stroke_points

__all__ = [
    "MAX_STROKES",
    "MARGIN_NATS",
    "DOT_SIZE",
    "Way",
    "dots",
    "OrderCheck",
    "ways",
    "rearrange",
    "check_order",
    "check_orders",
    "MARGINS",
    "choose_margin",
    "mistake",
    "start_label",
]

MAX_STROKES = 4  # all orders and directions up to 4 strokes (384 ways); beyond, fewer
MARGIN_NATS = 2.5  # per stroke: the written way is right when within this of the most likely
# (what choose_margin picks on the UNIPEN validation folds of `quill bench style`: docstring)
MARGINS = tuple(np.round(np.arange(0.5, 6.01, 0.25), 2))  # the candidates choose_margin tries
DOT_SIZE = 0.2  # a stroke whose extent is below this share of the letter's is a dot


@dataclass(frozen=True)
class Way:
    """One way of writing S strokes: `order[i]` is the stroke (index as written) written i-th,
    `reversed[i]` whether it goes backwards."""

    order: tuple[int, ...]
    reversed: tuple[bool, ...]

    @property
    def identity(self) -> bool:
        return self.order == tuple(range(len(self.order))) and not any(self.reversed)


def dots(p: Prepared) -> list[bool]:
    """Which strokes of a letter are dots (extent below DOT_SIZE of the letter's)."""
    pts = stroke_points(p.strokes)
    letter = float(np.ptp(pts.reshape(-1, 2), axis=0).max())
    return [bool(np.ptp(q, axis=0).max() < DOT_SIZE * letter) for q in pts]


def ways(S: int, dot: Sequence[bool] | None = None) -> list[Way]:
    """Every rearrangement of S strokes, the written way first (up to MAX_STROKES; with more
    strokes: the written order with each direction pattern of one stroke, and swaps of
    neighbouring strokes). Strokes that are a `dot` are never reversed."""
    ident = tuple(range(S))
    if dot is not None and any(dot):
        return [
            w
            for w in ways(S)
            if not any(f and dot[j] for j, f in zip(w.order, w.reversed, strict=True))
        ]
    if S <= MAX_STROKES:
        out = [
            Way(order, flips)
            for order in itertools.permutations(ident)
            for flips in itertools.product((False, True), repeat=S)
        ]
    else:
        out = [Way(ident, (False,) * S)]
        out += [Way(ident, tuple(i == j for i in range(S))) for j in range(S)]
        out += [Way(ident, (True,) * S)]
        for j in range(S - 1):
            swapped = list(ident)
            swapped[j], swapped[j + 1] = swapped[j + 1], swapped[j]
            out.append(Way(tuple(swapped), (False,) * S))
    out.sort(key=lambda w: not w.identity)  # stable: the written way first
    return out


def _reverse_stroke(vec: np.ndarray) -> np.ndarray:
    """A 200-vector (x-block, y-block) traced backwards."""
    n = len(vec) // 2
    return np.concatenate([vec[:n][::-1], vec[n:][::-1]])


def rearrange(p: Prepared, way: Way) -> Prepared:
    """The letter written `way`: strokes in `way.order`, reversed where `way.reversed` says
    (durations follow their strokes; the normalization is that of the same points)."""
    strokes = np.array(
        [
            _reverse_stroke(p.strokes[j]) if flip else p.strokes[j]
            for j, flip in zip(way.order, way.reversed, strict=True)
        ]
    )
    return replace(p, strokes=strokes, durations=p.durations[list(way.order)])


def start_label(point: np.ndarray, box_lo: np.ndarray, box_hi: np.ndarray) -> str:
    """Where a point lies in the letter's box, in words: 'top left', 'middle', 'bottom right'."""
    span = np.maximum(box_hi - box_lo, 1e-9)
    u = (np.asarray(point) - box_lo) / span
    col = ("left", "centre", "right")[min(2, int(u[0] * 3))]
    row = ("bottom", "middle", "top")[min(2, int(u[1] * 3))]
    if row == "middle" and col == "centre":
        return "middle"
    return f"{row} {col}" if col != "centre" else f"{row} centre"


@dataclass(frozen=True)
class OrderCheck:
    """The verdict on one letter (see the module docstring). Positions are in the letter's
    box, (0, 0) lower left to (1, 1) upper right."""

    char: str
    n_strokes: int
    count_ok: bool
    usual_counts: dict[int, float]  # stroke count -> share of people's letters
    order_ok: bool | None  # None: stroke count never seen, no order judged
    direction_ok: bool | None
    score: float  # posterior of the written way among the rearrangements (0 if count unseen)
    start: tuple[float, float]
    start_label: str
    intended: Way | None
    intended_start: tuple[float, float] | None
    intended_start_label: str | None
    log_likelihood: float  # of the letter as written (log P(S) + log p_S)
    best_log_likelihood: float  # of the intended way
    gap: float = math.inf  # nats per stroke the written way lies below the most likely one

    @property
    def ok(self) -> bool:
        return self.count_ok and bool(self.order_ok) and bool(self.direction_ok)

    def message(self) -> str:
        """One or two sentences a tutor page can show."""
        c = self.char
        if not self.count_ok:
            usual = " or ".join(
                f"{S} stroke{'s' * (S != 1)}"
                for S, _ in sorted(self.usual_counts.items(), key=lambda kv: -kv[1])
            )
            return (
                f"'{c}' with {self.n_strokes} stroke{'s' * (self.n_strokes != 1)} is a stroke "
                f"count people rarely use: people write it with {usual}."
            )
        if self.ok:
            return f"'{c}' is written the usual way, starting at the {self.start_label}."
        parts = []
        assert self.intended is not None
        if not self.order_ok:
            first = self.intended.order[0] + 1
            parts.append(f"write stroke {first} first")
        back = [j + 1 for j, f in enumerate(_as_written(self.intended)[1]) if f]
        if back:
            which = ", ".join(str(b) for b in back)
            parts.append(f"draw stroke{'s' * (len(back) > 1)} {which} the other way")
        return (
            f"'{c}' started at the {self.start_label}; people usually start at the "
            f"{self.intended_start_label}: " + " and ".join(parts) + "."
        )


def _as_written(way: Way) -> tuple[list[int], list[bool]]:
    """(strokes in written index order, whether each goes backwards in the intended way)."""
    flips = [False] * len(way.order)
    for j, f in zip(way.order, way.reversed, strict=True):
        flips[j] = f
    return list(range(len(way.order))), flips


def check_order(model: CharacterModel, letter: Prepared, margin: float = MARGIN_NATS) -> OrderCheck:
    """Judge the stroke count, order and direction of one prepared letter against `model`."""
    return check_orders(model, [letter], margin)[0]


def check_orders(
    model: CharacterModel, letters: Sequence[Prepared], margin: float = MARGIN_NATS
) -> list[OrderCheck]:
    """check_order for many letters (the rearrangements of all letters scored in one batch per
    stroke count). A letter is ok exactly when its stroke count is usual and its `gap` is at
    most `margin` nats per stroke."""
    usual = {
        int(S): float(p)
        for S, p in zip(model.stroke_counts_, model.stroke_count_probs_, strict=True)
    }
    flat: list[Prepared] = []
    spans: list[tuple[int, list[Way]]] = []
    for p in letters:
        ws = ways(p.n_strokes, dots(p)) if p.n_strokes in usual else []
        spans.append((len(flat), ws))
        flat += [rearrange(p, w) for w in ws]
    with one_blas_thread():  # many small products: threads slow them down
        scores = model.score_samples(flat) if flat else np.zeros(0)
    out = []
    for p, (at, ws) in zip(letters, spans, strict=True):
        pts = stroke_points(p.strokes)  # (S, 100, 2)
        lo, hi = pts.reshape(-1, 2).min(0), pts.reshape(-1, 2).max(0)

        def box(q: np.ndarray, lo: np.ndarray = lo, hi: np.ndarray = hi) -> tuple[float, float]:
            u = (q - lo) / np.maximum(hi - lo, 1e-9)
            return float(u[0]), float(u[1])

        start = pts[0, 0]
        if not ws:
            out.append(
                OrderCheck(
                    p.char, p.n_strokes, False, usual, None, None, 0.0, box(start),
                    start_label(start, lo, hi), None, None, None, -math.inf, -math.inf,
                )
            )  # fmt: skip
            continue
        L = scores[at : at + len(ws)]
        S = p.n_strokes
        gap = float((L.max() - L[0]) / S) if np.isfinite(L[0]) else math.inf
        right = bool(gap <= margin)
        best = 0 if right else int(np.argmax(L))
        way = ws[best]
        post = float(np.exp(L[0] / S - logsumexp(L / S))) if np.isfinite(L[0]) else 0.0
        order_ok = right or way.order == tuple(range(p.n_strokes))
        direction_ok = right or _as_written(way)[1] == [False] * p.n_strokes
        first = way.order[0]
        i_start = pts[first, -1] if way.reversed[0] else pts[first, 0]
        out.append(
            OrderCheck(
                p.char, p.n_strokes, True, usual, order_ok, direction_ok, post, box(start),
                start_label(start, lo, hi), way, box(i_start), start_label(i_start, lo, hi),
                float(L[0]), float(L[best]), gap,
            )
        )  # fmt: skip
    return out


def choose_margin(
    real_gaps: Sequence[float], mistake_gaps: Sequence[float], margins: Sequence[float] = MARGINS
) -> tuple[float, float, float]:
    """The margin (of `margins`) maximizing min(accuracy, detection) on validation letters:
    accuracy is the share of `real_gaps` at most the margin (judged right), detection the
    share of `mistake_gaps` above it (flagged); ties go to the larger accuracy + detection,
    then the smaller margin. Returns (margin, accuracy, detection). Give it gaps of letters
    the reported figures are not measured on."""
    real, bad = np.asarray(real_gaps, float), np.asarray(mistake_gaps, float)
    if not len(real) or not len(bad):
        raise ValueError("choose_margin needs real letters and mistakes to choose on")
    m = np.asarray(margins, float)
    acc = (real[None, :] <= m[:, None]).mean(1)
    det = (bad[None, :] > m[:, None]).mean(1)
    i = max(range(len(m)), key=lambda k: (min(acc[k], det[k]), acc[k] + det[k], -m[k]))
    return float(m[i]), float(acc[i]), float(det[i])


def mistake(p: Prepared, rng: np.random.Generator) -> Prepared | None:
    """The letter with a seeded order or direction mistake a child makes: one stroke (not a
    dot) traced backwards, or (half the time, with two strokes or more) the strokes in another
    order; None when every stroke is a dot."""
    S, dot = p.n_strokes, dots(p)
    lines = [j for j in range(S) if not dot[j]]
    ident = tuple(range(S))
    if S > 1 and (not lines or rng.random() < 0.5):
        others = [o for o in itertools.permutations(ident) if o != ident]
        return rearrange(p, Way(others[int(rng.integers(len(others)))], (False,) * S))
    if not lines:
        return None
    j = lines[int(rng.integers(len(lines)))]
    return rearrange(p, Way(ident, tuple(i == j for i in ident)))

"""Word layout learned from real words: baseline, x-height, letter sizes, spacing, joins, timing.

All lengths are in x-heights (the height of a, c, e, m, n, o, r, s, u, v, w, x, z above the
baseline), so donors with different tablets and hand sizes pool. Learned from UNIPEN words
(quill.datasets.unipen_words), where the letters inside a word are *not* segmented, by this
estimate of each letter's box:

1. Slicing by advances. A word's ink spans [x0, x1]; letter i gets the slice of width
   proportional to its advance w_c + g (ink width plus the gap after it), starting from
   w_c = 1 for every letter. Its box is the ink of its slice: top and bottom the 97th and 3rd
   percentiles of the slice's y (robust to a neighbour's overhang).
2. Lines. The word's baseline is the median bottom of its letters that sit on the baseline
   (all but g j p q y f), its x-line the median top of its x-height letters; the x-height is
   their difference (words with no letter of either kind teach nothing).
3. Sizes. Per letter, the median over words of top and bottom, in x-heights above the
   baseline (ascenders reach about 1.4-1.7, descenders about -0.5 to -1). Capitals are not
   measured: they occur only word-initially and in all-capital words (which have no x-height
   letter), and their slices came out unreliable (H, M, N below one x-height); they take the
   ascenders' box, CAP_WIDTH x-letter widths wide.
4. Spacing. The gap g is measured where people lift the pen between letters: consecutive
   strokes (in time) of a word that do not overlap in x, both at least half an x-height tall
   (no dots, no bars), closer than 1.5 x-heights; g is their median gap.
5. Widths. With g fixed, each letter's ink width w_c is the bounded least-squares fit of
   every word's width: W / xh = sum_i w_{c_i} + (n - 1) g. Steps 1-5 run ROUNDS times, each
   slicing with the widths of the last.
6. Joins. In cursive words (set 6, lowercase), a word's pen-down stroke count is
   sum_i k_{c_i} - sum_{i<n} j_{c_i}: k_c strokes per letter, j_c the chance that a writer
   joins letter c to the next without lifting the pen. Both per-letter unknowns come from one
   bounded least-squares fit over the words (k in [1, 3], j in [0, 1]); j says where a person
   joins (after a, c, e, ... mostly; after capitals and o less).
7. Within a word: the spread of the baseline (sd of the bottoms of baseline letters) and of
   the x-height (sd of the tops of x-height letters), in x-heights, medians over words; the
   median pen-up time between strokes and the median pen-down speed (path length in
   x-heights per second) of timed words, which time the connecting strokes.

A letter the data never measured takes the median box of its class (x-height, ascender,
descender, capital). The layout is a small JSON document (`words-layout.json` beside the
character snapshots, never pickle), validated when read.
"""

from __future__ import annotations

import json
import statistics
from collections.abc import Sequence
from pathlib import Path

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, PrivateAttr, ValidationError
from scipy.optimize import lsq_linear

from quill.blas import one_blas_thread
from quill.errors import QuillError
from quill.samples import Sample
from quill.snapshot import write_atomic

__all__ = [
    "LAYOUT_FILE",
    "FORMAT",
    "ROUNDS",
    "MAX_WORDS",
    "RIDGE",
    "CAP_WIDTH",
    "X_LETTERS",
    "DESCENDERS",
    "ASCENDERS",
    "LayoutError",
    "LetterBox",
    "WordLayout",
    "letter_class",
    "fit_layout",
    "save_layout",
    "load_layout",
    "layout_path",
]

LAYOUT_FILE = "words-layout.json"
FORMAT = "quill.word_layout"
ROUNDS = 3
X_LETTERS = frozenset("acemnorsuvwxz")
DESCENDERS = frozenset("gjpqy")
ASCENDERS = frozenset("bdfhklt")
_OFF_BASELINE = DESCENDERS | {"f"}  # f descends in many cursive hands
_Q_TOP, _Q_BOTTOM = 0.97, 0.03
_MIN_SLICE_POINTS = 3
_MAX_GAP_XH = 1.5
MAX_WORDS = 8000  # words a fit reads by default (the estimates settle well before)
CAP_WIDTH = 1.2  # a capital's width in x-letter widths (a prior: capitals are not measured)
RIDGE = 50.0  # words' worth of evidence that a letter is one x-height wide
_MIN_PEN_UP_S = 0.02  # shorter pen-up "times" are one sampling period: not recorded


class LayoutError(QuillError, ValueError):
    """A word layout file that is missing, malformed, or cannot be learned from the data."""

    code = "bad_layout"


class LetterBox(BaseModel):
    """One letter's box in a word, in x-heights: top and bottom above the baseline, ink width;
    `n` words measured it (0: its class's median)."""

    model_config = ConfigDict(extra="forbid", frozen=True)
    top: float = Field(gt=-2.0, le=4.0)
    bottom: float = Field(ge=-3.0, lt=2.0)
    width: float = Field(gt=0.0, le=5.0)
    n: int = Field(default=0, ge=0)


class WordLayout(BaseModel):
    """What `fit_layout` learned (module docstring); lengths in x-heights."""

    model_config = ConfigDict(extra="forbid", frozen=True)
    format: str = FORMAT
    format_version: int = 1
    letters: dict[str, LetterBox]
    classes: dict[str, LetterBox]  # "x", "ascender", "descender", "capital"
    gap: float = Field(ge=0.0, le=2.0)  # ink gap between letters at a pen lift
    spacing: float = Field(ge=-0.5, le=1.5)  # mean advance beyond the letters' widths
    join: dict[str, float]  # chance of joining letter c to the next in cursive words
    strokes: dict[str, float]  # pen-down strokes per letter (k_c of the join fit)
    baseline_sd: float = Field(ge=0.0, le=1.0)
    x_height_sd: float = Field(ge=0.0, le=1.0)
    pen_up_s: float = Field(gt=0.0, le=5.0)
    speed_xh_per_s: float = Field(gt=0.0, le=1000.0)
    x_height_mm: float = Field(gt=0.0, le=100.0)  # median over the words, as recorded
    n_words: int = Field(ge=1)
    # per letter (top, bottom, joins_after), memoized for word synthesis's hot path; valid
    # while `letters`, `classes` and `join` are the objects it was built from (model_copy)
    _memo: tuple | None = PrivateAttr(default=None)

    def __eq__(self, other: object) -> bool:
        """Equal fields (pydantic would also compare the memo, a cache, not the value)."""
        if not isinstance(other, WordLayout):
            return NotImplemented
        return self.__dict__ == other.__dict__

    def placement(self, char: str) -> tuple[float, float, bool]:
        """(top, bottom, joins_after(char)) of a letter, computed once per layout."""
        memo = self._memo
        if (
            memo is None
            or memo[0] is not self.letters
            or memo[1] is not self.classes
            or (memo[2] is not self.join)
        ):
            memo = self._memo = (self.letters, self.classes, self.join, {})
        got = memo[3].get(char)
        if got is None:
            b = self.box(char)
            got = memo[3][char] = (float(b.top), float(b.bottom), self.joins_after(char))
        return got

    def box(self, char: str) -> LetterBox:
        """The letter's box: measured, else its class's median."""
        return self.letters.get(char) or self.classes[letter_class(char)]

    def joins_after(self, char: str) -> bool:
        """True where a person joins `char` to the next letter (j_c >= 0.5 in cursive words;
        letters never measured: the median j of their class's letters)."""
        if char in self.join:
            return self.join[char] >= 0.5
        same = [j for c, j in self.join.items() if letter_class(c) == letter_class(char)]
        return bool(same) and float(np.median(same)) >= 0.5


def letter_class(char: str) -> str:
    """x, ascender, descender or capital (digits and other symbols count as capitals)."""
    if char in X_LETTERS or char == "i":
        return "x"
    if char in DESCENDERS:
        return "descender"
    if char in ASCENDERS:
        return "ascender"
    return "capital"


# ---------------------------------------------------------------- fitting


class _Word:
    """One real word's ink, ready for slicing."""

    def __init__(self, s: Sample) -> None:
        self.text = s.char
        self.x = np.concatenate([st.x for st in s.strokes])
        self.y = np.concatenate([st.y for st in s.strokes])
        self.strokes = s.strokes
        self.cursive = "/6/" in f"/{s.sample_id}"
        self.order = np.argsort(self.x, kind="stable")
        self.xs = self.x[self.order]


def _slice_boxes(w: _Word, adv: np.ndarray) -> np.ndarray | None:
    """(n, 2) top, bottom of each letter's slice (NaN where too few points), or None."""
    x0, x1 = w.xs[0], w.xs[-1]
    if x1 - x0 <= 0:
        return None
    n = len(adv)
    edges = x0 + (x1 - x0) * (np.cumsum(adv)[:-1] / adv.sum())
    sid = np.searchsorted(edges, w.xs, side="right")  # slice of each point (x-sorted)
    ys = w.y[w.order]
    order = np.lexsort((ys, sid))
    counts = np.bincount(sid, minlength=n)
    first = np.concatenate([[0], np.cumsum(counts)[:-1]])
    out = np.full((n, 2), np.nan)
    ok = counts >= _MIN_SLICE_POINTS
    for col, q in ((0, _Q_TOP), (1, _Q_BOTTOM)):  # nearest-rank percentiles
        at = first + np.round(q * np.maximum(counts - 1, 0)).astype(int)
        out[ok, col] = ys[order[at[ok]]]
    return out


def _lines(text: str, boxes: np.ndarray) -> tuple[float, float] | None:
    """(baseline, x-height) of a word from its letters' slice boxes, or None."""
    chars = list(text)
    base = [b[1] for c, b in zip(chars, boxes, strict=True) if c not in _OFF_BASELINE]
    xtop = [b[0] for c, b in zip(chars, boxes, strict=True) if c in X_LETTERS]
    base = [v for v in base if v == v]  # not NaN
    xtop = [v for v in xtop if v == v]
    if not base or not xtop:
        return None
    b = float(statistics.median(base))
    xh = float(statistics.median(xtop)) - b
    return (b, xh) if xh > 0 else None


def _pen_lift_gaps(w: _Word, xh: float) -> list[float]:
    """Gaps (x-heights) between consecutive strokes that do not overlap in x (module doc, 4)."""
    out = []
    for a, b in zip(w.strokes[:-1], w.strokes[1:], strict=False):
        if np.ptp(a.y) < 0.5 * xh or np.ptp(b.y) < 0.5 * xh:
            continue
        gap = (b.x.min() - a.x.max()) / xh
        if 0.0 < gap < _MAX_GAP_XH:
            out.append(float(gap))
    return out


def _fit_widths(
    words: list[_Word], xhs: np.ndarray, alphabet: list[str]
) -> tuple[dict[str, float], float]:
    """Ink width per letter and the mean spacing (module doc, 5): bounded least squares of
    the lowercase words' widths, W / xh = sum_i w_{c_i} + (n - 1) s, shrunk toward w = 1 by
    RIDGE words' worth of evidence; then each capital's width as the median, over the words it
    starts, of what the rest of the word leaves of W."""
    lower = sorted({c for w in words for c in w.text if c.islower()})
    col = {c: i for i, c in enumerate(lower)}
    rows = [(w, xh) for w, xh in zip(words, xhs, strict=True) if w.text.islower()]
    A = np.zeros((len(rows) + len(lower), len(lower) + 1))
    b = np.zeros(len(A))
    for r, (w, xh) in enumerate(rows):
        for c in w.text:
            A[r, col[c]] += 1.0
        A[r, -1] = len(w.text) - 1
        b[r] = (w.xs[-1] - w.xs[0]) / xh
    ridge = np.sqrt(RIDGE)
    A[len(rows) :, :-1] = ridge * np.eye(len(lower))
    b[len(rows) :] = ridge
    lo, hi = np.r_[np.full(len(lower), 0.2), -0.5], np.r_[np.full(len(lower), 4.0), 1.5]
    x = lsq_linear(A, b, bounds=(lo, hi), method="trf", lsq_solver="exact").x
    width = dict(zip(lower, x[:-1].tolist(), strict=True))
    spacing = float(x[-1])
    caps: dict[str, list[float]] = {}
    for w, xh in zip(words, xhs, strict=True):
        rest = w.text[1:]
        if w.text[0].isupper() and rest.islower() and all(c in width for c in rest):
            left = (w.xs[-1] - w.xs[0]) / xh - sum(width[c] for c in rest) - len(rest) * spacing
            caps.setdefault(w.text[0], []).append(left)
    for c in alphabet:
        if c not in width:
            got = caps.get(c, [])
            width[c] = float(np.clip(np.median(got), 0.2, 4.0)) if len(got) >= 5 else 1.2
    return width, spacing


def _fit_joins(words: list[_Word]) -> tuple[dict[str, float], dict[str, float]]:
    """(j_c, k_c) of the join model (module doc, 6) from lowercase cursive words."""
    cursive = [w for w in words if w.cursive and w.text.islower() and len(w.text) >= 2]
    alphabet = sorted({c for w in cursive for c in w.text})
    if len(cursive) < 2 * len(alphabet) or not alphabet:
        return {}, {}
    col = {c: i for i, c in enumerate(alphabet)}
    n = len(alphabet)
    A = np.zeros((len(cursive), 2 * n))
    b = np.empty(len(cursive))
    for r, w in enumerate(cursive):
        for i, c in enumerate(w.text):
            A[r, col[c]] += 1.0  # k_c
            if i < len(w.text) - 1:
                A[r, n + col[c]] -= 1.0  # - j_c
        b[r] = len(w.strokes)
    lo = np.r_[np.ones(n), np.zeros(n)]
    hi = np.r_[np.full(n, 3.0), np.ones(n)]
    x = lsq_linear(A, b, bounds=(lo, hi), method="trf", lsq_solver="exact").x
    k = dict(zip(alphabet, np.round(x[:n], 4).tolist(), strict=True))
    j = dict(zip(alphabet, np.round(x[n:], 4).tolist(), strict=True))
    return j, k


def fit_layout(
    samples: Sequence[Sample],
    rounds: int = ROUNDS,
    max_words: int | None = MAX_WORDS,
    random_state: int = 0,
) -> WordLayout:
    """Learn a WordLayout from real words (`Sample.char` the word; module docstring), from at
    most `max_words` of them (a seeded choice; None: all)."""
    with one_blas_thread():  # small least-squares problems: threads only cost
        return _fit_layout(samples, rounds, max_words, random_state)


def _fit_layout(
    samples: Sequence[Sample],
    rounds: int = ROUNDS,
    max_words: int | None = MAX_WORDS,
    random_state: int = 0,
) -> WordLayout:
    """Learn a WordLayout from real words (`Sample.char` the word; module docstring), from at
    most `max_words` of them (a seeded choice; None: all)."""
    usable = [s for s in samples if s.char.isalpha() and s.strokes]
    if max_words is not None and len(usable) > max_words:
        pick = np.sort(np.random.default_rng(random_state).permutation(len(usable))[:max_words])
        usable = [usable[i] for i in pick]
    words = [_Word(s) for s in usable]
    if not words:
        raise LayoutError("no words to learn a layout from (give UNIPEN words, sets 6/7)")
    alphabet = sorted({c for w in words for c in w.text})
    width = dict.fromkeys(alphabet, 1.0)
    gap = spacing = 0.0
    for r in range(rounds):
        last = r == rounds - 1
        kept, xhs, bases, gaps = [], [], [], []
        tops: dict[str, list[float]] = {}
        bottoms: dict[str, list[float]] = {}
        sd_base, sd_x = [], []
        for w in words:
            adv = np.array([width[c] + spacing for c in w.text])
            boxes = _slice_boxes(w, adv)
            lines = None if boxes is None else _lines(w.text, boxes)
            if lines is None:
                continue
            base, xh = lines
            kept.append(w)
            xhs.append(xh)
            bases.append(base)
            rel = (boxes - base) / xh
            for c, (t, bt) in zip(w.text, rel, strict=True):
                if np.isfinite(t):
                    tops.setdefault(c, []).append(t)
                    bottoms.setdefault(c, []).append(bt)
            on_base = [bt for c, (_, bt) in zip(w.text, rel, strict=True) if c not in _OFF_BASELINE]
            x_tops = [t for c, (t, _) in zip(w.text, rel, strict=True) if c in X_LETTERS]
            if last and len(on_base) >= 3:
                sd_base.append(_robust_sd(on_base))
            if last and len(x_tops) >= 3:
                sd_x.append(_robust_sd(x_tops))
            if last:
                gaps.extend(_pen_lift_gaps(w, xh))
        if not kept:
            raise LayoutError("no word had both a baseline letter and an x-height letter")
        width, spacing = _fit_widths(kept, np.array(xhs), alphabet)
    gap = float(np.median(gaps)) if gaps else 0.2
    letters = {  # capitals: module docstring, 3
        c: LetterBox(
            top=float(np.median(tops[c])),
            bottom=float(np.median(bottoms[c])),
            width=round(width[c], 4),
            n=len(tops[c]),
        )
        for c in sorted(tops)
        if len(tops[c]) >= 5 and not c.isupper()
    }
    classes = {}
    for name in ("x", "ascender", "descender"):
        members = [b for c, b in letters.items() if letter_class(c) == name]
        if not members:
            members = list(letters.values())
        classes[name] = LetterBox(
            top=float(np.median([b.top for b in members])),
            bottom=float(np.median([b.bottom for b in members])),
            width=float(np.median([b.width for b in members])),
        )
    asc = classes["ascender"]
    classes["capital"] = LetterBox(top=asc.top, bottom=0.0, width=classes["x"].width * CAP_WIDTH)
    join, strokes = _fit_joins(kept)
    pen_up, speed = _timing(kept, np.array(xhs))
    return WordLayout(
        letters=letters,
        classes=classes,
        gap=round(gap, 4),
        spacing=round(spacing, 4),
        join=join,
        strokes=strokes,
        baseline_sd=float(np.median(sd_base)) if sd_base else 0.05,
        x_height_sd=float(np.median(sd_x)) if sd_x else 0.05,
        pen_up_s=pen_up,
        speed_xh_per_s=speed,
        x_height_mm=float(np.median(xhs)),
        n_words=len(kept),
    )


def _robust_sd(values: list[float]) -> float:
    """1.4826 x the median absolute deviation (the sd of a normal sample, robust to strays)."""
    v = [x for x in values if x == x]  # not NaN
    if not v:
        return 0.0
    m = statistics.median(v)
    return 1.4826 * statistics.median([abs(x - m) for x in v])


def _timing(words: list[_Word], xhs: np.ndarray) -> tuple[float, float]:
    """Median pen-up time between strokes, median pen-down speed (x-heights/s), timed words."""
    ups, speeds = [], []
    for w, xh in zip(words, xhs, strict=True):
        if any(s.t is None for s in w.strokes):
            continue
        ups.extend(b.t[0] - a.t[-1] for a, b in zip(w.strokes[:-1], w.strokes[1:], strict=False))
        dur = sum(float(s.t[-1] - s.t[0]) for s in w.strokes)
        path = sum(float(np.hypot(np.diff(s.x), np.diff(s.y)).sum()) for s in w.strokes)
        if dur > 0:
            speeds.append(path / xh / dur)
    ups = [u for u in ups if u > _MIN_PEN_UP_S]
    return (
        float(np.median(ups)) if ups else 0.25,
        float(np.median(speeds)) if speeds else 10.0,
    )


# ---------------------------------------------------------------- storage


def layout_path(model_dir: Path) -> Path:
    """Where a model folder keeps its word layout."""
    return Path(model_dir) / LAYOUT_FILE


def save_layout(layout: WordLayout, model_dir: Path) -> Path:
    """Write the layout as JSON beside the snapshots (atomically)."""
    path = layout_path(model_dir)
    write_atomic(path, layout.model_dump_json(indent=1).encode())
    return path


def load_layout(model_dir_or_file: Path) -> WordLayout:
    """Read and validate a layout (a model folder or the file itself); LayoutError if absent
    or malformed, saying how to make one."""
    path = Path(model_dir_or_file)
    if path.is_dir():
        path = layout_path(path)
    try:
        raw = path.read_bytes()
    except FileNotFoundError:
        raise LayoutError(
            f"no word layout at {path}; learn one with `quill layout --out {path.parent}`"
        ) from None
    try:
        layout = WordLayout.model_validate_json(raw)
    except (ValidationError, json.JSONDecodeError) as exc:
        raise LayoutError(f"{path}: not a word layout ({exc.__class__.__name__})") from None
    if layout.format != FORMAT or layout.format_version != 1:
        raise LayoutError(f"{path}: format {layout.format} v{layout.format_version} unknown")
    return layout

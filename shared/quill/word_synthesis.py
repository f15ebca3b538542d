"""Word synthesis: letters of one writer laid on a common baseline, optionally joined.

Each letter is drawn by its own character model: the word's natural letters together in one
batch (quill.letter_bank, the same draw as quill.synthesis.draw), a deformed letter alone by
quill.synthesis.draw (its named deformities applied to that letter only; the others' draws do
not change). Every letter is then given the word's one style: a single style map
A = I + E, E ~ N(0, style_noise^2) per entry, drawn once per word and applied to every
letter (points p -> A p, covariances C -> A C A^T), as one writer slants and stretches all
their letters alike; the same neatness (`noise`) and x-height for all of them. The layout
(quill.word_layout, learned from real words) sizes and places them, in x-heights xh:

- letter c is scaled uniformly (its own proportions kept) to the height top_c - bottom_c
  (i and j: their first stroke, the stem, to it; the dot rides above),
  times exp(N(0, x_height_sd / 2)) (a writer's x-height wanders a little within a word; half
  the learned spread, which also holds the estimate's own slicing noise), times 2**a for a
  `size` deformity of amount a (the letter stays too large or small on purpose);
- its box bottom sits at bottom_c (+ N(0, baseline_sd / 2)) above the common baseline;
- letters follow left to right, `gap` (the learned ink gap at a pen lift) apart; no two
  letters' boxes overlap unless a deformity moves a letter's strokes.

With `join`, letter i is joined to letter i+1 where the layout says people join after
that letter (j_c >= 0.5 in cursive words) and the next one is lowercase: one sigma-lognormal
stroke (quill.lognormal; a circular arc of length D turning by JOIN_TURN, concave up, with
sigma JOIN_SIGMA, its speed peak early and its tail long, as in people's strokes) carries the
pen from the end of letter i's last stroke to the start of
letter i+1's first, timed by the learned pen speed (x-heights per second), and the three
become one pen-down stroke. Elsewhere the pen lifts for the learned pen-up time.

Time stamps run through the whole word; the word's origin is the lower left of its box.
`WordResult.letters` holds each letter alone (its own strokes, in the word's frame, no
connector): the cut at the known boundaries that legibility checks read.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from dataclasses import dataclass

import numpy as np

from quill import letter_bank
from quill import lognormal as lgn
from quill.character_model import CharacterModel
from quill.deformities import Deformity, LetterDeformity, normalize
from quill.errors import QuillError
from quill.messages.trajectory import Trajectory
from quill.placement import PEN_UP_GAP_S
from quill.synthesis import NOISE, STYLE_NOISE, draw
from quill.word_layout import WordLayout

__all__ = [
    "MAX_WORD_LETTERS",
    "JOIN_TURN",
    "JOIN_SIGMA",
    "DEFAULT_X_HEIGHT_MM",
    "WordError",
    "LetterDeformity",
    "WordResult",
    "synthesize_word",
]

MAX_WORD_LETTERS = 16
JOIN_TURN = 0.8  # rad: a connecting arc turns counter-clockwise (concave up) by this much
JOIN_SIGMA = 0.3  # log-time spread of the connecting stroke's one lognormal
JOIN_POINTS = 30
DEFAULT_X_HEIGHT_MM = 10.0
_JITTER_SHARE = 0.5
_JOIN_TAIL = 4.75  # Phi(4.75) = 1 - 1e-6
DOTTED = frozenset("ij")  # the layout measured their stems (a dot is too little ink to count)


class WordError(QuillError, ValueError):
    """A word that cannot be synthesized (no model of a letter, too long, bad deformity)."""

    code = "invalid"

    def __init__(self, message: str, code: str = "invalid") -> None:
        super().__init__(message, code=code)


@dataclass(frozen=True)
class WordResult:
    """The word (one trajectory, joins merged into pen-down strokes), which boundaries were
    joined, the baseline and x-height (mm), and each letter alone in the word's frame
    (`letters()`, built on demand)."""

    word: Trajectory
    joined: list[bool]
    baseline_mm: float
    x_height_mm: float
    letter_strokes: list[list[tuple]]  # per letter, its strokes' (t, points, covariances)

    def letters(self) -> list[Trajectory]:
        """Each letter alone (its own strokes, no connector), in the word's frame and clock."""
        return [
            Trajectory.from_points(c, [_row(t, p, C) for t, p, C in own])
            for c, own in zip(self.word.char, self.letter_strokes, strict=True)
        ]


def _specs(deform: Iterable[LetterDeformity], n: int) -> list[list[Deformity]]:
    """Per letter, its deformities (word-wide ones apply to every letter)."""
    out: list[list[Deformity]] = [[] for _ in range(n)]
    for d in deform:
        if d.index is not None and not 0 <= d.index < n:
            raise WordError(f"deformity index {d.index} is outside the word's {n} letters")
        for i in range(n) if d.index is None else [d.index]:
            out[i].append(d.deformity)
    return [normalize(s) for s in out]


def _size_factor(specs: list[Deformity]) -> float:
    return float(np.prod([2.0**d.amount for d in specs if d.kind == "size"]))


def _connector(p0: np.ndarray, p1: np.ndarray, duration: float) -> np.ndarray:
    """(JOIN_POINTS, 2) points of one lognormal arc from p0 to p1 (module docstring)."""
    chord = p1 - p0
    L = float(np.hypot(*chord))
    if L < 1e-9:
        return np.repeat(p0[None], JOIN_POINTS, 0)
    alpha = float(np.arctan2(chord[1], chord[0]))
    half = 0.5 * JOIN_TURN
    D = L * half / np.sin(half)  # arc length whose chord is L
    mu = np.log(duration) - _JOIN_TAIL * JOIN_SIGMA  # done to 1 - 1e-6 of D by `duration`
    params = np.array([[D, 0.0, mu, JOIN_SIGMA, alpha - half, alpha + half]])
    t = np.linspace(0.0, duration, JOIN_POINTS)
    pts = lgn.positions(params, p0, t)
    pts += (p1 - pts[-1]) * (t / duration)[:, None]  # the last 1e-6 of D: closed exactly
    return pts


def synthesize_word(
    models: Mapping[str, CharacterModel],
    layout: WordLayout,
    word: str,
    seed: int | None = None,
    deform: Iterable[LetterDeformity] = (),
    x_height_mm: float | None = None,
    speed: float = 1.0,
    join: bool = False,
    noise: float | None = None,
    style_noise: float | None = None,
) -> WordResult:
    """One word in mm (module docstring); WordError if a letter has no model."""
    if not 1 <= len(word) <= MAX_WORD_LETTERS:
        raise WordError(f"a word has 1..{MAX_WORD_LETTERS} letters; got {len(word)}")
    missing = sorted({c for c in word if c not in models})
    if missing:
        have = "".join(sorted(models))
        raise WordError(
            f"no model of {', '.join(map(repr, missing))} for {word!r} (has: {have or 'none'})",
            code="unknown_char",
        )
    if speed <= 0:
        raise WordError("speed must be > 0")
    n = len(word)
    specs = _specs(deform, n)
    rng = np.random.default_rng(seed)
    sd = STYLE_NOISE if style_noise is None else style_noise
    A = np.eye(2) + sd * rng.standard_normal((2, 2))  # the word's one style map
    seeds = rng.integers(0, 2**63 - 1, size=n)
    xh = DEFAULT_X_HEIGHT_MM if x_height_mm is None else float(x_height_mm)
    jitter = rng.standard_normal((n, 2)) * _JITTER_SHARE
    letter_models = [models[c] for c in word]
    drawn = letter_bank.draw_letters(  # undeformed letters: one batched draw
        letter_models, rng, [not s for s in specs], NOISE if noise is None else noise
    )
    pts_l, cov_l, dur_l = [], [], []
    for i in range(n):
        d = drawn[i]
        if d is None:  # deformed (or no kinematic anchors): the letter's own draw
            one = draw(letter_models[i], 1, int(seeds[i]), specs[i], noise, style_noise=0.0)[0]
            d = (np.stack(one.strokes), np.stack(one.covs), np.asarray(one.durations, float))
        pts_l.append(d[0])
        cov_l.append(d[1])
        dur_l.append(d[2])
    counts = np.array([len(p) for p in pts_l])
    first = np.cumsum(counts) - counts  # each letter's first stroke
    of = np.repeat(np.arange(n), counts)  # each stroke's letter
    pts = np.concatenate(pts_l) @ A.T  # (N, 100, 2)
    AA = (A[:, None, :, None] * A[None, :, None, :]).reshape(4, 4)  # A (x) A
    covs = (np.concatenate(cov_l).reshape(len(pts), -1, 4) @ AA.T).reshape(len(pts), -1, 2, 2)
    T = np.concatenate(dur_l) / speed

    # the layout, for all letters at once (module docstring)
    place = np.array([layout.placement(c)[:2] for c in word])  # (n, 2) top, bottom
    s_lo, s_hi = pts.min(1), pts.max(1)  # (N, 2) per stroke
    lo = np.minimum.reduceat(s_lo, first, axis=0)
    hi = np.maximum.reduceat(s_hi, first, axis=0)
    dotted = np.array([c in DOTTED for c in word])  # i, j: sized by the stem, the dot above
    body_lo = np.where(dotted, s_lo[first, 1], lo[:, 1])
    body_hi = np.where(dotted, s_hi[first, 1], hi[:, 1])
    size = np.array([_size_factor(s) for s in specs]) if any(specs) else 1.0
    height = (place[:, 0] - place[:, 1]) * np.exp(jitter[:, 0] * layout.x_height_sd)
    k = height * xh * size / np.maximum(body_hi - body_lo, 1e-9)
    bottom = (place[:, 1] + jitter[:, 1] * layout.baseline_sd) * xh
    advance = (hi[:, 0] - lo[:, 0]) * k + layout.gap * xh
    cursor = np.cumsum(advance) - advance
    shift = np.column_stack([cursor - lo[:, 0] * k, bottom - body_lo * k])
    pts = pts * k[of, None, None] + shift[of, None, :]
    covs = covs * (k * k)[of, None, None, None]

    joined = [join and layout.placement(word[i])[2] and word[i + 1].islower() for i in range(n - 1)]
    return _assemble(word, pts, covs, T, first, joined, layout, xh, speed)


def _assemble(word, pts, covs, T, first, joined, layout: WordLayout, xh, speed) -> WordResult:
    """Time-stamp the strokes through the word, merge joins, shift to the box's lower left."""
    origin = pts.reshape(-1, 2).min(0)
    pts = pts - origin
    N, n_pts = pts.shape[:2]
    last = np.append(first[1:], N) - 1  # each letter's last stroke
    gap = np.full(N, PEN_UP_GAP_S / speed)  # pen up after each stroke
    gap[last] = layout.pen_up_s / speed
    joins = [i for i, j in enumerate(joined) if j]
    conns = {}
    for i in joins:  # the connector takes the pen-up's place
        a, b = last[i], first[i + 1]
        conns[i] = _join(pts[a, -1], pts[b, 0], covs[a, -1], covs[b, 0], layout, xh, speed)
        gap[a] = conns[i][0][-1]
    step = T + gap
    t0 = np.cumsum(step) - step
    t = t0[:, None] + T[:, None] * np.linspace(0.0, 1.0, n_pts)[None]
    cov3 = np.stack([covs[..., 0, 0], covs[..., 0, 1], covs[..., 1, 1]], axis=-1)
    rows = [(t[s], pts[s, :, 0], pts[s, :, 1], cov3[s]) for s in range(N)]
    for i in reversed(joins):  # a's last stroke, the connector and b's first: one stroke
        a = last[i]
        ct, cp, cc = conns[i]
        ct = ct + t[a, -1]
        c3 = np.stack([cc[:, 0, 0], cc[:, 0, 1], cc[:, 1, 1]], axis=-1)
        ra, rb = rows[a], rows[a + 1]
        rows[a : a + 2] = [
            (
                np.concatenate([ra[0], ct[1:-1], rb[0]]),
                np.concatenate([ra[1], cp[1:-1, 0], rb[1]]),
                np.concatenate([ra[2], cp[1:-1, 1], rb[2]]),
                np.concatenate([ra[3], c3[1:-1], rb[3]]),
            )
        ]
    word_traj = Trajectory.from_points(word, rows)
    letters = [
        [(t[s], pts[s], covs[s]) for s in range(f, e + 1)] for f, e in zip(first, last, strict=True)
    ]
    return WordResult(word_traj, list(joined), float(-origin[1]), xh, letters)


def _join(p0, p1, C0, C1, layout: WordLayout, xh: float, speed: float):
    """Times from 0, points and covariances of the connecting stroke from p0 to p1."""
    dist = float(np.hypot(*(p1 - p0)))
    duration = max(dist / (layout.speed_xh_per_s * xh) / speed, 0.02)
    pts = _connector(p0, p1, duration)
    w = np.linspace(0.0, 1.0, JOIN_POINTS)[:, None, None]
    covs = (1 - w) * C0[None] + w * C1[None]
    return np.linspace(0.0, duration, JOIN_POINTS), pts, covs


def _row(t: np.ndarray, p: np.ndarray, C: np.ndarray):
    """(t, x, y, cov rows [sxx, sxy, syy]) for Trajectory.from_points."""
    return t, p[:, 0], p[:, 1], np.column_stack([C[:, 0, 0], C[:, 0, 1], C[:, 1, 1]])

"""Word synthesis: letters of one writer laid on a common baseline, optionally joined.

Each letter is drawn by its own character model (quill.synthesis.draw, its named deformities
applied to that letter only) and then given the word's one style: a single style map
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

from quill import lognormal as lgn
from quill.character_model import CharacterModel
from quill.deformities import Deformity, LetterDeformity, normalize
from quill.errors import QuillError
from quill.messages.trajectory import Trajectory
from quill.placement import PEN_UP_GAP_S
from quill.synthesis import STYLE_NOISE, draw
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
    AA = np.kron(A, A)  # vec(A C A^T) = (A (x) A) vec(C)

    placed: list[list[tuple[np.ndarray, np.ndarray, np.ndarray]]] = []  # per letter: pts, cov, T
    cursor = 0.0
    for i, c in enumerate(word):
        d = draw(models[c], 1, int(seeds[i]), specs[i], noise, style_noise=0.0)[0]
        pts = [p @ A.T for p in d.strokes]
        covs = [(C.reshape(-1, 4) @ AA.T).reshape(-1, 2, 2) for C in d.covs]
        allp = np.concatenate(pts)
        lo, hi = allp.min(0), allp.max(0)
        box = layout.box(c)
        height = (box.top - box.bottom) * np.exp(jitter[i, 0] * layout.x_height_sd)
        body = pts[0] if c in DOTTED else allp  # i, j: sized by the stem, the dot above it
        own_h = float(np.ptp(body[:, 1]))
        k = height * xh * _size_factor(specs[i]) / max(own_h, 1e-9)
        lo = np.array([lo[0], body[:, 1].min()])
        bottom = (box.bottom + jitter[i, 1] * layout.baseline_sd) * xh
        shift = np.array([cursor, bottom]) - lo * k
        T = np.asarray(d.durations, float) / speed
        placed.append(
            [
                (p * k + shift, C * k * k, T[j])
                for j, (p, C) in enumerate(zip(pts, covs, strict=True))
            ]
        )
        cursor += float(hi[0] - lo[0]) * k + layout.gap * xh

    joined = [join and layout.joins_after(word[i]) and word[i + 1].islower() for i in range(n - 1)]
    return _assemble(word, placed, joined, layout, xh, speed)


def _assemble(word, placed, joined, layout: WordLayout, xh: float, speed: float) -> WordResult:
    """Time-stamp the strokes through the word, merge joins, shift to the box's lower left."""
    every = np.concatenate([p for letter in placed for p, _, _ in letter])
    origin = every.min(0)
    strokes: list[list] = []  # [t, pts, covs] of the word's pen-down strokes
    letters: list[list] = []
    t0 = 0.0
    for i, letter in enumerate(placed):
        own = []
        for j, (p, C, T) in enumerate(letter):
            t = t0 + T * np.linspace(0.0, 1.0, len(p))
            own.append((t, p - origin, C))
            if j == 0 and i > 0 and joined[i - 1]:
                prev_t, prev_p, prev_C = strokes[-1]
                conn_t, conn_p, conn_C = _join(
                    prev_t[-1], prev_p[-1], p[0] - origin, prev_C[-1], C[0], layout, xh, speed
                )
                shift = conn_t[-1] - t[0]
                t = t + shift
                own[-1] = (t, p - origin, C)
                strokes[-1] = [
                    np.concatenate([prev_t, conn_t[1:-1], t]),
                    np.concatenate([prev_p, conn_p[1:-1], p - origin]),
                    np.concatenate([prev_C, conn_C[1:-1], C]),
                ]
            else:
                strokes.append([t, p - origin, C])
            t0 = t[-1] + PEN_UP_GAP_S / speed
        letters.append(own)
        t0 = t0 - PEN_UP_GAP_S / speed + layout.pen_up_s / speed
    word_traj = Trajectory.from_points(word, [_row(t, p, C) for t, p, C in strokes])
    return WordResult(word_traj, list(joined), float(-origin[1]), xh, letters)


def _join(t_end, p0, p1, C0, C1, layout: WordLayout, xh: float, speed: float):
    """Times, points and covariances of the connecting stroke from p0 (at t_end) to p1."""
    dist = float(np.hypot(*(p1 - p0)))
    duration = max(dist / (layout.speed_xh_per_s * xh) / speed, 0.02)
    pts = _connector(p0, p1, duration)
    w = np.linspace(0.0, 1.0, JOIN_POINTS)[:, None, None]
    covs = (1 - w) * C0[None] + w * C1[None]
    t = t_end + np.linspace(0.0, duration, JOIN_POINTS)
    return t, pts, covs


def _row(t: np.ndarray, p: np.ndarray, C: np.ndarray):
    """(t, x, y, cov rows [sxx, sxy, syy]) for Trajectory.from_points."""
    return t, p[:, 0], p[:, 1], np.column_stack([C[:, 0, 0], C[:, 0, 1], C[:, 1, 1]])

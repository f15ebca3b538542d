"""Legibility and realism guard for natural letters: anchors whose letters a recognizer does
not read as their character, or that people write less often than the model draws them, are
drawn less often, or never.

At training time a recognizer (quill.evaluation.legibility) learns the letters of the training
writers (every letter given, not only the characters being modelled, so it can tell an 'a'
from the 'u' it might look like). It then reads `per_anchor` natural letters drawn from each
anchor of a model (`synthesis.draw_from_anchors`). An anchor's weight is the share of its
letters read as its character (case folded) squared (READ_POWER), or 0 below `floor`;
synthesis starts a letter from an anchor in proportion to its weight
(`quill.anchors.Anchors.weight`, kept in the snapshot). The guard costs nothing at synthesis
time. Where the recognizer cannot judge (it never saw the character, or rules out every
anchor) the weights stay uniform.

Where people's letters of the character are plenty (at least REAL_MIN of the training
writers'), the weights are also multiplied by each anchor's **realism** (`realism`): a logistic
judge, cross-fitted so that no anchor is scored by a judge that saw its letters, tells the
training writers' letters of the character from the anchors' (the eval's judge features), and
an anchor's factor is the mean odds real : synthetic of its letters, i.e. how much more often
people write letters like the anchor's than the model draws them; reweighing the anchors by it
moves the mixture of anchors towards people's letters (discriminator reweighting). It needs
no held-out writer: the eval's judges and recognizer still never see the training writers.

Measured on the README walkthrough (a, g, k, R, E, t, x trained on UJI + UNIPEN, read by a
recognizer of reserved writers), the anchors' read share follows the guard's with a
correlation of 0.44-0.78 per character; see the README for the figures with the guard on.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, replace

import numpy as np

from quill.character_model import CharacterModel
from quill.evaluation import judge, legibility
from quill.evaluation.features import feature_matrix
from quill.evaluation.generation import render_all, trajectory_sample
from quill.placement import place
from quill.preprocessing import Prepared, prepare_all
from quill.samples import per_char as cap_per_char
from quill.synthesis import draw_from_anchors, usable_anchors

__all__ = ["GuardReport", "Guarding", "Reader", "fit_reader", "guard_models", "vet"]

PER_ANCHOR = 8  # natural letters read per anchor
FLOOR = 0.25  # an anchor read less often than this is never drawn
READER_PER_CHAR = 150  # training letters per character the guard's recognizer learns from
HOLD_OUT = 0.25  # share of the writers whose letters measure the guard's recognizer
MIN_ACCURACY = 0.8  # a recognizer that reads fewer of people's letters does not guard
# an anchor's weight: read share ** READ_POWER x realism ** REALISM (the README's table: of
# (0, 1), (0.5, 1), (0.5, 2), (1, 1), (1, 2), (1, 3) on UNIPEN, (1, 2) met the most aims)
READ_POWER = 2.0
REALISM = 1.0  # 0: off, see realism
REAL_MIN = 30  # people's letters of a character the realism judge needs
REALISM_C = 0.03  # its logistic judge's inverse regularisation
REALISM_FOLDS = 4
ODDS_CLIP = 20.0


@dataclass(frozen=True)
class GuardReport:
    """What the guard did to one model: anchors read, anchors ruled out, and the share of the
    letters read as the character before (uniform anchors) and after (weighted)."""

    char: str
    anchors: int
    ruled_out: int
    read_before: float
    read_after: float


@dataclass(frozen=True)
class Reader:
    """The guard's recognizer and how well it reads people it never saw: `accuracy` on the
    letters of a seeded share of the writers held out of its training (case folded)."""

    recognizer: legibility.Recognizer
    accuracy: float


def fit_reader(
    items: Sequence[Prepared], per_char: int = READER_PER_CHAR, random_state: int | None = 0
) -> Reader | None:
    """The guard's recognizer, fitted on at most `per_char` letters of each character (a-z,
    A-Z) of `items`, rendered as synthesis would, but for HOLD_OUT of the writers, whose
    letters measure it; None with fewer than two characters or two writers."""
    letters = [p for p in items if p.char in legibility.LETTERS]
    writers = sorted({p.writer for p in letters})
    if len({p.char.lower() for p in letters}) < 2 or len(writers) < 2:
        return None
    rng = np.random.default_rng(0 if random_state is None else random_state)
    held = set(rng.permutation(writers)[: max(1, round(HOLD_OUT * len(writers)))].tolist())
    train = cap_per_char([p for p in letters if p.writer not in held], per_char, rng)
    test = cap_per_char([p for p in letters if p.writer in held], per_char, rng)
    recognizer = legibility.fit_recognizer(render_all(train), random_state)
    return Reader(recognizer, legibility.read(recognizer, render_all(test)).accuracy(True))


def vet(
    model: CharacterModel,
    reader: legibility.Recognizer,
    per_anchor: int = PER_ANCHOR,
    floor: float = FLOOR,
    random_state: int | None = 0,
    real: Sequence[Prepared] = (),
) -> GuardReport | None:
    """Weigh `model`'s anchors by how often `reader` reads their letters as the character
    (sets `model.anchors_[S].weight`); None when the reader cannot judge this character.
    With at least REAL_MIN of people's letters of the character (`real`), the weights are
    also multiplied by the anchors' realism (`realism`)."""
    char = model.char_
    if char.lower() not in {c.lower() for c in reader.classes_}:
        return None
    seed = 0 if random_state is None else random_state
    real = [p for p in real if p.char == char]
    units, read, drawn = [], [], []
    for S in sorted(model.anchors_):
        usable = usable_anchors(model, S)
        if not len(usable):
            continue
        u = np.repeat(usable, per_anchor)
        prepared = _drawn(model, S, u, seed + S)
        ok = _read(prepared, len(u), reader)
        units.append((S, usable, u, ok))
        read.append(ok)
        drawn.append(prepared)
    if not units:
        return None
    before = float(np.concatenate(read).mean())
    factors = None
    if REALISM > 0 and len(real) >= REAL_MIN:
        sets = zip(units, drawn, strict=True)
        f = realism(real, [(S, len(model.anchors_[S]), u, p) for (S, _, u, _), p in sets], seed)
        factors = {S: f[S] ** REALISM for S in f}
    ruled_out, total, after_num, after_den = 0, 0, 0.0, 0.0
    for S, usable, u, ok in units:
        A = len(model.anchors_[S])
        share = np.bincount(u, weights=ok, minlength=A) / np.maximum(np.bincount(u, minlength=A), 1)
        weight = np.zeros(A)
        weight[usable] = np.where(share[usable] >= floor, share[usable] ** READ_POWER, 0.0)
        if factors is not None:
            weight *= factors[S]
        if not weight.sum() > 0:
            weight = None  # the reader rules out every anchor: it cannot judge these
        else:
            ruled_out += int((weight[usable] == 0).sum())
            w = weight[usable] / weight[usable].sum()
            after_num += float((w * share[usable]).sum()) * len(usable)
            after_den += len(usable)
        total += len(usable)
        model.anchors_[S] = replace(model.anchors_[S], weight=weight)
    after = after_num / after_den if after_den else before
    return GuardReport(char, total, ruled_out, before, after)


@dataclass(frozen=True)
class Guarding:
    """What the guard did to a set of models: its recognizer's accuracy on held-out writers
    (None: none could be fitted) and a report per model it weighed (none when it was off)."""

    reader_accuracy: float | None
    reports: dict[str, GuardReport]

    def summary(self) -> str:
        if self.reader_accuracy is None:
            return "off (too few characters or writers to fit its recognizer)"
        acc = f"its recognizer reads {self.reader_accuracy:.2f} of held-out writers' letters"
        if not self.reports:
            return f"off ({acc}, under {MIN_ACCURACY})"
        ruled = ", ".join(f"{c} {r.ruled_out}/{r.anchors}" for c, r in self.reports.items())
        return f"on ({acc}); anchors ruled out: {ruled}"


def guard_models(
    models: Mapping[str, CharacterModel],
    reader_items: Sequence[Prepared] = (),
    random_state: int | None = 0,
    reader: Reader | None = None,
) -> Guarding:
    """Vet every kinematic model with one recognizer (`reader`, else fitted on
    `reader_items`), if it reads at least MIN_ACCURACY of held-out writers' letters (a weaker
    one would rule out good anchors: measured on UJI's 6-writer folds, it cost legibility)."""
    if not any(m.anchors_ for m in models.values()):
        return Guarding(None, {})
    if reader is None:
        reader = fit_reader(reader_items, random_state=random_state)
    if reader is None or reader.accuracy < MIN_ACCURACY:
        return Guarding(None if reader is None else reader.accuracy, {})
    reports = {
        c: vet(m, reader.recognizer, random_state=random_state, real=reader_items)
        for c, m in models.items()
    }
    return Guarding(reader.accuracy, {c: r for c, r in reports.items() if r is not None})


def realism(
    real: Sequence[Prepared],
    drawn: Sequence[tuple[int, int, np.ndarray, Sequence[Prepared]]],
    random_state: int = 0,
    n_folds: int = REALISM_FOLDS,
) -> dict[int, np.ndarray]:
    """Per stroke count S, (A,) how much more often people write letters like anchor a's than
    the model draws them: the mean over the anchor's letters of the odds (real : synthetic)
    that a logistic judge (`quill.evaluation.judge.make_judge`, class-balanced, on
    `features.feature_matrix`) gives them, cross-fitted (each anchor's letters scored by a
    judge that never saw that anchor), clipped to [1/ODDS_CLIP, ODDS_CLIP]. `drawn`: (S, its
    number of anchors, the anchor of each drawn letter, the drawn letters prepared; their
    sample_id the position).
    Anchors with no scored letter get 1."""
    X_real = feature_matrix(list(real))
    rows, groups, where = [], [], []
    for S, _, u, prepared in drawn:
        idx = np.array([int(p.sample_id) for p in prepared], dtype=int)
        rows.append(feature_matrix(list(prepared)))
        groups += [f"{S}/{a}" for a in u[idx]]
        where += [(S, a) for a in u[idx]]
    out = {S: np.ones(A) for S, A, _, _ in drawn}
    if not groups:
        return out
    X_synth = np.vstack(rows)
    rng = np.random.default_rng(random_state)
    k = max(2, min(n_folds, len(set(groups))))
    f_real = rng.permutation(np.arange(len(X_real)) % k)
    f_synth = judge._group_folds(groups, k, rng)
    X = np.vstack([X_real, X_synth])
    y = np.r_[np.zeros(len(X_real)), np.ones(len(X_synth))]
    fold = np.r_[f_real, f_synth]
    p_synth = np.full(len(X_synth), np.nan)
    for j in range(k):
        tr = fold != j
        te = ~tr[len(X_real) :]
        if len(np.unique(y[tr])) < 2 or not te.any():
            continue
        clf = judge.make_judge("logistic", C=REALISM_C).fit(np.nan_to_num(X[tr]), y[tr])
        p_synth[te] = clf.predict_proba(np.nan_to_num(X_synth[te]))[:, 1]
    odds = np.clip((1 - p_synth) / np.maximum(p_synth, 1e-12), 1 / ODDS_CLIP, ODDS_CLIP)
    S_of, a_of = np.array(where).T
    for S, factor in out.items():
        mine = (S_of == S) & np.isfinite(odds)
        n = np.bincount(a_of[mine], minlength=len(factor))
        total = np.bincount(a_of[mine], weights=odds[mine], minlength=len(factor))
        factor[n > 0] = total[n > 0] / n[n > 0]
    return out


def _drawn(model: CharacterModel, S: int, units: np.ndarray, seed: int) -> list[Prepared]:
    """The natural letters drawn from anchors `units` (S strokes), prepared as people's are;
    a letter's sample_id is its position in units (letters preparation drops are missing)."""
    samples = [
        trajectory_sample(
            place(model.char_, d.strokes, d.durations, d.scale_mm or model.scale_mm_),
            model.char_,
            str(k),
        )
        for k, d in enumerate(draw_from_anchors(model, S, units, seed))
    ]
    return prepare_all(samples)[0]


def _read(prepared: Sequence[Prepared], n: int, reader: legibility.Recognizer) -> np.ndarray:
    """(n,) 1.0 where the reader reads the drawn letter at that position as the model's
    character (case folded), else 0.0 (also where preparation dropped it)."""
    ok = np.zeros(n)
    if prepared:
        reading = legibility.read(reader, list(prepared))
        ok[[int(p.sample_id) for p in prepared]] = reading.correct_casefold
    return ok

"""Legibility guard for natural letters: anchors whose letters a recognizer does not read as
their character are drawn less often, or never.

At training time a recognizer (quill.evaluation.legibility) learns the letters of the training
writers (every letter given, not only the characters being modelled, so it can tell an 'a'
from the 'u' it might look like). It then reads `per_anchor` natural letters drawn from each
anchor of a model (`synthesis.draw_from_anchors`). An anchor's weight is the share of its
letters read as its character (case folded), or 0 below `floor`; synthesis starts a letter
from an anchor in proportion to its weight (`quill.anchors.Anchors.weight`, kept in the
snapshot). The guard costs nothing at synthesis time. Where the recognizer cannot judge (it
never saw the character, or rules out every anchor) the weights stay uniform.

Measured on the README walkthrough (a, g, k, R, E, t, x trained on UJI + UNIPEN, read by a
recognizer of reserved writers), the anchors' read share follows the guard's with a
correlation of 0.44-0.78 per character; see the README for the figures with the guard on.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, replace

import numpy as np

from quill.character_model import CharacterModel
from quill.evaluation import legibility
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
) -> GuardReport | None:
    """Weigh `model`'s anchors by how often `reader` reads their letters as the character
    (sets `model.anchors_[S].weight`); None when the reader cannot judge this character."""
    char = model.char_
    if char.lower() not in {c.lower() for c in reader.classes_}:
        return None
    seed = 0 if random_state is None else random_state
    units, read = [], []
    for S in sorted(model.anchors_):
        usable = usable_anchors(model, S)
        if not len(usable):
            continue
        u = np.repeat(usable, per_anchor)
        ok = _read_as(model, S, u, reader, seed + S)
        units.append((S, usable, u, ok))
        read.append(ok)
    if not units:
        return None
    before = float(np.concatenate(read).mean())
    ruled_out, total, after_num, after_den = 0, 0, 0.0, 0.0
    for S, usable, u, ok in units:
        A = len(model.anchors_[S])
        share = np.bincount(u, weights=ok, minlength=A) / np.maximum(np.bincount(u, minlength=A), 1)
        weight = np.zeros(A)
        weight[usable] = np.where(share[usable] >= floor, share[usable], 0.0)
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
    reports = {c: vet(m, reader.recognizer, random_state=random_state) for c, m in models.items()}
    return Guarding(reader.accuracy, {c: r for c, r in reports.items() if r is not None})


def _read_as(
    model: CharacterModel, S: int, units: np.ndarray, reader: legibility.Recognizer, seed: int
) -> np.ndarray:
    """(len(units),) 1.0 where the reader reads the letter drawn from that anchor as the
    model's character (case folded), else 0.0."""
    samples = [
        trajectory_sample(
            place(model.char_, d.strokes, d.durations, d.scale_mm or model.scale_mm_),
            model.char_,
            str(k),
        )
        for k, d in enumerate(draw_from_anchors(model, S, units, seed))
    ]
    prepared, _ = prepare_all(samples)
    ok = np.zeros(len(units))
    if prepared:
        reading = legibility.read(reader, prepared)
        ok[[int(p.sample_id) for p in prepared]] = reading.correct_casefold
    return ok

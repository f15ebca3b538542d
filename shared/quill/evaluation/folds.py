"""Who is in which writer fold, and which letters each fold judges.

A 5-choice trial needs 4 human decoys from 4 *distinct* writers (decoys sharing a writer share
a style and lift the odd one out above chance), so a split tests at least 4 writers: with UJI
v1 (9 writers) and 3 splits, 5 training and 4 test writers per split, the test groups rotating
over a seeded order of the writers. With many writers the splits are disjoint folds, and a
seeded share of the writers is reserved to train the legibility recognizer alone.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np

from quill.datasets import default_data_paths
from quill.evaluation import judge, legibility
from quill.evaluation.features import shape_matrix
from quill.evaluation.generation import render_all
from quill.preprocessing import Prepared, prepare_all
from quill.samples import Sample

__all__ = [
    "RESERVE_MIN_WRITERS",
    "RESERVE_SHARE",
    "EvalData",
    "FoldData",
    "FoldSets",
    "cap",
    "cap_per_char",
    "cap_per_char_index",
    "fold_sets",
    "nearest_writers",
    "other_corpus",
    "recognizer_training",
    "reserve_writers",
    "writer_folds",
]

RESERVE_MIN_WRITERS = 12  # with this many writers, a share of them trains only the recognizer
RESERVE_SHARE = 1 / 3


@dataclass(frozen=True)
class EvalData:
    """The evaluated data, prepared once: every instance prepared and rendered (same order),
    the characters to evaluate, how many samples preparation dropped, and a note on what the
    recognizer learnt from."""

    prepared: list[Prepared]
    rendered: list[Prepared]
    chars: list[str]
    dropped: int
    recognizer: str = ""


@dataclass(frozen=True)
class FoldSets:
    """A fold's instances of the evaluated characters: prepared training and test letters (the
    models' input space) and the judged human sets, rendered and capped per character."""

    train_p: list[Prepared]
    test_p: list[Prepared]
    test: list[Prepared]
    replay: list[Prepared]


@dataclass
class FoldData:
    """Everything one writer fold contributes before pooling."""

    index: int
    train_writers: list[str]
    test_writers: list[str]
    judged: dict[str, dict[str, judge.JudgeResult]] = field(default_factory=dict)
    ablation_auc: dict[str, float] = field(default_factory=dict)
    readings: dict[str, legibility.Reading] = field(default_factory=dict)
    diversity: dict[str, dict[str, float]] = field(default_factory=dict)
    memo: dict[str, np.ndarray] = field(default_factory=dict)
    model_fit: dict[str, dict[str, float]] = field(default_factory=dict)
    deform: dict[str, dict[float, tuple[judge.Trials, legibility.Reading]]] = field(
        default_factory=dict
    )
    test: list[Prepared] = field(default_factory=list)
    synth: list[Prepared] = field(default_factory=list)
    test_features: np.ndarray | None = None  # feature_matrix(test), once `measure` made it


def writer_folds(
    writers: Sequence[str], n_folds: int = 3, min_test: int = 4, random_state: int | None = 0
) -> list[tuple[list[str], list[str]]]:
    """(train, test) writer lists of n_folds splits over a seeded order of the writers.

    Split k tests the next n_test writers of that order, wrapping around, with
    n_test = max(min_test, round(n / n_folds)) but at least 2 writers left to train on: disjoint
    folds when there are enough writers, rotating overlapping test groups otherwise.
    """
    uniq = np.array(sorted(set(writers)))
    n = len(uniq)
    if n < 3:
        raise ValueError(f"a writer split needs at least 3 writers, the data has {n}")
    n_test = int(min(n - 2, max(min_test, round(n / n_folds))))
    order = uniq[np.random.default_rng(random_state).permutation(n)].tolist()
    out = []
    for k in range(n_folds):
        test = sorted({order[(k * n_test + i) % n] for i in range(n_test)})
        out.append((sorted(set(order) - set(test)), test))
    return out


def cap_per_char(
    items: Sequence[Prepared], limit: int | None, rng: np.random.Generator
) -> list[Prepared]:
    """At most `limit` items of each character (seeded), grouped by character."""
    return [items[i] for i in cap_per_char_index(items, limit, rng)]


def cap_per_char_index(
    items: Sequence[Prepared], limit: int | None, rng: np.random.Generator
) -> list[int]:
    """The positions in `items` of `cap_per_char(items, limit, rng)`, in its order."""
    groups: dict[str, list[int]] = {}
    for i, p in enumerate(items):
        groups.setdefault(p.char, []).append(i)
    return [i for c in sorted(groups) for i in cap(groups[c], limit, rng)]


def cap(items: list, limit: int | None, rng: np.random.Generator) -> list:
    """At most `limit` of `items` (a seeded subset in their order); all when limit is None."""
    if limit is None or len(items) <= limit:
        return items
    return [items[i] for i in sorted(rng.choice(len(items), limit, replace=False))]


def nearest_writers(items: Sequence[Prepared], pool: Sequence[Prepared]) -> list[str]:
    """For every letter the writer of its nearest letter of the same character in `pool`
    (shape distance): the training writer a synthesized letter most resembles."""
    out = [""] * len(items)
    for c in {p.char for p in items}:
        mine = [i for i, p in enumerate(items) if p.char == c]
        theirs = [p for p in pool if p.char == c]
        if not theirs:
            continue
        A, B = shape_matrix([items[i] for i in mine]), shape_matrix(theirs)
        near = ((A[:, None, :] - B[None, :, :]) ** 2).sum(-1).argmin(axis=1)
        for i, k in zip(mine, near, strict=True):
            out[i] = theirs[k].writer
    return out


def fold_sets(fd: FoldData, data: EvalData, judged_per_char: int, seed: int) -> FoldSets:
    """The fold's instances of the evaluated characters: prepared once and rendered; the
    judged human sets capped at judged_per_char per character (seeded per fold)."""
    tr_w, te_w = set(fd.train_writers), set(fd.test_writers)
    prep, rend = data.prepared, data.rendered
    sel = [i for i, p in enumerate(prep) if p.char in data.chars]
    rng = np.random.default_rng(seed + 7 * fd.index)

    n = judged_per_char
    return FoldSets(
        train_p=[prep[i] for i in sel if prep[i].writer in tr_w],
        test_p=[prep[i] for i in sel if prep[i].writer in te_w],
        test=cap_per_char([rend[i] for i in sel if rend[i].writer in te_w], n, rng),
        replay=cap_per_char([rend[i] for i in sel if rend[i].writer in tr_w], n, rng),
    )


def reserve_writers(samples: Sequence[Sample], seed: int = 0) -> set[str]:
    """Writers kept out of every fold to train the recognizer only (a seeded RESERVE_SHARE of
    them), when the data has at least RESERVE_MIN_WRITERS; else none."""
    writers = sorted({s.writer for s in samples})
    if len(writers) < RESERVE_MIN_WRITERS:
        return set()
    rng = np.random.default_rng(seed + 17)
    n = int(round(RESERVE_SHARE * len(writers)))
    return {writers[i] for i in rng.choice(len(writers), n, replace=False)}


def recognizer_training(
    other: Sequence[Sample], reserved: Sequence[Sample], per_char: int = 600, seed: int = 0
) -> tuple[list[Prepared], str]:
    """Rendered letters (a-z, A-Z) the recognizer learns from, at most per_char of each, none of
    a writer the models or the judges see: another corpus and/or reserved writers of this one;
    and a note saying so."""
    pool = [s for s in [*other, *reserved] if s.char in legibility.LETTERS]
    if not pool:
        raise ValueError(
            "legibility needs a recognizer that never saw the evaluated writers: give "
            "--recognizer-data PATH (another corpus, e.g. UNIPEN for UJI), or evaluate data "
            f"with at least {RESERVE_MIN_WRITERS} writers so that some train it alone"
        )
    prepared, _ = prepare_all(pool)
    rng = np.random.default_rng(seed + 29)
    items = cap_per_char(prepared, per_char, rng)
    sources = sorted({s.source for s in other})
    parts = [f"{', '.join(sources)} ({len({s.writer for s in other})} writers)"] if other else []
    if reserved:
        parts.append(f"{len({s.writer for s in reserved})} reserved writers of the evaluated data")
    return render_all(items), f"trained on {' and '.join(parts)}, {len(items)} letters"


def other_corpus(
    samples: Sequence[Sample], paths: Sequence[str] | None, load: Callable
) -> list[Sample]:
    """Samples of `paths` (None: the configured default data) from sources other than those of
    `samples`: for UJI letters, UNIPEN's, and the other way round."""
    own = {s.source for s in samples}
    found = paths if paths is not None else [str(p) for p in default_data_paths()]
    if not found:
        return []
    return [s for s in load(found).samples if s.source not in own]

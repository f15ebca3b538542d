"""Train one CharacterModel per character from loaded samples, with a progress bar.

Each model becomes a snapshot (what synthesis draws from, quill.model_store) and a training
store entry (its whole fit with the training letters, quill.train_store), kept apart.

With kinematics and `guard` (the default), the legibility guard (quill.guard) then weighs every
model's anchors by how a recognizer of the training letters reads them; `reader_items` are
the letters it learns from (default: all those being trained; pass every loaded letter so it
knows the characters a letter could be mistaken for).
"""

from __future__ import annotations

from collections import defaultdict
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field

from rich.progress import Progress

from quill import train_store
from quill.character_model import CharacterModel
from quill.guard import READER_PER_CHAR, Guarding, Reader, guard_models
from quill.model_store import to_bytes
from quill.preprocessing import Prepared, prepare_all
from quill.samples import Sample, per_char
from quill.snapshot import split

__all__ = [
    "DEFAULT_PARAMS",
    "TrainResult",
    "by_char",
    "select",
    "train",
    "train_prepared",
]

DEFAULT_PARAMS = {
    "estimator": "ensemble",
    "n_estimators": 30,
    "max_depth": 3,
    "min_samples_leaf": 5,
    "splitter": "random",
    "reg_covar": 1e-2,
    "shrinkage": 0.5,
    "random_state": 0,
    "guard": True,
}


@dataclass
class TrainResult:
    models: dict[str, CharacterModel] = field(default_factory=dict)
    snapshots: dict[str, bytes] = field(default_factory=dict)
    training: dict[str, bytes] = field(default_factory=dict)  # char -> train store bytes
    failed: dict[str, str] = field(default_factory=dict)  # char -> why
    guard: Guarding | None = None  # what the legibility guard did (None: not asked)


def select(
    samples: Iterable[Sample], chars: str | None = None, writers: Sequence[str] | None = None
) -> list[Sample]:
    """Samples whose char is in `chars` and writer in `writers` (None = all)."""
    ws = set(writers) if writers else None
    return [s for s in samples if (not chars or s.char in chars) and (ws is None or s.writer in ws)]


def by_char(items: Iterable[Prepared]) -> dict[str, list[Prepared]]:
    out: dict[str, list[Prepared]] = defaultdict(list)
    for p in items:
        out[p.char].append(p)
    return dict(sorted(out.items()))


def train_prepared(
    groups: dict[str, list[Prepared]],
    params: dict | None = None,
    version: int = 1,
    progress: bool = True,
    reader_items: Sequence[Prepared] | None = None,
    reader: Reader | None = None,
) -> TrainResult:
    """Fit, guard and encode a model per character; a character that cannot be fitted is
    reported. The guard uses `reader` when given (a learner fits one and keeps it for its
    retrains), else one fitted on `reader_items` (default: the letters being trained)."""
    params = {**DEFAULT_PARAMS, **(params or {})}
    result = TrainResult()
    with Progress(disable=not progress, transient=True) as bar:
        task = bar.add_task("training", total=len(groups) + 1)
        for char, items in groups.items():
            bar.update(task, description=f"training {char!r} ({len(items)} samples)")
            try:
                result.models[char] = CharacterModel.from_params(params).fit(items)
            except ValueError as exc:
                result.failed[char] = str(exc)
            bar.advance(task)
        if params["guard"] and params.get("kinematics"):
            bar.update(task, description="legibility guard: reading every anchor's letters")
            readers = reader_items if reader_items is not None else _all(groups)
            result.guard = guard_models(result.models, readers, params["random_state"], reader)
        bar.advance(task)
    for char, model in result.models.items():
        payload = to_bytes(model, version, params, [p.strokes for p in groups[char]])
        result.snapshots[char] = payload
        digest = split(payload)[0]["hash"]
        result.training[char] = train_store.to_bytes(model, groups[char], version, params, digest)
    return result


def _all(groups: dict[str, list[Prepared]]) -> list[Prepared]:
    return [p for g in groups.values() for p in g]


def train(
    samples: Iterable[Sample],
    params: dict | None = None,
    version: int = 1,
    progress: bool = True,
    reader_samples: Iterable[Sample] | None = None,
) -> TrainResult:
    """`train_prepared` on loaded samples; `reader_samples` (default: `samples`; at most
    READER_PER_CHAR of each character, seeded) teach the legibility guard's recognizer."""
    prepared, _ = prepare_all(samples)
    readers = None
    if reader_samples is not None:
        chosen = per_char(list(reader_samples), READER_PER_CHAR)
        readers = prepare_all(chosen)[0]
    return train_prepared(by_char(prepared), params, version, progress, readers)

"""Train one CharacterModel per character from loaded samples, with a progress bar."""

from __future__ import annotations

from collections import defaultdict
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field

from rich.progress import Progress

from quill.character_model import CharacterModel
from quill.model_store import to_bytes
from quill.preprocessing import Prepared, prepare_all
from quill.samples import Sample

DEFAULT_PARAMS = {
    "estimator": "ensemble",
    "n_estimators": 30,
    "max_depth": 3,
    "min_samples_leaf": 5,
    "splitter": "random",
    "reg_covar": 1e-2,
    "shrinkage": 0.5,
    "random_state": 0,
}


@dataclass
class TrainResult:
    models: dict[str, CharacterModel] = field(default_factory=dict)
    snapshots: dict[str, bytes] = field(default_factory=dict)
    failed: dict[str, str] = field(default_factory=dict)  # char -> why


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
) -> TrainResult:
    """Fit and encode a model per character; a character that cannot be fitted is reported."""
    params = {**DEFAULT_PARAMS, **(params or {})}
    result = TrainResult()
    with Progress(disable=not progress, transient=True) as bar:
        task = bar.add_task("training", total=len(groups))
        for char, items in groups.items():
            bar.update(task, description=f"training {char!r} ({len(items)} samples)")
            try:
                model = CharacterModel.from_params(params).fit(items)
            except ValueError as exc:
                result.failed[char] = str(exc)
            else:
                result.models[char] = model
                result.snapshots[char] = to_bytes(
                    model, version, params, [p.strokes for p in items]
                )
            bar.advance(task)
    return result


def train(
    samples: Iterable[Sample], params: dict | None = None, version: int = 1, progress: bool = True
) -> TrainResult:
    prepared, _ = prepare_all(samples)
    return train_prepared(by_char(prepared), params, version, progress)

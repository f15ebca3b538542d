"""Train one CharacterModel per (writer fold, character), in parallel worker processes, and
vet them with each fold's legibility guard.

Training with kinematics (a sigma-lognormal extraction per distinct leaf) dominates the
evaluation's time; characters are independent, so they are spread over `n_jobs` processes by
quill.training.fit_parallel (joblib; a script calling this needs the usual
`if __name__ == "__main__":` guard). If the pool breaks, the remaining jobs run in-process.

The guard (`guard_folds`) is `quill.guard.guard_models` of every fold, spread the same way:
first each fold's reader is fitted (one job per fold), then every model is vetted on its own
(one job per model, seeded: `guard.vet`), so the models equal those of guard_models run fold
by fold in this process.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence

from joblib import Parallel, delayed

from quill.blas import one_blas_thread
from quill.character_model import CharacterModel
from quill.guard import MIN_ACCURACY, Reader, fit_reader, vet
from quill.preprocessing import Prepared
from quill.training import fit_parallel

__all__ = ["Job", "guard_folds", "train_folds"]

Job = tuple[int, str, list[Prepared]]  # (fold, char, training instances)


def train_folds(
    jobs: Sequence[Job],
    params: Mapping,
    n_jobs: int = 2,
    on_done: Callable[[int, str], None] | None = None,
) -> tuple[dict[int, dict[str, CharacterModel]], dict[str, str]]:
    """(fold -> char -> model, 'char@fold' -> failure reason) for every job."""
    models: dict[int, dict[str, CharacterModel]] = {fold: {} for fold, _, _ in jobs}
    failed: dict[str, str] = {}
    for (fold, char), got in fit_parallel({(f, c): items for f, c, items in jobs}, params, n_jobs):
        if isinstance(got, str):
            failed[f"{char}@{fold}"] = got
        else:
            models[fold][char] = got
        if on_done:
            on_done(fold, char)
    return models, failed


def _fit_reader(items: Sequence[Prepared], random_state: int | None) -> Reader | None:
    with one_blas_thread():
        return fit_reader(items, random_state=random_state)


def _vet(
    model: CharacterModel, reader: Reader, random_state: int | None, real: Sequence[Prepared]
) -> dict:
    """The model's anchors after `guard.vet` (what vetting changes)."""
    with one_blas_thread():
        vet(model, reader.recognizer, random_state=random_state, real=real)
    return model.anchors_


def guard_folds(
    models: Mapping[int, Mapping[str, CharacterModel]],
    reader_items: Mapping[int, Sequence[Prepared]],
    random_state: int | None = 0,
    n_jobs: int = 2,
    min_accuracy: float = MIN_ACCURACY,
) -> dict[int, Reader | None]:
    """`guard.guard_models(models[f], reader_items[f], random_state)` for every fold f, in
    n_jobs processes (models vetted in place); the reader of each fold (None: none fitted).
    min_accuracy: what a reader must read to guard (guard_models': MIN_ACCURACY)."""
    guarded = [f for f, fm in models.items() if any(m.anchors_ for m in fm.values())]
    run = Parallel(n_jobs=n_jobs) if n_jobs > 1 else None

    def each(calls):
        calls = list(calls)
        return run(calls) if run is not None and len(calls) > 1 else [f(*a) for f, a, _ in calls]

    got = each(delayed(_fit_reader)(reader_items[f], random_state) for f in guarded)
    readers: dict[int, Reader | None] = {f: None for f in models}
    readers.update(zip(guarded, got, strict=True))
    good = [
        (f, c)
        for f in guarded
        if (r := readers[f]) is not None and r.accuracy >= min_accuracy
        for c in models[f]
    ]
    anchors = each(
        delayed(_vet)(
            models[f][c], readers[f], random_state, [p for p in reader_items[f] if p.char == c]
        )
        for f, c in good
    )
    for (f, c), a in zip(good, anchors, strict=True):
        models[f][c].anchors_ = a
    return readers

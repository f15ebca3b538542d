"""Train one CharacterModel per (writer fold, character), in parallel worker processes.

Training with kinematics (a sigma-lognormal extraction per distinct leaf) dominates the
evaluation's time; characters are independent, so they are spread over `n_jobs` processes
(spawned, so a parent's threads are never forked: a script calling this needs the usual
`if __name__ == "__main__":` guard). If the pool breaks, the remaining jobs run in-process.
"""

from __future__ import annotations

import multiprocessing
from collections.abc import Callable, Mapping, Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
from concurrent.futures.process import BrokenProcessPool

from quill.character_model import CharacterModel
from quill.preprocessing import Prepared
from quill.training import train_prepared

__all__ = ["Job", "train_one", "train_folds"]

Job = tuple[int, str, list[Prepared]]  # (fold, char, training instances)


def train_one(char: str, items: Sequence[Prepared], params: Mapping) -> CharacterModel | str:
    """The fitted model of one character, or why it could not be fitted."""
    res = train_prepared({char: list(items)}, dict(params), progress=False)
    return res.models.get(char) or res.failed.get(char, "not fitted")


def train_folds(
    jobs: Sequence[Job],
    params: Mapping,
    n_jobs: int = 2,
    on_done: Callable[[int, str], None] | None = None,
) -> tuple[dict[int, dict[str, CharacterModel]], dict[str, str]]:
    """(fold -> char -> model, 'char@fold' -> failure reason) for every job."""
    models: dict[int, dict[str, CharacterModel]] = {fold: {} for fold, _, _ in jobs}
    failed: dict[str, str] = {}

    def keep(fold: int, char: str, got: CharacterModel | str) -> None:
        if isinstance(got, str):
            failed[f"{char}@{fold}"] = got
        else:
            models[fold][char] = got
        if on_done:
            on_done(fold, char)

    todo = list(jobs)
    if n_jobs > 1 and len(jobs) > 1:
        todo = _run_pool(todo, params, n_jobs, keep)
    for fold, char, items in todo:
        keep(fold, char, train_one(char, items, params))
    return models, failed


def _run_pool(jobs: Sequence[Job], params: Mapping, n_jobs: int, keep) -> list[Job]:
    """Run jobs in spawned processes; returns the jobs left undone if the pool broke."""
    ctx = multiprocessing.get_context("spawn")
    done: set[tuple[int, str]] = set()
    try:
        with ProcessPoolExecutor(max_workers=n_jobs, mp_context=ctx) as ex:
            futures = {ex.submit(train_one, c, items, params): (f, c) for f, c, items in jobs}
            for fut in as_completed(futures):
                fold, char = futures[fut]
                keep(fold, char, fut.result())
                done.add((fold, char))
    except BrokenProcessPool:
        pass
    return [j for j in jobs if (j[0], j[1]) not in done]

"""Train one CharacterModel per (writer fold, character), in parallel worker processes.

Training with kinematics (a sigma-lognormal extraction per distinct leaf) dominates the
evaluation's time; characters are independent, so they are spread over `n_jobs` processes by
quill.training.fit_parallel (joblib; a script calling this needs the usual
`if __name__ == "__main__":` guard). If the pool breaks, the remaining jobs run in-process.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence

from quill.character_model import CharacterModel
from quill.preprocessing import Prepared
from quill.training import fit_parallel

__all__ = ["Job", "train_folds"]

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

"""Train one CharacterModel per character from loaded samples, with a progress bar.

Each model becomes a snapshot (what synthesis draws from, quill.model_store) and a training
store entry (its whole fit with the training letters, quill.train_store), kept apart.

Characters are independent, so `fit_parallel` fits them in worker processes (joblib's loky
backend; BLAS pinned to one thread in each, quill.blas), costliest first (`job_cost`) so the
workers finish together; `then` runs in the worker too: each worker also vets its model with
the legibility guard's reader and encodes it (the leaves' SVDs, the hashes), work that would
otherwise be done one character after the other in this process. Inside
`joblib.parallel_config(backend="dask")` (or "ray") the same call runs on a cluster's workers
instead; see ARCHITECTURE.md "Training on a cluster".

With kinematics and `guard` (the default), the legibility guard (quill.guard) then weighs every
model's anchors by how a recognizer of the training letters reads them; `reader_items` are
the letters it learns from (default: all those being trained; pass every loaded letter so it
knows the characters a letter could be mistaken for). The recognizer is fitted here first and
goes to the workers with the jobs; each model is vetted on its own (`guard.vet`, seeded), so
the models, snapshots and reports equal those of `guard.guard_models` after a serial fit.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import functools
import gc
import logging
import os
import threading
from collections import defaultdict
from collections.abc import Callable, Hashable, Iterable, Iterator, Mapping, Sequence
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass, field
from functools import partial
from typing import TypeVar

from joblib import Parallel, delayed
from joblib.externals.loky.process_executor import TerminatedWorkerError
from rich.progress import Progress

from quill import train_store
from quill.blas import one_blas_thread
from quill.character_model import CharacterModel
from quill.guard import (
    MIN_ACCURACY,
    READER_PER_CHAR,
    Guarding,
    GuardReport,
    Reader,
    fit_reader,
    guard_models,
    vet,
)
from quill.model_store import to_bytes
from quill.preprocessing import Prepared, prepare_all
from quill.samples import Sample, per_char
from quill.snapshot import split

__all__ = [
    "DEFAULT_PARAMS",
    "TrainResult",
    "by_char",
    "fit_one",
    "fit_parallel",
    "guarded_snapshot",
    "job_cost",
    "select",
    "start_workers",
    "train",
    "train_prepared",
]

log = logging.getLogger("quill.training")
K = TypeVar("K", bound=Hashable)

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


def fit_one(items: Sequence[Prepared], params: Mapping) -> CharacterModel | str:
    """The fitted model of one character's instances, or why it could not be fitted."""
    try:
        return CharacterModel.from_params(dict(params)).fit(list(items))
    except ValueError as exc:
        return str(exc)


Then = Callable[[Sequence[Prepared], CharacterModel], object]


def _fit_then(items: Sequence[Prepared], params: Mapping, then: Then | None) -> object:
    got = fit_one(items, params)
    if then is None or isinstance(got, str):
        return got
    try:
        return then(items, got)
    except ValueError as exc:
        return str(exc)


def _fit_job(key, items, params, then=None):
    try:
        return key, _fit_then(items, params, then)
    finally:
        _release_memory()


@functools.cache
def _malloc_trim() -> Callable[[int], int] | None:
    """glibc's malloc_trim (None elsewhere)."""
    try:
        return ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6").malloc_trim
    except (OSError, AttributeError):
        return None


def _release_memory() -> None:
    """In a worker, after a job: collect and give the freed heap back to the OS. loky restarts
    a worker whose resident memory stays 300 MB over what it was after its first job (its
    leak guard), and a job's freed temporaries (the leaves' SVDs, the snapshot's buffers) stay
    resident in glibc's heap: measured on the 52 UNIPEN letters, 'E' left a worker at 617 MB
    (287 MB before), loky printed "A worker stopped" and started another (5-15 s of imports)."""
    gc.collect()
    trim = _malloc_trim()
    if trim is not None:
        trim(0)


def job_cost(items: Sequence[Prepared]) -> int:
    """The scheduling estimate of a job's time: the sum of its letters' squared stroke counts
    (a letter of S strokes has 200 S coordinates, and the leaves' SVDs, most of a fit and its
    encoding, grow with their square). Measured on the 52 UNIPEN letters (one process), it
    ranks the characters' times with a Spearman correlation of 0.74, where the letter count
    ranks them at -0.18 ('e', 5540 letters of 1 stroke: 6.7 s; 'E', 901 of 1-5: 14.4 s)."""
    return sum(p.n_strokes * p.n_strokes for p in items)


def fit_parallel(
    jobs: Mapping[K, Sequence[Prepared]],
    params: Mapping,
    n_jobs: int | None = None,
    then: Then | None = None,
) -> Iterator[tuple[K, CharacterModel | str | object]]:
    """(key, fitted model or why not) for every job, as each finishes; with `then` (a
    module-level function or a partial of one: it goes to the workers), (key,
    `then(items, model)` or why not), computed where the model was fitted.

    Jobs run in `n_jobs` worker processes (None: every core, or every worker of the backend an
    enclosing `joblib.parallel_config` names), costliest first (`job_cost`; ties in the jobs'
    order); with n_jobs=1 or one job, in this process. Each job uses `params` and so its
    random_state: the models equal serial ones. If the worker pool breaks (a worker killed),
    the jobs not yet done run in this process."""
    order = sorted(jobs, key=lambda k: -job_cost(jobs[k]))
    done: set = set()
    if n_jobs != 1 and len(order) > 1:
        run = Parallel(n_jobs=-1 if n_jobs is None else n_jobs, return_as="generator_unordered")
        try:
            for key, got in run(delayed(_fit_job)(k, jobs[k], params, then) for k in order):
                done.add(key)
                yield key, got
        except (TerminatedWorkerError, BrokenProcessPool) as exc:
            log.warning("training workers failed (%s); training the rest in-process", exc)
    for key in order:
        if key not in done:
            yield key, _fit_then(jobs[key], params, then)


def _worker_pid() -> int:
    return os.getpid()


def start_workers(n_jobs: int | None = None) -> threading.Thread:
    """Start, in the background, the worker processes `fit_parallel(..., n_jobs)` will use
    (joblib keeps its pool for the next call): each takes 5-15 s to start and import
    quill.training (sklearn, scipy), time a caller can spend reading its data instead. The
    thread's `pids` are the workers' (empty if they could not start: fit_parallel then
    starts them, or trains in this process)."""

    def run() -> None:
        try:
            n = -1 if n_jobs is None else n_jobs
            parallel = Parallel(n_jobs=n)
            jobs = parallel.n_jobs if n > 0 else (os.cpu_count() or 1)
            thread.pids = set(parallel(delayed(_worker_pid)() for _ in range(jobs)))
        except Exception as exc:  # the training itself will say what is wrong
            log.debug("workers not started ahead: %s", exc)

    thread = threading.Thread(target=run, name="start-training-workers", daemon=True)
    thread.pids = set()  # type: ignore[attr-defined]
    thread.start()
    return thread


def _encode_then(
    items: Sequence[Prepared],
    model: CharacterModel,
    version: int,
    params: Mapping,
    reader: Reader | None = None,
) -> tuple[CharacterModel, GuardReport | None, bytes, bytes]:
    """A `then` of fit_parallel: the model, vetted by `reader` first when given (quill.guard,
    BLAS on one thread wherever it runs), with its guard report (None: not vetted, or the
    reader cannot judge it), snapshot and training store bytes."""
    report = None
    if reader is not None:
        with one_blas_thread():
            report = vet(model, reader.recognizer, random_state=params["random_state"], real=items)
    return (model, report, *_encoded(model, items, version, params))


def _guarding(
    models: Mapping[str, CharacterModel],
    reader: Reader | None,
    reports: Mapping[str, GuardReport | None],
) -> Guarding:
    """What `guard.guard_models(models, ..., reader)` reports, from the models' own vets."""
    if not any(m.anchors_ for m in models.values()):
        return Guarding(None, {})
    if reader is None or reader.accuracy < MIN_ACCURACY:
        return Guarding(None if reader is None else reader.accuracy, {})
    vetted = {c: reports.get(c) for c in models}
    return Guarding(reader.accuracy, {c: r for c, r in vetted.items() if r is not None})


def train_prepared(
    groups: dict[str, list[Prepared]],
    params: dict | None = None,
    version: int = 1,
    progress: bool = True,
    reader_items: Sequence[Prepared] | None = None,
    reader: Reader | None = None,
    n_jobs: int | None = 1,
) -> TrainResult:
    """Fit (in `n_jobs` processes, see fit_parallel; None: every core), guard and encode a
    model per character; a character that cannot be fitted or encoded is reported. The guard
    uses `reader` when given (a learner fits one and keeps it for its retrains), else one
    fitted on `reader_items` (default: the letters being trained)."""
    params = {**DEFAULT_PARAMS, **(params or {})}
    result = TrainResult()
    guarded = bool(params["guard"] and params.get("kinematics"))
    reports: dict[str, GuardReport | None] = {}
    encoded: dict[str, tuple[bytes, bytes]] = {}
    with Progress(disable=not progress, transient=True) as bar:
        task = bar.add_task(f"training {len(groups)} characters", total=len(groups) + 1)
        if guarded and reader is None:
            bar.update(task, description="legibility guard: learning to read the letters")
            readers = reader_items if reader_items is not None else _all(groups)
            reader = fit_reader(readers, random_state=params["random_state"])
        bar.advance(task)
        # where each model is fitted: vetted by a reader good enough to guard, then encoded
        good = guarded and reader is not None and reader.accuracy >= MIN_ACCURACY
        vetting = reader if good else None
        then = partial(_encode_then, version=version, params=params, reader=vetting)
        fitted: dict[str, CharacterModel] = {}
        for char, got in fit_parallel(groups, params, n_jobs, then):
            if isinstance(got, str):
                result.failed[char] = got
            else:
                fitted[char], reports[char], *pair = got
                encoded[char] = (pair[0], pair[1])
            bar.update(task, description=f"training: {char!r} done", advance=1)
    result.models = {c: fitted[c] for c in groups if c in fitted}  # in the groups' order
    if guarded:
        result.guard = _guarding(result.models, reader, reports)
    for char in result.models:
        result.snapshots[char], result.training[char] = encoded[char]
    return result


def _encoded(
    model: CharacterModel, items: Sequence[Prepared], version: int, params: Mapping
) -> tuple[bytes, bytes]:
    """(snapshot bytes, training store bytes) of a fitted, guarded model."""
    payload = to_bytes(model, version, params, [p.strokes for p in items])
    digest = split(payload)[0]["hash"]
    return payload, train_store.to_bytes(model, list(items), version, params, digest)


def guarded_snapshot(
    char: str,
    model: CharacterModel,
    items: Sequence[Prepared],
    params: Mapping,
    version: int,
    reader: Reader | None,
) -> tuple[bytes, bytes]:
    """(snapshot bytes, training store bytes) of one fitted model, its anchors first vetted
    by `reader` (the legibility guard, with kinematics and params["guard"]; no reader: not
    vetted), as `train_prepared` of that one character with that reader would make them."""
    params = {**DEFAULT_PARAMS, **params}
    if params["guard"] and params.get("kinematics") and reader is not None:
        guard_models({char: model}, (), params["random_state"], reader)
    return _encoded(model, items, version, params)


def _all(groups: dict[str, list[Prepared]]) -> list[Prepared]:
    return [p for g in groups.values() for p in g]


def train(
    samples: Iterable[Sample],
    params: dict | None = None,
    version: int = 1,
    progress: bool = True,
    reader_samples: Iterable[Sample] | None = None,
    n_jobs: int | None = 1,
) -> TrainResult:
    """`train_prepared` on loaded samples; `reader_samples` (default: `samples`; at most
    READER_PER_CHAR of each character, seeded) teach the legibility guard's recognizer."""
    prepared, _ = prepare_all(samples)
    readers = None
    if reader_samples is not None:
        chosen = per_char(list(reader_samples), READER_PER_CHAR)
        readers = prepare_all(chosen)[0]
    return train_prepared(by_char(prepared), params, version, progress, readers, n_jobs=n_jobs)

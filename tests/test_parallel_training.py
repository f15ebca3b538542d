"""Training characters in parallel (quill.training.fit_parallel) gives the serial models."""

import os

import numpy as np
import pytest
from quill.preprocessing import prepare_all
from quill.snapshot import split
from quill.training import (
    DEFAULT_PARAMS,
    by_char,
    fit_parallel,
    job_cost,
    select,
    train_prepared,
)

CHARS = "aeosz"
PARAMS = {"n_estimators": 6, "random_state": 3, "kinematics": False}


@pytest.fixture(scope="module")
def groups(uji_v1):
    return by_char(prepare_all(select(uji_v1.samples, CHARS))[0])


@pytest.fixture(scope="module")
def serial_result(groups):
    return train_prepared(groups, PARAMS, progress=False, n_jobs=1)


@pytest.fixture(scope="module")
def serial(serial_result):
    return serial_result.models


def _same(a, b) -> None:
    """Same stroke counts, partitions, leaf densities and seeded draws."""
    assert a.char_ == b.char_
    np.testing.assert_array_equal(a.stroke_counts_, b.stroke_counts_)
    for S, est in a.models_.items():
        other = b.models_[S]
        np.testing.assert_array_equal(est.partition_, other.partition_)
        for ga, gb in zip(est.leaves_, other.leaves_, strict=True):
            np.testing.assert_array_equal(ga.mean, gb.mean)
    for da, db in zip(a.sample(8, 5), b.sample(8, 5), strict=True):
        for sa, sb in zip(da.strokes, db.strokes, strict=True):
            np.testing.assert_array_equal(sa, sb)


def _content(payload: bytes) -> tuple:
    """A snapshot's (or training store entry's) header but its time and hashes, and arrays."""
    from quill.snapshot import decode

    snap = decode(payload)
    volatile = ("created", "hash", "snapshot_hash", "signature")
    header = {k: v for k, v in split(payload)[0].items() if k not in volatile}
    model = {k: v for k, v in snap.model.items() if k not in volatile}
    return header | {"model": model}, {k: np.asarray(v).tobytes() for k, v in snap.arrays.items()}


def _stroke_counts(items, model):
    """A `then` for fit_parallel (module level: it goes to the workers)."""
    return len(items), model.stroke_counts_.tolist(), os.getpid()


def test_parallel_training_gives_the_serial_models(groups, serial, serial_result):
    res = train_prepared(groups, PARAMS, progress=False, n_jobs=2)
    assert list(res.models) == list(serial) == sorted(CHARS)  # the groups' order, all fitted
    for char, model in res.models.items():
        _same(model, serial[char])
    # without a guard the workers encode their models: the same snapshots as serial encoding
    assert list(res.snapshots) == list(res.training) == list(serial)
    for char, payload in res.snapshots.items():
        assert _content(payload) == _content(serial_result.snapshots[char])
        assert _content(res.training[char]) == _content(serial_result.training[char])
    # `then` runs where the model was fitted, on the fitted model
    got = dict(fit_parallel(groups, {**DEFAULT_PARAMS, **PARAMS}, n_jobs=2, then=_stroke_counts))
    for char, (n, counts, pid) in got.items():
        assert n == len(groups[char]) and counts == serial[char].stroke_counts_.tolist()
        assert pid != os.getpid()
    # a job that cannot be fitted says why, the others are unaffected
    jobs = {"a": groups["a"], "z": groups["z"][:2]}
    got = dict(fit_parallel(jobs, {**DEFAULT_PARAMS, **PARAMS}, n_jobs=2))
    assert isinstance(got["z"], str) and "no stroke count" in got["z"]
    _same(got["a"], serial["a"])


KIN_CHARS = "aes"
KIN_PARAMS = {"n_estimators": 4, "random_state": 1, "kinematics": True, "guard": True}


def test_guarded_training_vets_in_the_workers_as_guard_models_would(uji_v1):
    """With kinematics and the guard, each worker vets its model with the reader fitted first
    and encodes it: the models, snapshots and guard reports equal a serial fit followed by
    guard.guard_models over all the models (the path before the workers vetted)."""
    from dataclasses import replace

    from quill.guard import fit_reader, guard_models
    from quill.training import _encoded

    readers = prepare_all(select(uji_v1.samples, "aeosuxzkt"))[0]
    groups = by_char(p for p in readers if p.char in KIN_CHARS)
    params = {**DEFAULT_PARAMS, **KIN_PARAMS}
    # the reader train_prepared fits itself: too weak on these few writers to guard (0.69)
    models = dict(fit_parallel(groups, params, n_jobs=1))
    weak = guard_models(models, readers, params["random_state"])
    kw = {"progress": False, "n_jobs": 2}
    assert weak.reader_accuracy is not None and not weak.reports
    assert train_prepared(groups, KIN_PARAMS, reader_items=readers, **kw).guard == weak
    # a reader taken as good enough: every worker vets its model with it
    reader = replace(fit_reader(readers, random_state=params["random_state"]), accuracy=1.0)
    guarding = guard_models(models, (), params["random_state"], reader)
    assert len(guarding.reports) == len(KIN_CHARS)
    assert any(r.ruled_out for r in guarding.reports.values())  # the weights do change
    for n_jobs in (1, 2):
        res = train_prepared(groups, KIN_PARAMS, reader=reader, **{**kw, "n_jobs": n_jobs})
        assert list(res.models) == sorted(KIN_CHARS) and not res.failed
        assert res.guard == guarding
        for char, model in res.models.items():
            _same(model, models[char])
            for S, anchors in model.anchors_.items():
                np.testing.assert_array_equal(anchors.weight, models[char].anchors_[S].weight)
            snap, train = _encoded(models[char], groups[char], 1, params)
            assert _content(res.snapshots[char]) == _content(snap)
            assert _content(res.training[char]) == _content(train)


def test_jobs_go_costliest_first(groups):
    """The scheduling estimate grows with the letters and with the square of their strokes."""
    items = [p for g in groups.values() for p in g]
    one = [p for p in items if p.n_strokes == 1][:4]
    two = [p for p in items if p.n_strokes == 2][:1]
    assert len(one) == 4 and len(two) == 1
    assert job_cost(one) == 4 and job_cost(two) == 4 and job_cost([*one, *two]) == 8
    assert job_cost([]) == 0


def test_dask_backend_gives_the_serial_models(groups, serial):
    """The cluster path: the same call inside joblib.parallel_config(backend="dask")."""
    distributed = pytest.importorskip("distributed")
    from joblib import parallel_config

    with (
        distributed.LocalCluster(
            n_workers=2, threads_per_worker=1, processes=False, dashboard_address=None
        ) as cluster,
        distributed.Client(cluster),
        parallel_config(backend="dask"),
    ):
        models = train_prepared(groups, PARAMS, progress=False, n_jobs=None).models
    assert list(models) == list(serial)
    for char, model in models.items():
        _same(model, serial[char])


def _pid(_items, _model):
    return os.getpid()


def _children() -> set[int]:
    """This process's child processes (loky's workers among them)."""
    out: set[int] = set()
    for task in os.listdir("/proc/self/task"):
        with open(f"/proc/self/task/{task}/children") as f:
            out |= {int(p) for p in f.read().split()}
    return out


def test_workers_started_ahead_are_the_ones_that_train(groups):
    """start_workers (quill train calls it before reading the data) starts the pool that
    fit_parallel then uses: no second start inside the training."""
    from quill.training import start_workers

    thread = start_workers(2)
    thread.join(120)
    assert not thread.is_alive() and thread.pids and os.getpid() not in thread.pids
    before = _children()
    assert thread.pids <= before
    jobs = {c: groups[c] for c in "ae"}
    got = dict(fit_parallel(jobs, {**DEFAULT_PARAMS, **PARAMS}, n_jobs=2, then=_pid))
    assert set(got.values()) <= before  # workers that were up before the fit began

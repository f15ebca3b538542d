"""Training characters in parallel (quill.training.fit_parallel) gives the serial models."""

import numpy as np
import pytest
from quill.preprocessing import prepare_all
from quill.training import DEFAULT_PARAMS, by_char, fit_parallel, select, train_prepared

CHARS = "aeosz"
PARAMS = {"n_estimators": 6, "random_state": 3, "kinematics": False}


@pytest.fixture(scope="module")
def groups(uji_v1):
    return by_char(prepare_all(select(uji_v1.samples, CHARS))[0])


@pytest.fixture(scope="module")
def serial(groups):
    return train_prepared(groups, PARAMS, progress=False, n_jobs=1).models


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


def test_parallel_training_gives_the_serial_models(groups, serial):
    res = train_prepared(groups, PARAMS, progress=False, n_jobs=2)
    assert list(res.models) == list(serial) == sorted(CHARS)  # the groups' order, all fitted
    for char, model in res.models.items():
        _same(model, serial[char])
    # a job that cannot be fitted says why, the others are unaffected
    jobs = {"a": groups["a"], "z": groups["z"][:2]}
    got = dict(fit_parallel(jobs, {**DEFAULT_PARAMS, **PARAMS}, n_jobs=2))
    assert isinstance(got["z"], str) and "no stroke count" in got["z"]
    _same(got["a"], serial["a"])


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

"""The evaluation's faster paths give the same numbers bit for bit: the judges' outer folds of
many comparisons in one pool (`judge.judge_panels`), the legibility guard of every writer fold
in worker processes (`fold_models.guard_folds`), the boosting judge's quantile codes."""

import copy
from dataclasses import replace

import numpy as np
import pytest
from quill.evaluation import judge
from quill.evaluation.features import feature_groups, feature_matrix
from quill.evaluation.generation import render_all
from quill.preprocessing import prepare_all

CHARS = "abekt"
TEST = {"uji-w01", "uji-w04", "uji-w07", "uji-w09"}


@pytest.fixture(scope="module")
def sides(uji_v1):
    items = render_all(prepare_all([s for s in uji_v1.samples if s.char in CHARS])[0])
    real = [p for p in items if p.writer in TEST]
    other = [p for p in items if p.writer not in TEST]
    return real, other


def _same(a: dict[str, judge.JudgeResult], b: dict[str, judge.JudgeResult]) -> None:
    assert list(a) == list(b)
    for kind in a:
        x, y = a[kind], b[kind]
        for s, t in zip(x.scores, y.scores, strict=True):
            assert s.shape == t.shape and np.array_equal(s, t, equal_nan=True)
        assert np.array_equal(x.trials.correct, y.trials.correct)
        assert np.array_equal(x.trials.chars, y.trials.chars)
        assert np.array_equal(x.c2st, y.c2st, equal_nan=True) and x.tuned == y.tuned


def test_panels_in_one_pool_equal_one_panel_at_a_time(sides):
    real, other = sides
    writers = sorted({p.writer for p in other})
    fake = [p for p in other if p.writer in writers[:3]]
    extra = [p for p in other if p.writer not in writers[:3]]
    Xr, Xf, Xe = feature_matrix(real), feature_matrix(fake), feature_matrix(extra)
    first = judge.judge_panel(
        real, fake, 1, synth_groups=[p.writer for p in fake], extra_real=extra, X=(Xr, Xf)
    )
    tuned = {k: r.tuned for k, r in first.items()}
    kwargs = [
        dict(real=real, synth=fake, random_state=1, synth_groups=[p.writer for p in fake]),
        dict(real=real, synth=fake, random_state=1, extra_real=extra, X_extra=Xe, X=(Xr, Xf)),
        dict(real=real, synth=other, random_state=2, judges=("boosting", "knn"), tuned=tuned),
        dict(
            real=real,
            synth=fake,
            random_state=1,
            judges=("logistic",),
            X=(Xr, Xf),
            columns=feature_groups()["size"],
        ),
    ]
    one_by_one = [judge.judge_panel(**kw) for kw in kwargs]
    for n_jobs in (1, 2):
        pooled = judge.judge_panels([judge.Comparison(**kw) for kw in kwargs], n_jobs)
        for a, b in zip(pooled, one_by_one, strict=True):
            _same(a, b)
    assert all(len(r.tuned) > 1 for r in one_by_one[0].values())  # several outer folds
    assert one_by_one[2]["boosting"].tuned == tuned["boosting"]  # given, not re-tuned


def test_guard_of_every_fold_in_workers_equals_guard_models_fold_by_fold(uji_v1):
    from quill.evaluation.fold_models import guard_folds
    from quill.guard import fit_reader, guard_models
    from quill.training import DEFAULT_PARAMS, by_char, fit_parallel

    prepared = prepare_all([s for s in uji_v1.samples if s.char in "aeosuxzkt"])[0]
    params = {**DEFAULT_PARAMS, "n_estimators": 4, "random_state": 1, "kinematics": True}
    groups = by_char(p for p in prepared if p.char in "aes")
    fitted = dict(fit_parallel(groups, params, n_jobs=1))
    readers = {0: prepared, 1: [p for p in prepared if p.writer != "uji-w01"]}
    models = {f: copy.deepcopy(fitted) for f in readers}
    expect = copy.deepcopy(models)
    for f, fm in expect.items():  # a reader taken as good enough, so that the guard vets
        reader = replace(fit_reader(readers[f], random_state=1), accuracy=1.0)
        assert guard_models(fm, readers[f], 1, reader).reports
    for n_jobs in (1, 2):
        got = copy.deepcopy(models)
        found = guard_folds(got, readers, 1, n_jobs, min_accuracy=0.0)
        assert sorted(found) == [0, 1] and all(r is not None for r in found.values())
        changed = False
        for f in got:
            for c, model in got[f].items():
                for S, anchors in model.anchors_.items():
                    w, w0 = anchors.weight, expect[f][c].anchors_[S].weight
                    assert (w is None) == (w0 is None)
                    if w is not None:
                        np.testing.assert_array_equal(w, w0)
                        changed |= bool((w == 0).any())
        assert changed  # the guard did rule anchors out
    assert all(a.weight is None for m in models[0].values() for a in m.anchors_.values())


def test_quantile_codes_equal_nanpercentile_and_counted_edges():
    import warnings

    rng = np.random.default_rng(5)
    A = rng.normal(size=(300, 40))
    A[:, 5] = 1.0  # constant
    A[:, 6] = np.round(A[:, 6])  # few distinct values
    A[rng.random(300) < 0.3, 10:20] = np.nan  # an absent stroke: the same rows
    A[:, 20:30][rng.random((300, 10)) < 0.5] = np.nan  # other patterns
    A[:, 30] = np.nan  # never observed
    A[:299, 31] = np.nan  # one value
    q = np.linspace(0, 100, 33)[1:-1]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        want = np.nanpercentile(A, q, axis=0)
    got = judge._nanpercentile_columns(A, q)
    assert np.array_equal(got, want, equal_nan=True)
    B = rng.normal(size=(50, 40))
    B[::3, 10:20] = np.nan
    C_tr, C_te = judge._quantile_codes(A, B)
    for C, M in ((C_tr, A), (C_te, B)):
        old = (M[:, None, :] > want[None]).sum(axis=1).astype(float)
        old[np.isnan(M)] = np.nan
        old[:, np.isnan(A).all(axis=0)] = 0.0
        assert np.array_equal(C, old, equal_nan=True)

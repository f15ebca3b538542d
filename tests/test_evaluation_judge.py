"""The automatic judge on controlled cases whose answer is known, on real UJI v1 letters."""

import numpy as np
import pytest

from shared.evaluation import judge
from shared.evaluation.features import feature_matrix, feature_names
from shared.preprocessing import Prepared, prepare_all, stroke_points, stroke_vector


@pytest.fixture(scope="module")
def letters(uji_v1):
    from shared.evaluation.generation import render_all

    prepared, _ = prepare_all([s for s in uji_v1.samples if s.char.isalpha()])
    items = render_all(prepared)
    return items, feature_matrix(items)


def _split(items, X, test):
    r = np.array([p.writer in test for p in items])
    return (
        [p for p, k in zip(items, r, strict=True) if k],
        X[r],
        [p for p, k in zip(items, r, strict=True) if not k],
        X[~r],
    )


def _trial(real, Xr, synth, Xs, seed=0, synth_groups=None):
    w = [p.writer for p in real]
    s_r, s_s = judge.cross_fit_scores(
        Xr, w, Xs, n_folds=4, random_state=seed, synth_groups=synth_groups
    )
    t = judge.five_choice(
        [p.char for p in real],
        s_r,
        [p.char for p in synth],
        s_s,
        random_state=seed,
        writers_real=w,
    )
    return t, judge.c2st(s_r, s_s)


def _reversed(p: Prepared) -> Prepared:
    """Every stroke written backwards, strokes in reverse order."""
    pts = stroke_points(p.strokes)[::-1, ::-1]
    return Prepared(
        p.char,
        p.writer,
        np.array([stroke_vector(x) for x in pts]),
        p.durations[::-1].copy(),
        p.norm,
    )


def _constant_speed(p: Prepared) -> Prepared:
    """The same paths traced at constant speed (arc-length resampling)."""
    out = []
    for x in stroke_points(p.strokes):
        s = np.concatenate([[0], np.cumsum(np.linalg.norm(np.diff(x, axis=0), axis=1))])
        u = np.linspace(0, s[-1], len(x))
        out.append(
            stroke_vector(np.column_stack([np.interp(u, s, x[:, 0]), np.interp(u, s, x[:, 1])]))
        )
    return Prepared(p.char, p.writer, np.array(out), p.durations.copy(), p.norm)


TEST_SETS = [
    {"uji-w01", "uji-w04", "uji-w07", "uji-w09"},
    {"uji-w02", "uji-w03", "uji-w05", "uji-w08"},
    {"uji-w01", "uji-w02", "uji-w06", "uji-w08"},
]


def test_real_against_real_is_at_chance(letters):
    """Unseen writers against other unseen writers: nothing to find, accuracy ~ 0.2."""
    items, X = letters
    accs, aucs = [], []
    for k, test in enumerate(TEST_SETS):
        real, Xr, other, Xo = _split(items, X, test)
        t, (_, auc) = _trial(real, Xr, other, Xo, k, synth_groups=[p.writer for p in other])
        assert t.n > 400
        accs.append(t.accuracy)
        aucs.append(auc)
    assert 0.1 < np.mean(accs) < 0.3, accs
    assert 0.38 < np.mean(aucs) < 0.62, aucs


@pytest.mark.parametrize("wrong", [_reversed, _constant_speed])
def test_an_obviously_wrong_generator_is_always_found(letters, wrong):
    items, X = letters
    real, Xr, other, _ = _split(items, X, TEST_SETS[0])
    bad = [wrong(p) for p in other]
    t, (acc, auc) = _trial(real, Xr, bad, feature_matrix(bad))
    assert t.accuracy > 0.9 and auc > 0.95 and acc > 0.85


def test_five_choice_counts_and_decoy_writers():
    rng = np.random.default_rng(0)
    chars_r = np.repeat(["a", "b"], 8)
    writers = np.tile(np.repeat(["w1", "w2", "w3", "w4"], 2), 2)
    s_r = rng.random(16) * 0.5
    chars_s = np.array(["a"] * 5 + ["b"] * 5)
    sure = judge.five_choice(chars_r, s_r, chars_s, np.ones(10), writers_real=writers)
    assert sure.n == 10 and sure.accuracy == 1.0
    never = judge.five_choice(chars_r, s_r, chars_s, np.full(10, -1.0), writers_real=writers)
    assert never.accuracy == 0.0
    three = writers.copy()
    three[three == "w4"] = "w3"  # only 3 distinct writers: no trial can be built
    assert judge.five_choice(chars_r, s_r, chars_s, np.ones(10), writers_real=three).n == 0
    guess = judge.five_choice(
        np.repeat("a", 20000), rng.random(20000), np.repeat("a", 5000), rng.random(5000)
    )
    assert guess.accuracy == pytest.approx(0.2, abs=0.02)


def test_cross_fitting_never_scores_a_writer_it_was_fitted_on():
    rng = np.random.default_rng(1)
    writers = np.repeat([f"w{i}" for i in range(4)], 30)
    X_real = rng.normal(size=(120, 5)) + np.repeat(rng.normal(size=(4, 5)) * 3, 30, axis=0)
    s_r, s_s = judge.cross_fit_scores(X_real, writers, rng.normal(size=(60, 5)), n_folds=4)
    assert np.isfinite(s_r).all() and np.isfinite(s_s).all()
    f_real, _ = judge.fold_ids(writers, 60, 4)
    for w in np.unique(writers):
        assert len(set(f_real[writers == w])) == 1  # a writer sits in exactly one fold


def test_feature_layout():
    assert len(feature_names()) == len(set(feature_names())) == 104


def test_writer_splits_hold_out_four_distinct_writers():
    from shared.evaluation.runner import writer_folds

    writers = [f"w{i}" for i in range(9)]
    splits = writer_folds(writers, 3, 4, random_state=0)
    assert len(splits) == 3
    for train, test in splits:
        assert len(test) == 4 and len(train) == 5 and not set(train) & set(test)
    assert set().union(*(set(t) for _, t in splits)) == set(writers)  # everyone tested
    many = writer_folds([f"w{i}" for i in range(60)], 3, 4)
    tests = [set(t) for _, t in many]
    assert all(len(t) == 20 for t in tests) and not (tests[0] & tests[1])  # disjoint folds

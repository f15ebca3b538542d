"""The automatic judge on controlled cases whose answer is known, on real UJI v1 letters."""

import numpy as np
import pytest
from quill.evaluation import judge
from quill.evaluation.features import feature_matrix, feature_names
from quill.preprocessing import Prepared, prepare_all, stroke_points, stroke_vector


@pytest.fixture(scope="module")
def letters(uji_v1):
    from quill.evaluation.generation import render_all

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


def test_feature_layout(letters):
    from quill.evaluation.features import feature_groups, shape_matrix

    items, X = letters
    names = feature_names()
    assert len(names) == len(set(names)) == X.shape[1]
    groups = feature_groups()
    assert set(groups) == {"shape", "size", "speed", "curvature", "timing", "strokes"}
    assert (np.sum(list(groups.values()), axis=0) == 1).all()  # a partition of the columns
    assert np.isfinite(X[:, ~groups["strokes"]]).all()
    one = np.array([p.n_strokes == 1 for p in items])
    assert np.isnan(X[one][:, groups["strokes"]]).all()  # no stroke 2: NaN, not 0
    w, h = X[:, names.index("size_width_mm")], X[:, names.index("size_height_mm")]
    assert 0.5 < np.median(w / h) < 1.0 and 5 < np.median(h) < 200  # mm, aspect kept
    assert np.allclose(shape_matrix(items[:5])[:, :32], X[:5, :32])  # shape_ = shape_matrix


def test_char_standardizer_z_scores_within_character():
    rng = np.random.default_rng(0)
    chars = np.repeat(["a", "b"], 200)
    X = np.column_stack([np.where(chars == "a", 10.0, -5.0) + rng.normal(size=400)])
    ref = np.arange(400) % 2 == 0
    Z = judge.CharStandardizer(shrink=0).fit(X, chars, ref).transform(X, chars)
    for c in "ab":
        assert abs(Z[(chars == c) & ref].mean()) < 1e-9
        assert Z[(chars == c) & ref].std(ddof=1) == pytest.approx(1.0)
    unseen = judge.CharStandardizer().fit(X, chars, ref).transform(X[:3], np.array(["z"] * 3))
    assert np.isfinite(unseen).all()  # unseen character: pooled statistics


def test_stroke_count_standardizer_z_scores_within_character_and_count():
    rng = np.random.default_rng(0)
    chars = np.repeat(["a", "b"], 400)
    counts = np.tile(np.repeat([1, 2], 200), 2)
    X = np.column_stack([np.where(counts == 2, 5.0, 0.0) + rng.normal(size=800)])
    ref = np.arange(800) % 2 == 0
    st = judge.StrokeCountStandardizer(shrink=0.5).fit(X, chars, counts, ref)
    Z = st.transform(X, chars, counts)
    for c in "ab":
        for n in (1, 2):
            rows = (chars == c) & (counts == n) & ref
            assert abs(Z[rows].mean()) < 0.05 and Z[rows].std() == pytest.approx(1.0, abs=0.05)
    unseen = st.transform(X[:3], np.array(["a"] * 3), np.array([3] * 3))  # the char's
    assert np.isfinite(unseen).all()


def test_density_scores_find_a_spread_out_class_and_marginalize_absent_columns():
    rng = np.random.default_rng(0)
    Z_tr = np.vstack([rng.normal(size=(300, 2)), 3 * rng.normal(size=(300, 2))])
    y_tr = np.repeat([0, 1], 300)
    Z_te = np.array([[0.0, 0.0], [4.0, -4.0], [0.0, np.nan], [np.nan, np.nan]])
    s = judge._density_scores(Z_tr, y_tr, Z_te, (0.5,))[0]
    assert s[0] < 0.3 and s[1] > 0.9 and s[2] < 0.5 and s[3] == 0.5


def test_knn_scores_are_class_balanced_distances():
    X_tr = np.array([[0.0], [0.2], [5.0], [5.2]])
    y_tr = np.array([0, 0, 1, 1])
    c_tr = np.array(["a"] * 4)
    s = judge._knn_scores(
        X_tr, y_tr, c_tr, np.array([[0.1], [5.1], [0.0]]), np.array(["a", "a", "b"]), (1,)
    )
    assert s[0, 0] < 0.1 and s[0, 1] > 0.9 and s[0, 2] == 0.5  # 'b' unseen: no opinion


@pytest.mark.parametrize("kind", judge.PANEL)
def test_every_panel_judge_finds_a_shifted_class_and_never_scores_extra_rows(kind):
    rng = np.random.default_rng(2)
    writers = np.repeat([f"w{i}" for i in range(4)], 40)
    chars = np.tile(np.repeat(["a", "b"], 20), 4)
    X_real = rng.normal(size=(160, 6))
    X_synth = rng.normal(size=(120, 6)) + 1.5
    s_r, s_s = judge.cross_fit_scores(
        X_real,
        writers,
        X_synth,
        kind,
        4,
        0,
        None,
        chars,
        np.tile(["a", "b"], 60),
        X_extra=rng.normal(size=(50, 6)),
        writers_extra=["e"] * 50,
        chars_extra=["a"] * 50,
    )
    assert len(s_r) == 160 and len(s_s) == 120
    assert judge.c2st(s_r, s_s)[1] > 0.85


def test_writer_splits_hold_out_four_distinct_writers():
    from quill.evaluation.folds import writer_folds

    writers = [f"w{i}" for i in range(9)]
    splits = writer_folds(writers, 3, 4, random_state=0)
    assert len(splits) == 3
    for train, test in splits:
        assert len(test) == 4 and len(train) == 5 and not set(train) & set(test)
    assert set().union(*(set(t) for _, t in splits)) == set(writers)  # everyone tested
    many = writer_folds([f"w{i}" for i in range(60)], 3, 4)
    tests = [set(t) for _, t in many]
    assert all(len(t) == 20 for t in tests) and not (tests[0] & tests[1])  # disjoint folds


def test_outer_folds_in_processes_give_the_same_scores_as_in_one():
    rng = np.random.default_rng(3)
    X_real, X_synth = rng.normal(size=(120, 12)), rng.normal(0.4, 1.0, size=(40, 12))
    writers = np.repeat(np.arange(6), 20).astype(str)
    one = judge.cross_fit_scores(X_real, writers, X_synth, "logistic", 3, 0)
    two = judge.cross_fit_scores(X_real, writers, X_synth, "logistic", 3, 0, n_jobs=2)
    assert np.all(np.isfinite(one[0])) and np.all(np.isfinite(one[1]))
    np.testing.assert_allclose(two[0], one[0])
    np.testing.assert_allclose(two[1], one[1])
    assert one[1].mean() > one[0].mean()  # the shifted class scores as synthetic


def test_given_hyper_parameters_replace_the_inner_tuning():
    rng = np.random.default_rng(4)
    X_real, X_synth = rng.normal(size=(120, 12)), rng.normal(0.3, 1.0, size=(40, 12))
    writers = np.repeat(np.arange(6), 20).astype(str)
    chosen: dict[int, int] = {}
    tuned_here = judge.cross_fit_scores(X_real, writers, X_synth, "logistic", 3, 0, chosen=chosen)
    assert sorted(chosen) == [0, 1, 2]
    assert all(0 <= v < len(judge.LOGISTIC_GRID) for v in chosen.values())
    given = judge.cross_fit_scores(X_real, writers, X_synth, "logistic", 3, 0, tuned=chosen)
    np.testing.assert_allclose(given[1], tuned_here[1])
    other = {k: (v + 1) % len(judge.LOGISTIC_GRID) for k, v in chosen.items()}
    moved = judge.cross_fit_scores(X_real, writers, X_synth, "logistic", 3, 0, tuned=other)
    assert not np.allclose(moved[1], tuned_here[1])  # the given candidate is the one used

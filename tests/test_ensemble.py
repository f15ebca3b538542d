import numpy as np
import pytest
from quill.baselines import BICGaussianMixture, SingleGaussian
from quill.ensemble import EnsembleIOC
from quill.gaussian import LowRankGaussian
from quill.preprocessing import prepare_all
from scipy import stats
from scipy.special import logsumexp


def _letters(uji_v1, char):
    prepared, _ = prepare_all([s for s in uji_v1.samples if s.char == char])
    return np.array([p.strokes[0] for p in prepared if p.n_strokes == 1])


def test_low_rank_gaussian_matches_dense():
    rng = np.random.default_rng(0)
    Z = rng.normal(size=(6, 15))
    g = LowRankGaussian.fit(Z)
    x = rng.normal(size=(4, 15))
    dense = stats.multivariate_normal(Z.mean(0), np.cov(Z.T) + 0.03 * np.eye(15))
    np.testing.assert_allclose(g.logpdf(x, 0.03), dense.logpdf(x), rtol=1e-10)
    prior = rng.normal(size=(15, 3))
    gs = LowRankGaussian.fit(Z, prior, 0.4)
    cov = 0.6 * np.cov(Z.T) + 0.4 * prior @ prior.T + 0.03 * np.eye(15)
    np.testing.assert_allclose(
        gs.logpdf(x, 0.03), stats.multivariate_normal(Z.mean(0), cov).logpdf(x), rtol=1e-10
    )


@pytest.mark.parametrize("splitter", ["random", "entropy"])
def test_eq4_cost_equals_brute_force_mixture(uji_v1, splitter):
    X = _letters(uji_v1, "o")
    m = EnsembleIOC(
        n_estimators=7,
        max_depth=2,
        min_samples_leaf=2,
        splitter=splitter,
        shrinkage=0.3,
        random_state=3,
    ).fit(X)
    prior = np.cov(X.T)
    terms = []  # every (tree, leaf) separately, no merging, dense covariances
    for t in range(m.partition_.shape[1]):
        for lab in np.unique(m.partition_[:, t]):
            Z = X[m.partition_[:, t] == lab]
            C = np.cov(Z.T) if len(Z) > 1 else np.zeros((200, 200))
            cov = 0.7 * C + 0.3 * prior + m.reg_covar * np.eye(200)
            w = len(Z) / (len(X) * m.partition_.shape[1])
            terms.append(np.log(w) + stats.multivariate_normal(Z.mean(0), cov).logpdf(X[:5]))
    brute = -logsumexp(np.array(terms), axis=0)
    np.testing.assert_allclose(m.cost(X[:5]), brute, rtol=1e-8)
    assert m.leaf_weights_.sum() == pytest.approx(1.0)


def test_leaf_frequencies_follow_leaf_sizes(uji_v1):
    X = _letters(uji_v1, "c")
    m = EnsembleIOC(n_estimators=5, max_depth=2, min_samples_leaf=2, random_state=0).fit(X)
    leaves = m.sample_leaves(40_000, random_state=1)
    observed = np.bincount(leaves, minlength=len(m.leaf_weights_))
    expected = m.leaf_weights_ * len(leaves)
    assert stats.chisquare(observed, expected).pvalue > 1e-3


def test_entropy_splitter_respects_min_leaf(uji_v1):
    X = _letters(uji_v1, "e")
    m = EnsembleIOC(n_estimators=5, max_depth=4, min_samples_leaf=4, splitter="entropy").fit(X)
    assert min(len(idx) for idx in m.leaf_members_) >= 4
    assert max(len(idx) for idx in m.leaf_members_) < len(X)  # it did split


def test_deterministic_with_random_state(uji_v1):
    X = _letters(uji_v1, "a")
    a = EnsembleIOC(random_state=5).fit(X).sample(3, random_state=2)[0]
    b = EnsembleIOC(random_state=5).fit(X).sample(3, random_state=2)[0]
    np.testing.assert_array_equal(a, b)


def test_samples_lie_near_the_data_and_baselines_share_interface(uji_v1):
    X = _letters(uji_v1, "s")
    for model in (EnsembleIOC(), SingleGaussian(), BICGaussianMixture(max_components=3)):
        model.fit(X)
        S, _ = model.sample(20, random_state=0)
        assert S.shape == (20, 200)
        # samples score like training data, far above a shuffled (scrambled) stroke
        scrambled = X[:, np.random.default_rng(0).permutation(200)]
        assert np.median(model.score_samples(S)) > np.median(model.score_samples(scrambled))


def test_ensemble_beats_single_gaussian_on_held_out_writers(uji_v1):
    from quill.preprocessing import writer_split

    train_w, test_w = writer_split([s.writer for s in uji_v1.samples], 0.3, 0)
    wins = 0
    chars = "abcdeghmnopqsuvw"
    for ch in chars:
        prepared, _ = prepare_all([s for s in uji_v1.samples if s.char == ch])
        one = [p for p in prepared if p.n_strokes == 1]
        tr = np.array([p.strokes[0] for p in one if p.writer in train_w])
        te = np.array([p.strokes[0] for p in one if p.writer in test_w])
        if len(tr) < 6 or len(te) == 0:
            continue
        e = EnsembleIOC().fit(tr).score_samples(te).mean()
        s = SingleGaussian().fit(tr).score_samples(te).mean()
        wins += e > s
    assert wins >= 0.8 * len(chars) - 2


def test_random_trees_are_sklearns_and_leaves_equal_one_svd_per_leaf(uji_v1):
    """The fast paths of EnsembleIOC.fit give sklearn's partitions and the same leaf densities
    as one LowRankGaussian (one SVD) per leaf."""
    from quill.gaussian import fit_leaves
    from quill.partition import random_tree_leaves
    from sklearn.ensemble import RandomTreesEmbedding

    X = _letters(uji_v1, "a")
    for seed, depth, leaf in ((3, 3, 2), (11, 2, 4)):
        ref = RandomTreesEmbedding(
            n_estimators=6, max_depth=depth, min_samples_leaf=leaf, random_state=seed
        )
        np.testing.assert_array_equal(
            random_tree_leaves(X, 6, depth, leaf, seed), ref.fit(X).apply(X)
        )
    members = [np.arange(5), np.arange(3, len(X)), np.array([7])]
    for a in (0.0, 0.5):
        prior = LowRankGaussian.fit(X).factor if a > 0 else None
        for idx, g in zip(members, fit_leaves(X, members, a), strict=True):
            ref = LowRankGaussian.fit(X[idx], prior, a)
            np.testing.assert_allclose(g.logpdf(X[:6], 0.01), ref.logpdf(X[:6], 0.01), rtol=1e-9)
            np.testing.assert_allclose(g.covariance(), ref.covariance(), atol=1e-10)
            np.testing.assert_allclose(g.spread, ref.spread, rtol=1e-7, atol=1e-9)

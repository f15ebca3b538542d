"""The maximum-entropy IOC baseline (quill.maxent): gradient ascent reaches the closed form."""

import numpy as np
import pytest
from quill.blas import one_blas_thread
from quill.character_model import CharacterModel
from quill.estimator import LeafDensity, MemberDensity
from quill.maxent import MaxEntIOC
from quill.preprocessing import prepare_all
from scipy import stats


@pytest.fixture(scope="module")
def letters(uji_v1):
    prepared, _ = prepare_all([s for s in uji_v1.samples if s.char == "o"])
    return [p for p in prepared if p.n_strokes == 1]


def test_gradient_ascent_converges_to_the_gaussian_closed_form(letters):
    X = np.array([p.strokes[0] for p in letters])  # (n, 200), n < 200: singular covariance
    with one_blas_thread():  # as CharacterModel fits it (tiny matrices: threads only cost)
        m = MaxEntIOC(reg_covar=0.02).fit(X)
    obj = np.array(m.ascent_.objective)
    assert m.ascent_.converged and 5 <= m.n_iter_ < 100
    assert (np.diff(obj) >= 0).all() and obj[-1] > obj[0] + 100  # it climbed, never fell
    # the closed form: m = mean, P^-1 = biased covariance + lam I
    closed = np.cov(X.T, bias=True) + 0.02 * np.eye(200)
    np.testing.assert_allclose(m.mean_, X.mean(axis=0), atol=1e-10)
    np.testing.assert_allclose(m.covariance_, closed, atol=1e-8)
    ref = stats.multivariate_normal(X.mean(axis=0), closed)
    np.testing.assert_allclose(m.score_samples(X[:4]), ref.logpdf(X[:4]), rtol=1e-8)
    # its draws have the closed form's covariance (along its widest direction)
    S, _ = m.sample(8000, random_state=1)
    u = np.linalg.eigh(closed)[1][:, -1]  # the widest direction
    assert np.var((S - m.mean_) @ u) == pytest.approx(u @ closed @ u, rel=0.05)


def test_a_character_model_of_maxent_costs(letters):
    cm = CharacterModel("maxent").fit(letters)
    est = cm.models_[1]
    assert isinstance(est, LeafDensity) and not isinstance(est, MemberDensity)
    assert len(cm.sample(3, random_state=0)) == 3
    params, arrays = est.get_state()
    back = MaxEntIOC.from_state(params, arrays)
    X = np.array([p.strokes[0] for p in letters])
    np.testing.assert_allclose(back.score_samples(X), est.score_samples(X), rtol=1e-12)
    with pytest.raises(ValueError, match="reg_covar"):
        MaxEntIOC(reg_covar=0).fit(X)

"""scikit-learn's own estimator checks on EnsembleIOC, and the leaf-density estimator contract
(quill.estimator) as CharacterModel uses it.

Only named checks are expected to fail, each with the reason; small default sizes keep the
suite fast (the checks fit on tens of rows)."""

import numpy as np
import pytest
from quill.baselines import BICGaussianMixture, SingleGaussian
from quill.character_model import CharacterModel
from quill.ensemble import EnsembleIOC
from quill.estimator import LeafDensity, MemberDensity
from quill.preprocessing import prepare_all
from sklearn.utils.estimator_checks import parametrize_with_checks

# check name -> why EnsembleIOC cannot pass it; none today (the checks run unfiltered)
EXPECTED_FAILED: dict[str, str] = {}


@parametrize_with_checks(
    [EnsembleIOC(n_estimators=5)], expected_failed_checks=lambda est: EXPECTED_FAILED
)
def test_sklearn_estimator_checks(estimator, check):
    check(estimator)


def test_the_estimators_meet_the_contract():
    X = np.random.default_rng(0).normal(size=(30, 4))
    for est in (EnsembleIOC(n_estimators=3), SingleGaussian(), BICGaussianMixture(2)):
        fitted = est.fit(X)
        assert isinstance(fitted, LeafDensity)
    assert isinstance(EnsembleIOC(n_estimators=3).fit(X), MemberDensity)
    assert isinstance(SingleGaussian().fit(X), MemberDensity)
    assert not isinstance(BICGaussianMixture(2).fit(X), MemberDensity)  # keeps no members
    assert not isinstance(SingleGaussian(), MemberDensity)  # not fitted: no members yet


def test_character_model_clones_its_estimator_and_seeds_it(uji_v1):
    items, _ = prepare_all([s for s in uji_v1.samples if s.char == "o"])
    proto = EnsembleIOC(n_estimators=3, random_state=99)
    m = CharacterModel(proto, random_state=5).fit(items)
    assert not hasattr(proto, "leaves_")  # the prototype itself is never fitted
    fitted = next(iter(m.models_.values()))
    assert fitted.n_estimators == 3 and fitted.random_state == 5
    state, _ = m.get_state()
    assert state["estimator"] == "ensemble" and state["params"]["n_estimators"] == 3
    assert "random_state" not in state["params"]  # the model's own, stored once


def test_flat_training_params_split_between_model_and_estimator():
    m = CharacterModel.from_params(
        {"estimator": "gmm", "n_estimators": 8, "max_components": 2, "kinematics": True}
    )
    assert isinstance(m.estimator, BICGaussianMixture) and m.estimator.max_components == 2
    assert m.kinematics is True  # the model's own parameter, not the estimator's
    with pytest.raises(ValueError, match="unknown estimator 'forest'"):
        CharacterModel.from_params({"estimator": "forest"})


def test_an_object_that_is_no_estimator_is_refused_by_name(uji_v1):
    items, _ = prepare_all([s for s in uji_v1.samples if s.char == "o"])
    with pytest.raises(TypeError, match="LeafDensity"):
        CharacterModel(object()).fit(items)  # type: ignore[arg-type]

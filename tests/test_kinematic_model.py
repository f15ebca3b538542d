"""Per-anchor kinematic model: the position-space offset and residual restore the anchor's
spread."""

import numpy as np
import pytest
from quill.character_model import CharacterModel
from quill.ensemble import EnsembleIOC
from quill.kinematic_model import RESIDUAL_RANK, StrokeKinematics, timing_scale
from quill.lognormal import PHASE_GRID, positions
from quill.preprocessing import prepare_all, stroke_points

NOISE = 0.05  # small enough that the lognormal map is close to its linearization


@pytest.fixture(scope="module")
def model_B(uji_v1):
    items, _ = prepare_all([s for s in uji_v1.samples if s.char == "B"])
    return CharacterModel(EnsembleIOC(n_estimators=4), kinematics=True).fit(items)


def _widest_anchor(model):
    """(kinematics, centre (100, 2), spread SD (100, 2), index) of the anchor stroke with the
    largest neighbourhood spread."""
    key = max(model.kinematics_, key=lambda k: len(model.models_[k[0]].X_))
    kin, (centre, F) = model.kinematics_[key], model.anchors_[key[0]].stroke(key[1])
    k = int(np.argmax(np.where(kin.ok, np.linalg.norm(F, axis=(1, 2)), -1)))
    sd = np.sqrt((F[k] ** 2).sum(axis=1))
    return kin, stroke_points(centre[k]), stroke_points(sd), k


def _draw(kin: StrokeKinematics, k: int, n: int, residual: bool) -> np.ndarray:
    """(n, 100, 2) g(f_k + sqrt(s) S G eps) [+ offset + sqrt(s) R eps] of leaf k."""
    K = int(kin.n_components[k])
    P = 6 * K + 2
    eps = np.random.default_rng(0).standard_normal((n, kin.factor.shape[2]))
    f = kin.mean[k, :P] + np.sqrt(NOISE) * (eps @ kin.factor[k, :P].T) * timing_scale(K)
    pts = positions(f[:, 2:].reshape(n, K, 6), f[:, :2], PHASE_GRID)
    if residual:
        coef = eps @ kin.residual_map[k].T  # (n, q)
        pts = pts + kin.offset[k] + np.sqrt(NOISE) * np.einsum("nar,br->bna", kin.residual[k], coef)
    return pts


def test_offset_and_residual_reproduce_the_anchor_centre_and_spread(model_B):
    kin, centre, sd, k = _widest_anchor(model_B)
    leaf_sd = np.sqrt(NOISE) * sd
    full = _draw(kin, k, 4000, residual=True)
    bare = _draw(kin, k, 4000, residual=False)
    np.testing.assert_allclose(full.mean(axis=0), centre, atol=0.1 * leaf_sd.max())
    ratio = np.median(full.std(axis=0)) / np.median(leaf_sd)
    assert 0.93 < ratio < 1.05  # residual = F alone (no J S G removed) gives ~1.09
    # without the residual the lognormal draw (no timing spread) misses part of the spread
    assert np.median(bare.std(axis=0)) < 0.9 * np.median(full.std(axis=0))


def test_residual_arrays_round_trip_and_stay_bounded(model_B):
    for kin in model_B.kinematics_.values():
        assert kin.residual.shape[-1] <= RESIDUAL_RANK
        back = StrokeKinematics.from_arrays(kin.arrays())
        for name in ("offset", "residual", "residual_map"):
            np.testing.assert_array_equal(getattr(back, name), getattr(kin, name))
        old = {k: v for k, v in kin.arrays().items() if "offset" not in k and "resid" not in k}
        assert StrokeKinematics.from_arrays(old).residual is None  # older snapshots still load
        bad = {**kin.arrays(), "kin_residual_map": kin.residual_map[:, :, :1]}
        if kin.factor.shape[2] > 1:
            with pytest.raises(ValueError, match="residual"):
                StrokeKinematics.from_arrays(bad)


def test_a_refit_with_one_more_letter_reuses_the_cached_extractions_and_equals_a_fresh_fit(
    uji_v1,
):
    """The learner's retrain path: fitting again after one more letter finds most anchors'
    extractions in this process's memo (quill.kinematic_model.EXTRACTIONS), and the
    kinematics are bit for bit those of a fit with an empty memo (same algorithm, same data)."""
    from quill.kinematic_model import EXTRACTIONS

    items, _ = prepare_all([s for s in uji_v1.samples if s.char == "a"])

    def fit(letters):
        return CharacterModel(EnsembleIOC(n_estimators=2), kinematics=True).fit(letters)

    EXTRACTIONS.clear()
    fit(items[:-1])
    first = EXTRACTIONS.misses
    assert EXTRACTIONS.hits == 0 and first > 5
    cached = fit(items)
    assert EXTRACTIONS.hits >= 3  # the unchanged anchors' extractions (the costly solves)
    assert EXTRACTIONS.misses - first < first
    EXTRACTIONS.clear()
    uncached = fit(items)
    assert EXTRACTIONS.hits == 0
    assert cached.kinematics_.keys() == uncached.kinematics_.keys()
    for key, kin in cached.kinematics_.items():
        for name, arr in kin.arrays().items():
            np.testing.assert_array_equal(arr, uncached.kinematics_[key].arrays()[name], name)

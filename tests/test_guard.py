"""The legibility guard on real UJI letters: a real recognizer weighs a real model's anchors,
rules out a model whose letters are another character, and the weights reach synthesis and
the snapshot."""

import copy
from dataclasses import replace

import numpy as np
import pytest
from quill import guard, model_store
from quill.anchors import Anchors
from quill.character_model import CharacterModel
from quill.ensemble import EnsembleIOC
from quill.preprocessing import prepare_all
from quill.synthesis import _anchor_units, draw, usable_anchors


@pytest.fixture(scope="module")
def letters(uji_v1):
    prepared, _ = prepare_all(uji_v1.samples)
    return prepared


@pytest.fixture(scope="module")
def reader(letters):
    found = guard.fit_reader(letters, per_char=12, random_state=0)
    assert found is not None and 0.5 < found.accuracy <= 1.0
    return found.recognizer


def _model(letters, char):
    items = [p for p in letters if p.char == char]
    return CharacterModel(EnsembleIOC(n_estimators=4), kinematics=True).fit(items)


def test_the_guard_weighs_anchors_by_how_they_read(letters, reader):
    model = _model(letters, "a")
    report = guard.vet(model, reader, per_anchor=4)
    assert report is not None and report.anchors > 0
    assert 0.5 < report.read_before <= report.read_after <= 1.0
    for S, anchors in model.anchors_.items():
        usable = usable_anchors(model, S)
        assert anchors.weight is not None and anchors.weight.shape == anchors.member.shape
        assert np.all(anchors.weight >= 0) and anchors.weight[usable].sum() > 0
        assert np.all(anchors.weight[usable] != 0) or report.ruled_out > 0


def test_a_model_of_another_letter_is_caught(letters, reader):
    """Calibration: 'b' letters posing as 'a' read as 'a' rarely; the guard cannot rescue
    them (nearly every anchor ruled out, or the weights left alone)."""
    real = guard.vet(_model(letters, "a"), reader, per_anchor=4)
    fake = _model(letters, "b")
    fake.char_ = "a"
    posing = guard.vet(fake, reader, per_anchor=4)
    assert posing is not None
    assert posing.read_before < 0.3 < real.read_before
    assert posing.ruled_out >= 0.5 * posing.anchors or all(
        a.weight is None for a in fake.anchors_.values()
    )


def test_zero_weight_anchors_are_never_drawn():
    rng = np.random.default_rng(0)
    A = 6
    blank = np.zeros((A, 1))
    anchors = Anchors(np.arange(A), blank, blank[..., None], blank, blank, np.ones(A))
    usable = np.array([0, 2, 3, 5])
    weighted = replace(anchors, weight=np.array([0, 9, 0, 1, 5, 3.0]))
    drawn = _anchor_units(weighted, usable, 4000, rng)
    assert set(drawn.tolist()) == {3, 5}
    assert abs((drawn == 3).mean() - 0.25) < 0.03  # in proportion: 1 : 3
    assert set(_anchor_units(anchors, usable, 4000, rng).tolist()) == set(usable.tolist())
    none_left = replace(anchors, weight=np.zeros(A))
    assert set(_anchor_units(none_left, usable, 4000, rng).tolist()) == set(usable.tolist())


def test_weights_survive_the_snapshot_and_steer_synthesis(letters, reader):
    model = _model(letters, "a")
    guard.vet(model, reader, per_anchor=4)
    items = [p for p in letters if p.char == "a"]
    back = model_store.from_bytes(model_store.to_bytes(model, 1, {}, [p.strokes for p in items]))
    for S, anchors in model.anchors_.items():  # the snapshot keeps the anchors drawn from
        kept = anchors.weight[anchors.drawable(usable_anchors(model, S))]
        assert np.all(kept > 0)
        np.testing.assert_array_equal(back.model.anchors_[S].weight, kept)
    # One anchor left: every letter starts from it (its mm scale is the letter's).
    only = copy.deepcopy(model)
    S = int(only.stroke_counts_[np.argmax(only.stroke_count_probs_)])
    usable = usable_anchors(only, S)
    scales = only.anchors_[S].scale
    keep = int(usable[np.argmax(np.abs(scales[usable] - np.median(scales[usable])))])
    w = np.zeros(len(only.anchors_[S].member))
    w[keep] = 1.0
    only.anchors_[S] = replace(only.anchors_[S], weight=w)
    only.stroke_counts_, only.stroke_count_probs_ = np.array([S]), np.array([1.0])
    assert {d.scale_mm for d in draw(only, 20, 3)} == {float(scales[keep])}


def test_realism_weighs_down_anchors_whose_letters_people_do_not_write(letters):
    """Calibration of the realism factor: people's letters (five UJI writers) against 'drawn'
    letters of eight anchors, which are other writers' real letters, those of anchors 4-7 made
    40% narrower: the narrow anchors' factors are all below the others'."""
    chars = set("abcdeo")
    pool = [p for p in letters if p.char in chars]
    writers = sorted({p.writer for p in pool})
    real = [p for p in pool if p.writer in writers[:5]]
    others = [p for p in pool if p.writer not in writers[:5]]
    units = np.arange(len(others)) % 8
    drawn = []
    for k, (p, a) in enumerate(zip(others, units, strict=True)):
        strokes = p.strokes.copy()
        if a >= 4:
            strokes[:, :100] *= 0.6
        drawn.append(replace(p, strokes=strokes, sample_id=str(k)))
    factors = guard.realism(real, [(1, 8, units, drawn)], random_state=0)[1]
    assert factors.shape == (8,) and np.all(factors > 0)
    assert factors[4:].max() < factors[:4].min()
    assert np.median(factors[:4]) > 2 * np.median(factors[4:])


def test_vet_multiplies_the_read_shares_by_realism_given_peoples_letters(
    letters, reader, monkeypatch
):
    """With people's letters of the character (UJI has 18 'a's: REAL_MIN lowered to 10), the
    weights are the read shares (to READ_POWER) times the anchors' realism factors, which
    differ between anchors; without them, the read shares alone."""
    monkeypatch.setattr(guard, "REAL_MIN", 10)
    plain, real = _model(letters, "a"), _model(letters, "a")
    guard.vet(plain, reader, per_anchor=4, random_state=0)
    guard.vet(real, reader, per_anchor=4, random_state=0, real=letters)
    ratios = []
    for S, anchors in real.anchors_.items():
        w, w0 = anchors.weight, plain.anchors_[S].weight
        assert w is not None and w0 is not None and np.all(w >= 0)
        assert np.array_equal(w == 0, w0 == 0)  # realism rules nothing out by itself
        ratios.append(w[w0 > 0] / w0[w0 > 0])
    ratios = np.concatenate(ratios)
    assert ratios.min() >= 1 / guard.ODDS_CLIP and ratios.max() <= guard.ODDS_CLIP
    assert ratios.max() > 1.5 * ratios.min()  # anchors told apart, not all scaled alike

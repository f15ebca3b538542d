"""Legibility, diversity, memorization and kinematic measures on cases with known answers."""

import numpy as np
import pytest
from quill.evaluation import diversity, kinematics, legibility
from quill.evaluation.features import shape_matrix
from quill.evaluation.generation import copy_prepared, render_all, supports_deform
from quill.preprocessing import Prepared, prepare_all

TEST_WRITERS = {"uji-w02", "uji-w05", "uji-w07", "uji-w09"}


@pytest.fixture(scope="module")
def split(uji_v1):
    """Rendered UJI v1 instances of all 62 symbols: 5 training and 4 held-out writers."""
    items = render_all(prepare_all(uji_v1.samples)[0])
    train = [p for p in items if p.writer not in TEST_WRITERS]
    test = [p for p in items if p.writer in TEST_WRITERS]
    return train, test


def test_recognizer_reads_held_out_writers_well_above_chance(split):
    train, test = split
    rec = legibility.fit_recognizer(train)
    got = legibility.read(rec, test)
    chance = 1 / len({p.char for p in train})
    assert chance < 0.02
    assert got.accuracy() > 0.5  # 62 symbols, of which c/C, o/O/0, s/S ... look alike
    assert got.accuracy(casefold=True) > got.accuracy()
    assert min(got.per_char().values()) >= 0.0 and max(got.per_char().values()) <= 1.0


def test_recognizer_cannot_read_scribbles(split):
    train, test = split
    rec = legibility.fit_recognizer(train)
    rng = np.random.default_rng(0)
    scribbles = [
        Prepared(
            p.char,
            p.writer,
            np.cumsum(rng.normal(0, 0.1, p.strokes.shape), axis=1),
            p.durations,
            p.norm,
        )
        for p in test[:200]
    ]
    assert legibility.read(rec, scribbles).accuracy() < 0.1


def test_memorization_of_a_copying_generator_and_of_new_writers(split):
    train, test = split
    a_train = [p for p in train if p.char == "a"]
    T = shape_matrix(train)
    d_real = diversity.nearest(shape_matrix(test), T)
    copies = copy_prepared(train)
    share_copy, threshold = diversity.memorization_share(
        diversity.nearest(shape_matrix(copies), T), d_real
    )
    assert threshold > 0 and share_copy == 1.0
    d_other = diversity.nearest(shape_matrix(test[::2]), T)  # more unseen writers
    share_new, _ = diversity.memorization_share(d_other, d_real[1::2])
    assert share_new < 0.15
    assert len(a_train) == 10


def test_knn_precision_recall():
    rng = np.random.default_rng(0)
    real = rng.normal(size=(200, 64))
    same = rng.normal(size=(200, 64))
    far = rng.normal(size=(200, 64)) + 5.0
    collapsed = np.repeat(real[:1], 200, axis=0) + 1e-3 * rng.normal(size=(200, 64))
    p, r = diversity.precision_recall(real, same, k=5)
    assert p > 0.7 and r > 0.7
    assert diversity.precision_recall(real, far, k=5) == (0.0, 0.0)
    p, r = diversity.precision_recall(real, collapsed, k=5)
    assert p == 1.0 and r < 0.1  # a mode-collapsed generator is precise but covers nothing


def _ellipse(speed_law: str, n: int = 100):
    phase = np.linspace(0, 2 * np.pi, n)
    if speed_law == "constant":  # re-time by arc length: constant speed
        xy = np.column_stack([3 * np.cos(phase), np.sin(phase)])
        s = np.concatenate([[0], np.cumsum(np.linalg.norm(np.diff(xy, axis=0), axis=1))])
        phase = np.interp(np.linspace(0, s[-1], n), s, phase)
    return np.column_stack([3 * np.cos(phase), np.sin(phase)])


def test_two_thirds_power_law_exponent():
    """Harmonic motion on an ellipse obeys v = g kappa^(-1/3) exactly; constant speed gives 0."""
    assert kinematics.power_law_beta(_ellipse("harmonic"), 1.0) == pytest.approx(1 / 3, abs=0.01)
    assert abs(kinematics.power_law_beta(_ellipse("constant"), 1.0)) < 0.05


def test_kinematics_of_human_strokes(split):
    _, test = split
    table = kinematics.kinematics_table(test, 12, kinematics.default_extractor(), 0)
    assert set(table) == set(kinematics.METRICS) and len(table["beta"]) == 12
    assert np.nanmedian(table["beta"]) == pytest.approx(1 / 3, abs=0.12)
    if np.isfinite(table["snr_db"]).any():
        assert np.nanmedian(table["snr_db"]) > 15
    cmp = kinematics.compare(table, table)
    assert cmp["beta"]["ks"] == 0.0


def test_position_space_model_refuses_deformities(uji_v1):
    from quill.character_model import CharacterModel
    from quill.ensemble import EnsembleIOC

    prepared, _ = prepare_all([s for s in uji_v1.samples if s.char == "a"])
    model = CharacterModel(EnsembleIOC(n_estimators=5)).fit(prepared)
    assert supports_deform(model, "slant") is not None

"""The legibility recognizer: ink features, Reading arithmetic, and accuracy on real letters."""

from __future__ import annotations

import string

import numpy as np
import pytest
from quill.evaluation import ink, legibility
from quill.evaluation.generation import render_all
from quill.preprocessing import Normalization, Prepared, prepare_all, stroke_vector

LETTERS = string.ascii_letters  # ordered: the draw below must not depend on set order


def _letter(char: str, strokes: list[np.ndarray], writer: str = "w") -> Prepared:
    vecs = np.array([stroke_vector(s) for s in strokes])
    return Prepared(char, writer, vecs, np.ones(len(strokes)), Normalization(np.zeros(2), 1.0))


def _line(a, b, n: int = 100) -> np.ndarray:
    return np.linspace(a, b, n)


# ------------------------------------------------------------------------------ arithmetic


def test_reading_accuracy_per_char_and_worst_decile():
    r = legibility.Reading(np.array(list("aaBBc")), np.array(list("aAbBx")))
    assert r.accuracy() == pytest.approx(2 / 5)
    assert r.accuracy(casefold=True) == pytest.approx(4 / 5)
    assert r.per_char() == {"B": 0.5, "a": 0.5, "c": 0.0}
    assert r.per_char(casefold=True) == {"B": 1.0, "a": 1.0, "c": 0.0}
    both = legibility.concat([r, legibility.Reading(np.array(["c"]), np.array(["C"]))])
    assert both.per_char(casefold=True)["c"] == 0.5
    assert np.isnan(legibility.concat([]).accuracy())
    # 11 characters: ceil(1.1) = 2 lowest are averaged
    per = {c: v for c, v in zip("abcdefghijk", [0.0, 0.5] + [1.0] * 9, strict=True)}
    assert legibility.worst_decile(per) == pytest.approx(0.25)
    assert legibility.worst_decile({"a": 0.3}) == pytest.approx(0.3)
    assert np.isnan(legibility.worst_decile({}))


def test_decide_folds_case_before_argmax():
    classes = np.array(["C", "c", "e"])
    proba = np.array([[0.3, 0.25, 0.45], [0.1, 0.1, 0.8], [0.2, 0.5, 0.3]])
    assert list(legibility.decide(proba, classes, fold_case=False)) == ["e", "e", "c"]
    assert list(legibility.decide(proba, classes, fold_case=True)) == ["C", "e", "c"]


def test_cap_per_char_is_seeded_and_capped():
    items = [_letter(c, [_line([0, 0], [1, 1])]) for c in "a" * 10 + "b" * 3]
    for p, i in zip(items, range(len(items)), strict=True):
        object.__setattr__(p, "sample_id", str(i))
    kept = legibility.cap_per_char(items, 4, random_state=3)
    assert [p.char for p in kept].count("a") == 4 and [p.char for p in kept].count("b") == 3
    again = legibility.cap_per_char(items, 4, random_state=3)
    assert [p.sample_id for p in kept] == [p.sample_id for p in again]


# ---------------------------------------------------------------------------- ink features


def test_box_frame_and_direction_maps_of_a_horizontal_stroke():
    # a rightward stroke, 4 wide and 1 tall, far from the origin
    p = _letter("x", [np.column_stack([np.linspace(10, 14, 100), np.linspace(5, 6, 100)])])
    letters = ink.stack([p])
    assert letters.points[..., 0].min() == pytest.approx(-1) == -letters.points[..., 0].max()
    assert letters.points[..., 1].max() == pytest.approx(0.25)  # aspect kept: half of 1 / 2
    assert letters.aspect[0] == pytest.approx(np.log(1 / 4), abs=1e-2)
    maps = ink.ink_maps(letters, grid=32, directions=8, pool=4)
    mass = (maps**2).sum(axis=(2, 3))[0]  # maps are square roots of a distribution
    assert mass.sum() == pytest.approx(1.0)
    # direction 14 degrees: between channel 0 (east) and channel 1 (north-east), mostly east
    assert mass[0] > 0.6 and mass[1] > 0.2 and mass[2:].sum() < 1e-9
    # the reversed stroke goes to west (channel 4) and south-west (channel 5) instead
    q = _letter("x", [p.strokes[0].reshape(2, -1)[:, ::-1].T])
    back = (ink.ink_maps(ink.stack([q]), directions=8, pool=4) ** 2).sum(axis=(2, 3))[0]
    assert back[4] == pytest.approx(mass[0]) and back[5] == pytest.approx(mass[1])
    # orientation maps do not tell the two apart
    o1 = ink.ink_maps(letters, directions=4, oriented=False, pool=4)
    o2 = ink.ink_maps(ink.stack([q]), directions=4, oriented=False, pool=4)
    np.testing.assert_allclose(o1, o2, atol=1e-9)


def test_splat_is_per_letter_and_ink_follows_length():
    a = _letter("a", [_line([-1, -1], [1, 1])])
    b = _letter("b", [_line([-1, 0], [1, 0]), _line([0, -1], [0, 1])])
    letters = ink.stack([a, b, a])
    raw = ink.splat(letters, grid=16, directions=1, margin=1.0)
    # mass is length in the box frame (the letter spans [-1, 1] on its longer axis)
    assert raw[0].sum() == pytest.approx(2 * np.sqrt(2), rel=1e-6)
    assert raw[1].sum() == pytest.approx(4, rel=1e-6)
    np.testing.assert_allclose(raw[0], raw[2])
    one = ink.ink_maps(ink.stack([b]), grid=16, directions=8, pool=4)
    np.testing.assert_allclose(ink.ink_maps(letters, grid=16, pool=4)[1], one[0], atol=1e-12)


def test_arc_path_and_stroke_summary():
    # an L: down then right, equal lengths; then a dot-like short second stroke
    down, right = _line([0, 1], [0, -1], 50), _line([0, -1], [2, -1], 50)
    p = _letter("L", [np.concatenate([down, right])])
    path = ink.arc_path(ink.stack([p]), 5)[0]
    np.testing.assert_allclose(path[:5], [-1, -1, -1, 0, 1], atol=0.03)
    np.testing.assert_allclose(path[5:], [1, 0, -1, -1, -1], atol=0.03)
    i = _letter("i", [_line([0, -1], [0, 0.5]), _line([0, 0.9], [0, 1.0])])
    s = ink.stroke_summary(ink.stack([i, p]), 3)
    assert s[0, 0] == pytest.approx(np.log(2)) and s[1, 0] == 0
    assert s[0, 5] == pytest.approx(1.5 / 1.6) and s[0, 10] == pytest.approx(0.1 / 1.6)
    assert np.all(s[0, 11:] == 0) and np.all(s[1, 6:] == 0)


def test_featurize_is_vectorized_consistently():
    rng = np.random.default_rng(0)
    items = [
        _letter("a", [np.cumsum(rng.normal(size=(100, 2)), axis=0) for _ in range(k)])
        for k in (1, 2, 3, 1)
    ]
    whole = legibility.featurize(items)
    parts = np.concatenate([legibility.featurize([p]) for p in items])
    np.testing.assert_allclose(whole, parts, atol=1e-10)
    assert np.isfinite(whole).all()
    assert legibility.featurize([]).shape == (0, whole.shape[1])


# ------------------------------------------------------------------------------ real data

PER_LETTER = 300  # UNIPEN training letters per character (measured: ~0.88 of UJI v1 read)


@pytest.fixture(scope="module")
def uji_letters(uji_v1):
    items, _ = prepare_all(s for s in uji_v1.samples if s.char in set(LETTERS))
    return render_all(items)


@pytest.fixture(scope="module")
def unipen_letters(unipen_dir):
    from quill.datasets import load_paths

    samples = [s for s in load_paths([unipen_dir]).samples if s.char in set(LETTERS)]
    rng = np.random.default_rng(0)
    chars = np.array([s.char for s in samples])
    keep = np.concatenate(
        [rng.permutation(np.flatnonzero(chars == c))[:PER_LETTER] for c in LETTERS]
    )
    items, _ = prepare_all(samples[i] for i in np.sort(keep))
    return render_all(items)


@pytest.fixture(scope="module")
def unipen_recognizer(unipen_letters):
    return legibility.Recognizer(max_per_char=PER_LETTER, random_state=0).fit(unipen_letters)


def test_unipen_trained_recognizer_reads_uji_letters(unipen_recognizer, uji_letters):
    r = legibility.read(unipen_recognizer, uji_letters)
    assert len(r.chars) > 900
    assert r.accuracy(casefold=True) >= 0.85, r.accuracy(casefold=True)
    assert legibility.worst_decile(r.per_char(casefold=True)) >= 0.4


def test_scrambled_letters_are_read_near_chance(unipen_recognizer, uji_letters):
    rng = np.random.default_rng(1)
    walks = [_letter(p.char, [np.cumsum(rng.normal(size=(100, 2)), axis=0)]) for p in uji_letters]
    r = legibility.read(unipen_recognizer, render_all(walks))
    assert r.accuracy(casefold=True) < 0.1  # chance is 1/26 case-folded
    # shuffling the point order within each stroke keeps only the point cloud (its outline
    # still shows in the raster, measured ~0.25): far below the letters' own reading
    shuffled = [
        Prepared(p.char, p.writer, _shuffle(p.strokes, rng), p.durations, p.norm)
        for p in uji_letters
    ]
    assert legibility.read(unipen_recognizer, shuffled).accuracy(casefold=True) < 0.4


def _shuffle(strokes: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    order = rng.permutation(strokes.shape[1] // 2)
    return np.concatenate([strokes[:, order], strokes[:, strokes.shape[1] // 2 + order]], axis=1)


def test_fit_is_deterministic(unipen_letters, uji_letters):
    few = legibility.cap_per_char(unipen_letters, 20, random_state=0)
    a = legibility.read(legibility.fit_recognizer(few, random_state=4), uji_letters)
    b = legibility.read(legibility.fit_recognizer(few, random_state=4), uji_letters)
    np.testing.assert_array_equal(a.read, b.read)


def test_halves_worst_decile_ratio_is_the_noise_floor_of_the_measure():
    """Two halves of the same letters: 1 without reading errors; below 1 by sampling noise
    alone, more so with fewer letters per character (why legibility reads n_legible)."""
    from quill.evaluation.pooling import halves_worst_decile_ratio

    rng = np.random.default_rng(0)

    def reading(per_char: int, share: float) -> legibility.Reading:
        chars = np.repeat(np.array(list("abcdefghijklmnopqrst")), per_char)
        return legibility.Reading(chars, np.where(rng.random(len(chars)) < share, chars, "?"))

    assert halves_worst_decile_ratio(reading(50, 1.0)) == 1.0
    many, few = (
        halves_worst_decile_ratio(reading(2000, 0.8)),
        halves_worst_decile_ratio(reading(30, 0.8)),
    )
    assert 0.95 < many < 1.0 and few < 0.85, (many, few)

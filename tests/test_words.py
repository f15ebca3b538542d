"""Words: the UNIPEN words loader, the learned layout, and word synthesis on trained models."""

from __future__ import annotations

import numpy as np
import pytest
from quill import model_store
from quill.deformities import Deformity, LetterDeformity
from quill.word_layout import (
    ASCENDERS,
    DESCENDERS,
    LayoutError,
    fit_layout,
    load_layout,
    save_layout,
)
from quill.word_synthesis import WordError, synthesize_word


def _xy(s):
    return np.concatenate([st.x for st in s.strokes]), np.concatenate([st.y for st in s.strokes])


def test_loader_reads_real_word_files(real_words, words_dir):
    words = real_words.samples
    assert len(words) > 3000  # kar: 3,618 segments
    assert {w.writer.split("/")[0] for w in words} == {"kar"}
    assert len({w.writer for w in words}) > 20
    assert all(w.char.isalpha() and w.strokes and w.timed for w in words)
    assert set(real_words.skip_counts()) <= {"unusable_word", "no_resolution"}
    # ids name the `.SEGMENT WORD` line that holds the word
    for w in words[:: len(words) // 20]:
        path, line = w.sample_id.rsplit(":", 1)
        text = (words_dir / path).read_text("latin-1").splitlines()[int(line) - 1]
        assert text.startswith(".SEGMENT WORD") and f'"{w.char}"' in text
    # times start at 0 and grow; sizes are millimetres of handwriting
    heights = [np.ptp(_xy(w)[1]) for w in words]
    assert 3.0 < np.median(heights) < 40.0
    assert all(w.strokes[0].t[0] == 0.0 and np.all(np.diff(w.strokes[-1].t) >= 0) for w in words)
    # y is up (quill.datasets.unipen_words): the ascenders of lowercase words stick up
    share = []
    for w in words:
        if w.char.islower() and set(w.char) & ASCENDERS and not set(w.char) & DESCENDERS:
            y = _xy(w)[1]
            share.append(np.median(y) < (y.min() + y.max()) / 2)
    assert len(share) > 500 and np.mean(share) > 0.85


def test_layout_learned_from_real_words(word_layout, tmp_path):
    L = word_layout
    assert L.n_words > 900  # of the 1,000 read: some have no baseline or x-height letter
    for c in "aceomnsu":
        assert L.box(c).top == pytest.approx(1.0, abs=0.1) and abs(L.box(c).bottom) < 0.1
    for c in "bdhkl":
        assert L.box(c).top > 1.25, c
    for c in "gpy":
        assert L.box(c).bottom < -0.3, c
    assert 0.05 < L.gap < 1.0 and L.pen_up_s > 0.05
    assert L.box("Q").top == L.classes["ascender"].top  # capitals: the ascenders' box
    assert min(L.join.values()) >= 0.0 and max(L.join.values()) <= 1.0
    assert L.strokes["i"] > L.strokes["o"]  # the dot
    path = save_layout(L, tmp_path)
    assert load_layout(tmp_path) == L
    path.write_text(path.read_text().replace('"gap"', '"gap_"'))
    with pytest.raises(LayoutError, match="not a word layout"):
        load_layout(tmp_path)
    with pytest.raises(LayoutError, match="quill layout"):
        load_layout(tmp_path / "nowhere")
    with pytest.raises(LayoutError):
        fit_layout([])


@pytest.fixture(scope="module")
def models(trained_models):
    loaded, _ = model_store.load_dir(trained_models)
    return {c: lm.model for c, lm in loaded.items()}


def _boxes(res):
    return np.array(
        [
            [
                *_xy(t)[0][[0]],
                *np.r_[_xy(t)[0].min(), _xy(t)[0].max()],
                _xy(t)[1].min(),
                _xy(t)[1].max(),
            ]
            for t in res.letters()
        ]
    )[:, 1:]


def test_letters_sit_on_a_common_baseline_with_learned_spacing(models, word_layout):
    L = word_layout
    devs = []
    for seed in range(12):
        res = synthesize_word(models, L, "abba", seed, x_height_mm=10.0)
        boxes = _boxes(res)  # x0, x1, y0, y1 per letter, mm
        xh = res.x_height_mm
        bottoms = np.array([L.box(c).bottom for c in "abba"]) * xh + res.baseline_mm
        devs.append(boxes[:, 2] - bottoms)
        gaps = boxes[1:, 0] - boxes[:-1, 1]
        assert gaps == pytest.approx(L.gap * xh, abs=1e-6)  # positive, never overlapping
        heights = boxes[:, 3] - boxes[:, 2]
        assert heights[[1, 2]].min() > heights[[0, 3]].max()  # b is taller than a
        assert len(res.word.strokes) == sum(len(t.strokes) for t in res.letters())
        assert res.word.strokes[0].t[0] == 0.0
        assert np.all(np.diff([s.t[0] for s in res.word.strokes]) > 0)  # one pen, in order
    devs = np.abs(np.concatenate(devs)) / 10.0
    assert devs.max() < 0.35 and devs.mean() < 0.1  # in x-heights


def test_joined_word_uses_lognormal_connecting_strokes(models, word_layout):
    L = word_layout.model_copy(update={"join": {"a": 0.9, "b": 0.1}})
    res = synthesize_word(models, L, "abab", 4, x_height_mm=10.0, join=True)
    assert res.joined == [True, False, True]
    letters = res.letters()
    # a's last stroke, the connector and b's first stroke are one pen-down stroke
    assert len(res.word.strokes) == sum(len(t.strokes) for t in letters) - 2
    first = res.word.strokes[len(letters[0].strokes) - 1]
    a_end = (letters[0].strokes[-1].x[-1], letters[0].strokes[-1].y[-1])
    b_start = (letters[1].strokes[0].x[0], letters[1].strokes[0].y[0])
    assert a_end in zip(first.x, first.y, strict=True)
    assert b_start in zip(first.x, first.y, strict=True)
    i0 = list(zip(first.x, first.y, strict=True)).index(a_end)
    conn = np.column_stack([first.x, first.y])[i0 : i0 + 30]
    chord = np.subtract(b_start, a_end)
    rel = conn - a_end
    side = chord[0] * rel[:, 1] - chord[1] * rel[:, 0]  # an arc: inner points on one side
    tol = 1e-4 * float(chord @ chord)
    assert np.all(side[1:-1] > -tol) or np.all(side[1:-1] < tol)
    assert np.abs(side).max() > 0.05 * float(chord @ chord)  # bent, not a straight segment
    speed = np.hypot(*np.diff(conn, axis=0).T)
    assert 2 < np.argmax(speed) < 15  # rises fast, falls slowly (lognormal)
    assert speed[0] < 0.2 * speed.max() and speed[-1] < 0.2 * speed.max()


def test_a_letter_deformity_changes_only_that_letter(models, word_layout):
    plain = synthesize_word(models, word_layout, "abab", 9, x_height_mm=10.0)
    slant = LetterDeformity(Deformity("slant", 0.8), index=2)
    bent = synthesize_word(models, word_layout, "abab", 9, [slant], x_height_mm=10.0)

    def shape(t):
        x, y = _xy(t)
        return np.column_stack([x - x.min(), y - y.min()])

    for i, (p, b) in enumerate(zip(plain.letters(), bent.letters(), strict=True)):
        if i == 2:
            assert np.abs(shape(p) - shape(b)).max() > 1.0  # mm
        else:
            np.testing.assert_allclose(shape(p), shape(b), atol=1e-9)
    with pytest.raises(WordError, match="outside the word's 4 letters"):
        synthesize_word(models, word_layout, "abab", 9, [LetterDeformity(Deformity("slant", 1), 4)])
    with pytest.raises(WordError, match="no model of 'c'") as err:
        synthesize_word(models, word_layout, "cab", 1)
    assert err.value.code == "unknown_char"


def test_the_letter_bank_draws_what_synthesis_draws(models):
    from quill import letter_bank
    from quill.synthesis import draw, draw_anchor_centres

    m = models["a"]
    S = int(m.stroke_counts_[0])
    rng = np.random.default_rng(3)
    # noise 0: every bank letter is the centre of the anchor it drew, durations near its mean
    centres = draw_anchor_centres(m, S)
    for _ in range(20):
        pts, covs, T = letter_bank.draw_letters([m], rng, [True], 0.0)[0]
        v = np.concatenate([p.T.reshape(-1) for p in pts])
        assert np.abs(centres - v).max(1).min() < 1e-5
        assert covs.shape == (S, 100, 2, 2) and np.all(covs[:, :, 0, 0] > 0)
    # default noise: the same distribution as quill.synthesis.draw without a style map
    bank = np.array([letter_bank.draw_letters([m], rng, [True], 0.4)[0][0] for _ in range(600)])
    ours = np.array([np.stack(d.strokes) for d in draw(m, 600, 5, style_noise=0.0)])
    sd = ours.std(0).mean()
    assert np.abs(bank.mean(0) - ours.mean(0)).mean() < 0.15 * sd
    assert bank.std(0).mean() == pytest.approx(sd, rel=0.1)
    # a letter left out (deformed, drawn alone by the caller) leaves the others' draws alone
    both = letter_bank.draw_letters([m, m], np.random.default_rng(8), [True, True], 0.4)
    one = letter_bank.draw_letters([m, m], np.random.default_rng(8), [False, True], 0.4)
    assert one[0] is None
    np.testing.assert_allclose(both[1][0], one[1][0])


def test_a_capital_stands_on_the_baseline_above_the_x_height(models, word_layout):
    L = word_layout
    cap = L.box("C")
    assert cap.bottom == 0.0 and cap.top == L.classes["ascender"].top > 1.2
    assert L.box("7") == cap  # digits are laid out like capitals
    # 'a' drawn as a capital and as itself: the same model, two boxes (the layout's only)
    as_cap = {"A": models["a"], "a": models["a"], "b": models["b"]}
    heights, bottoms, tops = [], [], []
    for seed in range(12):
        res = synthesize_word(as_cap, L, "Aab", seed, x_height_mm=10.0)
        boxes = _boxes(res)
        heights.append((boxes[:, 3] - boxes[:, 2]) / 10.0)  # in x-heights
        bottoms.append((boxes[:, 2] - res.baseline_mm) / 10.0)
        tops.append((boxes[:, 3] - res.baseline_mm) / 10.0)
        assert boxes[1, 0] > boxes[0, 1]  # the capital is followed, not overlapped
    heights, bottoms, tops = np.array(heights), np.array(bottoms), np.array(tops)
    assert np.median(heights[:, 0]) == pytest.approx(cap.top, rel=0.1)  # capital height
    assert np.median(heights[:, 1]) == pytest.approx(1.0, rel=0.1)  # the x-height
    assert np.abs(np.median(bottoms[:, :2], axis=0)).max() < 0.1  # both on the baseline
    assert np.abs(bottoms[:, 0]).max() < 4 * L.baseline_sd
    assert np.mean(tops[:, 0] > tops[:, 1] + 0.2) > 0.9  # the capital reaches above the x-line

"""The evaluation's protocol: which writers train the recognizer, which the judges group."""

import numpy as np
import pytest
from quill.evaluation.folds import nearest_writers, recognizer_training, reserve_writers
from quill.preprocessing import Normalization, Prepared
from quill.samples import Sample, Stroke


def _sample(char: str, writer: str, source: str = "unipen") -> Sample:
    t = np.linspace(0, 0.3, 20)
    return Sample(char, writer, source, (Stroke(np.cos(6 * t), np.sin(6 * t) + t, t),))


def test_many_writers_reserve_a_third_for_the_recognizer_only():
    samples = [_sample("a", f"w{i:02d}") for i in range(30)]
    reserved = reserve_writers(samples, seed=0)
    assert len(reserved) == 10 and reserved <= {s.writer for s in samples}
    assert reserve_writers(samples, seed=0) == reserved  # seeded
    assert reserve_writers(samples[:9], seed=0) == set()  # UJI v1: 9 writers, none


def test_recognizer_needs_writers_nobody_else_sees():
    with pytest.raises(ValueError, match="recognizer-data"):
        recognizer_training([], [])
    items, note = recognizer_training(
        [_sample("a", "u1"), _sample("b", "u2"), _sample("7", "u3")], [], per_char=600, seed=0
    )
    assert sorted(p.char for p in items) == ["a", "b"]  # letters only
    assert "unipen (3 writers)" in note


def _letter(char: str, writer: str, dx: float) -> Prepared:
    x = np.linspace(0, 1, 100) + dx
    return Prepared(
        char, writer, np.concatenate([x, x**2])[None], np.ones(1), Normalization(np.zeros(2), 1.0)
    )


def test_synthesized_letters_are_grouped_by_the_writer_they_resemble():
    pool = [_letter("a", "w1", 0.0), _letter("a", "w2", 1.0), _letter("b", "w3", 0.0)]
    synth = [_letter("a", "s", 0.9), _letter("a", "s", 0.1), _letter("b", "s", 5.0)]
    assert nearest_writers(synth, pool) == ["w2", "w1", "w3"]

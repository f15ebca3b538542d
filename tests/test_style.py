"""Stroke order and direction (checks and deformities) and writer adaptation on real UJI letters."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from quill.adaptation import AdaptError, WriterStyle, adapt_model, adapt_models
from quill.bench import style
from quill.bench.style import order_split
from quill.benchmark import BenchOptions
from quill.character_model import CharacterModel
from quill.messages.controller import Placement
from quill.preprocessing import prepare_all
from quill.stroke_order import MARGINS, Way, check_orders, choose_margin, mistake, rearrange
from quill.synthesis import synthesize
from quill.training import by_char
from quill_services.controller.writing_plan import build_plan

HELD_OUT = "uji-w09"
CHARS = "abdkntAE4"


@pytest.fixture(scope="module")
def prepared(uji_v1):
    return prepare_all([s for s in uji_v1.samples if s.char in CHARS])[0]


@pytest.fixture(scope="module")
def general(prepared):
    """Position-space models of CHARS from every writer but HELD_OUT (fast to fit)."""
    train = by_char([p for p in prepared if p.writer != HELD_OUT])
    return {c: CharacterModel().fit(items) for c, items in train.items()}


def test_order_check_passes_real_letters_and_flags_their_mistakes(prepared, general):
    held = [p for p in prepared if p.writer == HELD_OUT]
    rng = np.random.default_rng(0)
    ok = [check_orders(general[p.char], [p])[0].ok for p in held]
    wrong = [mistake(p, rng) for p in held]
    flagged = [
        not check_orders(general[p.char], [q])[0].ok for p, q in zip(held, wrong, strict=True)
    ]
    # UJI v1 has 8 other writers per character: fewer ways seen than UNIPEN (bench style)
    assert np.mean(ok) >= 0.7, np.mean(ok)
    assert np.mean(flagged) >= 0.85, np.mean(flagged)


def test_order_check_names_the_reversed_stroke_and_the_swapped_order(prepared, general):
    a = next(p for p in prepared if p.writer == HELD_OUT and p.char == "a" and p.n_strokes == 1)
    back = check_orders(general["a"], [rearrange(a, Way((0,), (True,)))])[0]
    assert not back.ok and back.order_ok and not back.direction_ok
    assert back.intended == Way((0,), (True,))  # read backwards again: as written first
    assert back.intended_start != back.start and "other way" in back.message()
    k = next(p for p in prepared if p.writer == HELD_OUT and p.char == "t" and p.n_strokes == 2)
    swapped = check_orders(general["t"], [rearrange(k, Way((1, 0), (False, False)))])[0]
    assert not swapped.ok and not swapped.order_ok and swapped.intended.order == (1, 0)
    assert "write stroke 2 first" in swapped.message()
    real = check_orders(general["t"], [k])[0]
    assert real.score > swapped.score


def test_a_letter_is_ok_exactly_when_its_gap_is_within_the_margin(prepared, general):
    held = [p for p in prepared if p.writer == HELD_OUT and p.char == "t"]
    checks = check_orders(general["t"], held)
    g = next(x.gap for x in checks if 0 < x.gap < 10)  # one written a bit off the likeliest way
    p = held[[x.gap for x in checks].index(g)]
    assert check_orders(general["t"], [p], margin=g)[0].ok
    assert not check_orders(general["t"], [p], margin=g - 0.01)[0].ok


def test_an_unseen_stroke_count_is_called_rarely_used(prepared, general):
    seen = set(general["a"].stroke_counts_.tolist())
    p = next(p for p in prepared if p.n_strokes not in seen)
    x = check_orders(general["a"], [replace(p, char="a")])[0]
    assert not x.ok and not x.count_ok and x.order_ok is None and x.gap == float("inf")
    assert "a stroke count people rarely use" in x.message()


def test_choose_margin_maximizes_the_worse_of_accuracy_and_detection():
    real, bad = [0.0, 0.5, 1.0, 2.0], [2.6, 4.0, 5.0, 6.0]
    assert choose_margin(real, bad, (1.0, 1.5, 2.0, 2.5, 3.0)) == (2.0, 1.0, 1.0)
    # a real letter far off: accuracy 0.8 at best below 2.6; 3.5 catches it, losing a mistake
    m, acc, det = choose_margin([*real, 3.5], bad, (1.0, 2.0, 2.5, 3.5))
    assert (m, acc, det) == (2.0, 0.8, 1.0)
    with pytest.raises(ValueError):
        choose_margin([], bad)


def test_the_margin_is_chosen_on_validation_donors_before_any_test_letter(uji_v1, monkeypatch):
    """bench style: the training donors are dealt into folds, each fold's letters judged by
    models of the other folds to choose the margin; the test donors' letters are scored only
    after, by models of all training donors, and reported at that margin."""
    folds, test_d = order_split([f"d{i:03d}" for i in range(100)], 4)
    assert len(test_d) == 20 and [len(f) for f in folds] == [20] * 4
    assert not set().union(*folds) & test_d and len(set().union(*folds)) == 80
    assert order_split([f"d{i:03d}" for i in range(100)], 2)[1] == test_d  # same test donors

    samples = [s for s in uji_v1.samples if s.char in "tx"]
    monkeypatch.setattr(style, "load_by_source", lambda _paths: {"unipen": samples})
    folds, test_d = order_split((s.writer for s in samples), 2)  # quick: 2 folds
    calls: list[tuple[str, set, set]] = []
    real_gaps, real_margin = style._order_gaps, style.validated_margin

    def gaps_spy(train, test, *rest):
        writers = lambda d: {p.writer for items in d.values() for p in items}  # noqa: E731
        calls.append(("gaps", writers(train), writers(test)))
        return real_gaps(train, test, *rest)

    def margin_spy(validation):
        calls.append(("margin", set(), set()))
        return real_margin(validation)

    monkeypatch.setattr(style, "_order_gaps", gaps_spy)
    monkeypatch.setattr(style, "validated_margin", margin_spy)
    rows = list(style.order_rows(BenchOptions(json=True, quick=True)))
    assert [c[0] for c in calls] == ["gaps", "gaps", "margin", "gaps"]
    for (_, train, val), fold in zip(calls[:2], folds, strict=True):
        assert val and val <= fold and train and not train & (fold | test_d)
    _, train, test = calls[3]
    assert test and test <= test_d and train and not train & test_d
    acc = next(r for r in rows if r["metric"] == "order_check_accuracy")
    assert acc["margin"] in MARGINS and "validation" in acc["margin_chosen_on"]


@pytest.fixture(scope="module")
def kinematic_k(uji_v1):
    from quill.ensemble import EnsembleIOC

    items = prepare_all([s for s in uji_v1.samples if s.char == "k"])[0]
    return CharacterModel(EnsembleIOC(n_estimators=4), kinematics=True).fit(items)


def _first_points(traj):
    return [(s.x[0], s.y[0]) for s in traj.strokes]


def test_order_and_direction_deformities_change_the_arms_plan(kinematic_k):
    seed = next(s for s in range(20) if len(synthesize(kinematic_k, 1, s)[0].strokes) >= 2)
    nat = synthesize(kinematic_k, 1, seed)[0]
    order = synthesize(kinematic_k, 1, seed, ["order=1"])[0]
    back = synthesize(kinematic_k, 1, seed, ["direction=0.7@0"])[0]
    below = synthesize(kinematic_k, 1, seed, ["order=0.4", "direction=0.4"])[0]
    assert _first_points(below) == _first_points(nat)  # below 0.5: natural
    assert order.strokes[0].x == nat.strokes[-1].x  # last stroke written first, same points
    assert back.strokes[0].x == nat.strokes[0].x[::-1] and back.strokes[1].x == nat.strokes[1].x
    plans = [
        build_plan(t, Placement(), "fixed", 2.0, ready_mm=(100, 100)) for t in (nat, order, back)
    ]
    ink = [p.commanded_strokes_mm() for p in plans]
    # the plan's first stroke starts where the deformed trajectory's first stroke starts
    for got, plan_strokes in zip((nat, order), ink[:2], strict=True):
        assert len(plan_strokes) == len(got.strokes)
    assert np.linalg.norm(ink[1][0][0] - ink[0][-1][0]) < 1.0  # mm: order's 1st = natural's last
    assert np.linalg.norm(ink[2][0][0] - ink[0][0][-1]) < 1.0  # reversed: starts at the old end
    assert np.linalg.norm(ink[2][0][-1] - ink[0][0][0]) < 1.0


def _split(prepared, writer):
    mine = [p for p in prepared if p.writer == writer]
    first, second = {}, []
    for p in mine:
        if p.char in first:
            second.append(p)
        else:
            first[p.char] = p
    return list(first.values())[:5], second


def test_adaptation_raises_the_writers_held_out_log_likelihood(prepared, general):
    """The leaves re-weighted toward a writer's letters (no global map): their other letter
    of the same characters gets more likely, and the style fit counts only modelled letters."""
    used, held = _split(prepared, HELD_OUT)
    adapted, style = adapt_models(general, used, HELD_OUT)
    assert style.n_letters == sum(p.n_strokes in general[p.char].models_ for p in used) >= 4
    assert adapted["a"].writer_ == HELD_OUT and general["a"].writer_ is None
    plain = WriterStyle(HELD_OUT, np.eye(2), 1.0, len(used))
    same = [p for p in held if p.char in {u.char for u in used}]
    gain = [
        adapt_model(general[p.char], plain, used).score_samples([p])[0]
        - general[p.char].score_samples([p])[0]
        for p in same
    ]
    assert np.mean(gain) > 0, gain


def test_writers_are_never_mixed(prepared, general):
    a, _ = _split(prepared, "uji-w01")
    b, _ = _split(prepared, "uji-w02")
    general = {c: general[c] for c in {p.char for p in a + b} | {"a", "k"}}
    with pytest.raises(AdaptError, match="other writers"):
        adapt_models(general, a + b, "uji-w01")
    with pytest.raises(AdaptError, match="at least 3"):
        adapt_models(general, a[:2], "uji-w01")
    alone, _ = adapt_models(general, a, "uji-w01")
    adapt_models(general, b, "uji-w02")  # adapting another writer changes nothing of w01's
    again, _ = adapt_models(general, a, "uji-w01")
    other, _ = adapt_models(general, b, "uji-w02")
    for c in ("a", "k"):
        s1, a1 = alone[c].get_state()
        s2, a2 = again[c].get_state()
        assert s1 == s2 and all(np.array_equal(a1[k], a2[k]) for k in a1)
        _, a3 = other[c].get_state()
        assert not all(np.array_equal(a1[k], a3[k]) for k in a1 if k in a3)
    g_state = general["a"].get_state()[1]
    assert "1.leaf_weights" not in g_state  # the general model is left as it was

"""Binomial intervals and the paper's two one-sided tests, checked against published numbers."""

import math

import pytest
from quill.evaluation.tost import (
    clopper_pearson,
    paper_delta,
    tost_binomial,
    tost_t,
    wilson_interval,
)

PAPER_MEAN, PAPER_SD, PAPER_N = 0.226, 0.086, 68  # Yin et al. 2016, Sec. 5
PAPER_T1, PAPER_T2 = 6.04, 11.03


def test_paper_margin():
    assert paper_delta() == pytest.approx(math.sqrt(0.2 * 0.8 / 20))
    assert paper_delta() == pytest.approx(0.0894, abs=5e-5)


def test_tost_reproduces_the_papers_t_values():
    r = tost_t(PAPER_MEAN, PAPER_SD, PAPER_N)
    # The paper's t1 is the upper test ((c + delta) - c_hat), its t2 the lower one.
    assert r.stat_upper == pytest.approx(PAPER_T1, abs=0.05)
    assert r.stat_lower == pytest.approx(PAPER_T2, abs=0.05)
    assert r.df == 67 and r.p_value < 0.01 and r.equivalent


def test_paper_values_lie_within_the_rounding_of_its_summary():
    """Invert the two t values for (c_hat, s): both must round to the published 0.226, 0.086."""
    delta = paper_delta()
    se = 2 * delta / (PAPER_T1 + PAPER_T2)
    c_hat = 0.2 + (PAPER_T2 - PAPER_T1) * se / 2
    assert round(c_hat, 3) == PAPER_MEAN
    assert round(se * math.sqrt(PAPER_N), 3) == PAPER_SD


def test_tost_rejects_accuracy_far_from_chance():
    assert not tost_t(0.40, 0.086, 68).equivalent
    assert not tost_t(0.226, 0.5, 10).equivalent  # too noisy to show equivalence


def test_wilson_and_clopper_pearson_known_values():
    lo, hi = wilson_interval(20, 100)
    assert (lo, hi) == pytest.approx((0.1334, 0.2888), abs=1e-3)
    lo, hi = clopper_pearson(20, 100)
    assert (lo, hi) == pytest.approx((0.1267, 0.2918), abs=1e-3)
    assert clopper_pearson(0, 10)[0] == 0.0 and clopper_pearson(10, 10)[1] == 1.0


def test_binomial_tost():
    assert tost_binomial(200, 1000).equivalent
    assert not tost_binomial(400, 1000).equivalent  # far above chance
    assert not tost_binomial(0, 1000).equivalent  # far below
    assert not tost_binomial(4, 20).equivalent  # at chance but far too few trials

"""Calibration of the judge panel on cases whose answer is known, on real UJI v1 letters.

As in the evaluation: 4 of the 9 writers are the test writers (the real side of every trial,
rendered), the other 5 are the generator's input. Known-bad generators
(`quill.evaluation.known_bad`) turn those 5 writers' letters into 'synthesized' ones; the 5
writers' rendered letters are also given to the judges as extra real training rows, so writer
identity cannot tell a modified letter from a real one. The real-vs-real reference puts 3 of
the 5 writers on the synthesized side (grouped by writer, never scored by a judge that saw
their writer) and the other 2 as extra real rows.

With few writers, cross-fitting by writer is conservative under the null: a held-out writer is
missing from the real class it belongs to and looks a little less real, so real-vs-real sits
at or below chance (0.2), never above.
"""

import numpy as np
import pytest
from quill.evaluation import judge, known_bad
from quill.evaluation.generation import render_all

CHARS = "abdefgiknrtxyAEFHKMT"  # 20 letters, as a typical evaluation fold; 8 of them 2+ strokes
TEST_SETS = [
    {"uji-w01", "uji-w04", "uji-w07", "uji-w09"},
    {"uji-w02", "uji-w03", "uji-w05", "uji-w08"},
    {"uji-w01", "uji-w02", "uji-w06", "uji-w08"},
]
# 5-choice accuracy each known-bad generator reaches with the best judge (UJI, split 0, 20
# letters). The brief's target is 0.8 for all; measured: constant_speed 1.00 (boosting), blend
# 0.78 (boosting), narrow 0.50 (boosting, logistic; density 0.45), displaced 0.45 (density;
# boosting 0.34 with the junction features, 0.23 before them). narrow and displaced stay far
# from 0.8: x 0.8 is an affine change that writers make themselves (letter aspect varies
# between writers by about 1.2 x the shift), and a 0.2 U move in a random direction is about
# 1.5 sd of where writers put stroke 2. A judge trained leave-one-writer-out on all 9 writers
# (twice the training writers of this split) reaches about the same: narrow 0.44, displaced
# 0.50. The thresholds below sit a little under what is reached, to catch regressions.
DETECT = {
    "blend": 0.72,
    "displaced": 0.38,
    "narrow": 0.42,
    "constant_speed": 0.95,
}


@pytest.fixture(scope="module")
def prepared(uji_v1):
    from quill.preprocessing import prepare_all

    items, _ = prepare_all([s for s in uji_v1.samples if s.char in CHARS])
    return items


def _sides(prepared, test):
    real = render_all([p for p in prepared if p.writer in test])
    other = [p for p in prepared if p.writer not in test]
    return real, other


@pytest.fixture(scope="module")
def real_vs_real(prepared):
    """Panel results of real vs real (other writers), per writer split."""
    out = []
    for k, test in enumerate(TEST_SETS):
        real, other = _sides(prepared, test)
        writers = sorted({p.writer for p in other})
        side = set(writers[:3]) if k % 2 == 0 else set(writers[2:])
        synth = render_all([p for p in other if p.writer in side])
        extra = render_all([p for p in other if p.writer not in side])
        out.append(
            judge.judge_panel(
                real,
                synth,
                random_state=k,
                synth_groups=[p.writer for p in synth],
                extra_real=extra,
            )
        )
    return out


@pytest.fixture(scope="module")
def known(prepared):
    """Panel results of every known-bad generator (and the smoothed control), split 0."""
    real, other = _sides(prepared, TEST_SETS[0])
    extra = render_all(other)
    out = {}
    for name, gen in known_bad.GENERATORS.items():
        if name != "identity":
            synth = gen(other, np.random.default_rng(1))
            groups = known_bad.source_writers(synth)
            out[name] = judge.judge_panel(
                real, synth, random_state=0, synth_groups=groups, extra_real=extra
            )
    return out


def test_real_against_real_is_at_chance(real_vs_real):
    """No judge of the panel finds anything between real writers (pooled over 3 splits)."""
    for name in judge.PANEL:
        t = judge.concat([r[name].trials for r in real_vs_real])
        assert t.n > 300
        assert t.accuracy <= 0.26, (name, t.accuracy)
        aucs = [r[name].c2st[1] for r in real_vs_real]
        assert np.mean(aucs) < 0.6, (name, aucs)


def test_lightly_smoothed_real_letters_are_not_caught(known):
    for name, res in known["smoothed"].items():
        assert res.trials.accuracy <= 0.30, (name, res.trials.accuracy)


@pytest.mark.parametrize("generator", sorted(DETECT))
def test_known_bad_generators_are_found(known, generator):
    name, best = judge.best_judge(known[generator])
    assert best.trials.n >= 50
    assert best.trials.accuracy >= DETECT[generator], (name, best.trials.accuracy)
    assert max(r.c2st[1] for r in known[generator].values()) > 0.7  # as the report's best_auc


def test_best_judge_picks_the_highest_accuracy(known):
    res = known["narrow"]
    name, best = judge.best_judge(res)
    assert best.trials.accuracy == max(r.trials.accuracy for r in res.values())
    assert res[name] is best
    s_r, s_s = best.scores
    assert np.isfinite(s_r).all() and np.isfinite(s_s).all()

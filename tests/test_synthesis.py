"""Kinematic model, feature-space synthesis and named deformities on real UJI letters."""

import dataclasses

import numpy as np
import pytest
from quill.character_model import CharacterModel
from quill.deformities import DISCRETE_AT, DISCRETE_KINDS, KINDS, Deformity, normalize, parse
from quill.deformity_measures import SWEEP_SIGN, measure, monotonicity, rotation_deg
from quill.ensemble import EnsembleIOC
from quill.lognormal import PHASE_GRID, positions
from quill.preprocessing import prepare_all
from quill.synthesis import sample_features, synthesize
from scipy import stats

AMOUNTS = (0.0, 0.25, 0.5, 0.75, 1.0)


@pytest.fixture(scope="module")
def model_A(uji_v1):
    items, _ = prepare_all([s for s in uji_v1.samples if s.char == "A"])
    return CharacterModel(EnsembleIOC(n_estimators=4), kinematics=True).fit(items)


def test_every_leaf_has_a_good_kinematic_fit(model_A):
    for kin in model_A.kinematics_.values():
        assert kin.ok.mean() >= 0.75
        assert np.median(kin.snr_db[kin.ok]) >= 20


def test_push_forward_reproduces_the_anchor_spread(model_A):
    key = (2, 0) if (2, 0) in model_A.kinematics_ else next(iter(model_A.kinematics_))
    kin, anchors = model_A.kinematics_[key], model_A.anchors_[key[0]]
    F = anchors.stroke(key[1])[1]  # (A, 200, r): x-block then y-block
    k = int(np.argmax(np.where(kin.ok, np.linalg.norm(F, axis=(1, 2)), -1)))
    rng = np.random.default_rng(0)
    params, start = sample_features(kin, np.full(4000, k), rng, noise=0.05, timing_noise=1.0)
    synth_sd = positions(params, start, PHASE_GRID).std(axis=0)  # (100, 2)
    own_sd = np.sqrt(0.05 * (F[k] ** 2).sum(axis=1)).reshape(2, -1).T
    ratio = np.median(synth_sd) / np.median(own_sd)
    assert 0.3 < ratio < 1.5  # ridge damping shrinks it somewhat, never inflates it


def test_features_drop_shared_padding_and_zero_the_rest(model_A):
    kin = max(model_A.kinematics_.values(), key=lambda k: k.n_components.max())
    short, long_ = np.flatnonzero(kin.ok)[:2]
    counts = kin.n_components.copy()
    counts[short] = counts[long_] - 1  # a leaf with one component fewer than its neighbour
    kin = dataclasses.replace(kin, n_components=counts)

    params, _ = sample_features(kin, np.array([short]), np.random.default_rng(1), noise=1.0)
    assert params.shape == (1, kin.n_components[short], 6) and np.all(params[..., 0] > 0)
    mixed, _ = sample_features(kin, np.array([short, long_]), np.random.default_rng(1), 1.0)
    k_s = kin.n_components[short]
    assert mixed.shape[1] == kin.n_components[long_]
    assert np.all(mixed[0, k_s:, 0] == 0) and np.all(mixed[0, :k_s, 0] > 0)
    assert np.all((mixed[..., 3] >= 0.02) & (mixed[..., 3] <= 1.5))


def test_seeded_reproducible_and_amount_zero_is_natural(model_A):

    a = synthesize(model_A, 3, seed=11)
    b = synthesize(model_A, 3, seed=11, deform={"slant": 0.0, "curvature": 0.0})
    assert [s.x for t in a for s in t.strokes] == [s.x for t in b for s in t.strokes]
    c = synthesize(model_A, 3, seed=12)
    assert a[0].strokes[0].x != c[0].strokes[0].x


def test_trajectory_shape_and_time(model_A):
    tr = synthesize(model_A, 1, seed=3, height_mm=40.0)[0]
    ys = np.concatenate([s.y for s in tr.strokes])
    assert np.ptp(ys) == pytest.approx(40.0)
    assert min(min(s.x) for s in tr.strokes) == pytest.approx(0.0, abs=1e-9)
    starts = [s.t[0] for s in tr.strokes]
    assert starts == sorted(starts) and starts[0] == 0.0
    assert all(len(s.cov) == len(s.x) for s in tr.strokes)
    cov = np.array(tr.strokes[0].cov)
    assert (cov[:, 0] > 0).all() and (cov[:, 0] * cov[:, 2] - cov[:, 1] ** 2 > 0).all()


@pytest.mark.parametrize("kind", KINDS)
def test_each_deformity_rises_with_its_amount(model_A, kind):
    seeds = range(6)
    rhos = []
    for seed in seeds:
        nat = synthesize(model_A, 1, seed)[0]
        if kind in ("placement", "order") and len(nat.strokes) < 2:
            continue
        sign = SWEEP_SIGN.get(kind, 1.0)
        vals = [
            measure(kind, nat, synthesize(model_A, 1, seed, [Deformity(kind, sign * a)])[0])
            for a in AMOUNTS
        ]
        if kind in DISCRETE_KINDS:  # a step: nothing below DISCRETE_AT, every stroke from it
            assert vals == [0.0 if a < DISCRETE_AT else 1.0 for a in AMOUNTS], vals
        rhos.append(monotonicity(kind, AMOUNTS, vals))  # what `quill bench synth` reports
    assert rhos and np.median(rhos) >= 0.9


BENCH_AMOUNTS = (0.0, 0.2, 0.4, 0.6, 0.8, 1.0)  # quill.bench.synth.AMOUNTS


def test_monotonicity_fails_a_deformity_that_is_not_monotone():
    """The bench statistic: an exact switch scores 1 (against the bare amount its ceiling is
    0.878), and a measure that falls back, switches at the wrong amount or never moves fails
    the 0.9 of tracker 11; graded kinds are judged against the amount itself."""
    step = [0.0, 0.0, 0.0, 1.0, 1.0, 1.0]
    assert monotonicity("direction", BENCH_AMOUNTS, step) == pytest.approx(1.0)
    assert stats.spearmanr(BENCH_AMOUNTS, step)[0] == pytest.approx(np.sqrt(13.5 / 17.5))
    for bad in (
        [0.0, 0.0, 0.0, 1.0, 0.0, 1.0],  # falls back at 0.8
        [0.0, 0.0, 0.0, 0.0, 1.0, 1.0],  # switches late
        [0.0, 1.0, 1.0, 1.0, 1.0, 1.0],  # switches early
        [1.0, 1.0, 1.0, 0.0, 0.0, 0.0],  # the wrong way
    ):
        for kind in ("order", "direction"):
            assert not monotonicity(kind, BENCH_AMOUNTS, bad) >= 0.9, (kind, bad)
    assert np.isnan(monotonicity("order", BENCH_AMOUNTS, [0.0] * 6))  # never applied
    rising = [0.0, 1.0, 2.0, 2.5, 3.0, 4.0]
    assert monotonicity("slant", BENCH_AMOUNTS, rising) == pytest.approx(1.0)
    assert monotonicity("slant", BENCH_AMOUNTS, [0.0, 2.0, 1.0, 3.0, 0.5, 4.0]) < 0.9
    assert monotonicity("slant", BENCH_AMOUNTS, step) == pytest.approx(np.sqrt(13.5 / 17.5))


def test_a_switch_that_undoes_itself_fails_on_real_letters(model_A, monkeypatch):
    """Direction on real letters passes as built and fails once the deformity stops being
    monotone (strokes reversed at 0.5..0.7 only, natural again above)."""
    import quill.synthesis as synthesis

    def rho(seed: int) -> float:
        nat = synthesize(model_A, 1, seed)[0]
        vals = [
            measure("direction", nat, synthesize(model_A, 1, seed, [Deformity("direction", a)])[0])
            for a in BENCH_AMOUNTS
        ]
        return monotonicity("direction", BENCH_AMOUNTS, vals)

    assert all(rho(s) == pytest.approx(1.0) for s in range(3))
    real = synthesis.rearrangement
    monkeypatch.setattr(
        synthesis,
        "rearrangement",
        lambda specs, S: real([d for d in specs if d.amount < 0.7], S),
    )
    assert all(not rho(s) >= 0.9 for s in range(3))


# (deformity, measure) pairs that must not move: |change| <= 0.25 x the measure's own effect.
# Component kinds change the blend of overlapping arcs, so they interact (a longer component
# makes the letter larger and moves its corners, a halting one has sharper corners); rigid kinds
# and placement do not.

INDEPENDENT = {
    "slant": ("proportion", "curvature", "continuity"),
    "size": ("alignment", "curvature", "continuity", "slant"),
    "placement": ("proportion", "alignment", "curvature", "continuity", "slant", "size"),
    "continuity": ("size",),
    "curvature": ("proportion", "continuity"),
    "proportion": ("continuity",),
    "alignment": ("proportion", "continuity"),
}
NEUTRAL = {"proportion": 1.0, "curvature": 1.0, "size": 1.0}  # ratios; the rest are differences


def test_each_deformity_leaves_the_independent_measures_unchanged(model_A):
    def change(kind: str, measured: str, seed: int) -> float:
        nat = synthesize(model_A, 1, seed)[0]
        deformed = synthesize(model_A, 1, seed, [Deformity(kind, SWEEP_SIGN.get(kind, 1.0))])[0]
        return measure(measured, nat, deformed) - NEUTRAL.get(measured, 0.0)

    seeds = range(4)
    own = {
        k: np.median([change(k, k, s) for s in seeds])
        for k in KINDS
        if k != "placement" and k not in DISCRETE_KINDS
    }
    assert all(abs(v) > 0 for v in own.values())
    for kind, measured in ((k, m) for k, ms in INDEPENDENT.items() for m in ms):
        cross = np.median([change(kind, measured, s) for s in seeds])
        assert abs(cross) <= 0.25 * abs(own[measured]), (kind, measured, cross, own[measured])


def test_deformities_keep_parameters_valid_and_others_unchanged(model_A):

    nat = synthesize(model_A, 1, 5)[0]
    big = synthesize(model_A, 1, 5, {"size": 1.0})[0]
    assert abs(rotation_deg(nat, big)) < 1.0  # size does not rotate
    assert measure("size", nat, synthesize(model_A, 1, 5, {"slant": 0.8})[0]) == pytest.approx(
        1.0, abs=0.35
    )  # slant keeps the height roughly
    both = synthesize(model_A, 1, 5, ["slant=1", "curvature=1", "continuity=1", "proportion=-1"])
    pts = np.concatenate([s.x for s in both[0].strokes])
    assert np.isfinite(pts).all()


def test_deformity_parsing_and_errors():
    assert parse("slant=0.6") == Deformity("slant", 0.6)
    assert parse("proportion:0.5@1") == Deformity("proportion", 0.5, 1)
    assert [d.kind for d in normalize({"size": 0.2, "slant": 0.1, "curvature": 0})] == [
        "slant",
        "size",
    ]
    with pytest.raises(ValueError, match="unknown deformity 'wobble'"):
        parse("wobble=1")
    with pytest.raises(ValueError, match=r"amount must be in \[0, 1\]"):
        Deformity("slant", 1.5)
    with pytest.raises(ValueError, match="KIND=AMOUNT"):
        parse("slant=lots")


def test_deformities_need_kinematics(uji_v1):
    items, _ = prepare_all([s for s in uji_v1.samples if s.char == "o"])
    m = CharacterModel(EnsembleIOC(n_estimators=3)).fit(items)
    with pytest.raises(ValueError, match="kinematic"):
        synthesize(m, 1, 0, {"slant": 0.5})


def test_row_interpolation_matches_np_interp():
    from quill.synthesis import _interp_rows

    rng = np.random.default_rng(4)
    x = np.sort(rng.uniform(0, 1, (5, 30)), axis=1)
    x[:, :3] = x[:, :1]  # repeated abscissae (a stroke that has not started)
    y = rng.normal(size=(5, 30, 2))
    x_new = rng.uniform(-0.1, 1.1, (5, 40))
    got = _interp_rows(x_new, x, y)
    for b in range(5):
        for d in range(2):
            np.testing.assert_allclose(got[b, :, d], np.interp(x_new[b], x[b], y[b, :, d]))


def test_covariance_only_when_asked_the_letters_are_the_same(model_A):
    """covariance=False skips the covariances (the synthesizer's default reply has none):
    every letter, natural or deformed (also reordered/reversed strokes), is unchanged."""
    for deform in (None, {"slant": 0.5, "curvature": 0.6}, [f"{k}=1" for k in DISCRETE_KINDS]):
        with_cov = synthesize(model_A, 4, seed=21, deform=deform, covariance=True)
        without = synthesize(model_A, 4, seed=21, deform=deform, covariance=False)
        for a, b in zip(with_cov, without, strict=True):
            assert all(s.cov is not None for s in a.strokes)
            assert all(s.cov is None for s in b.strokes)
            assert [(s.t, s.x, s.y) for s in a.strokes] == [(s.t, s.x, s.y) for s in b.strokes]


def test_a_draw_plan_follows_the_parts_the_model_is_given(model_A):
    """What every draw reads is made once per model (quill.synthesis._Plan), and made again
    when a part is replaced (the guard's weights, an adapted model): the letters are those a
    model never drawn from gives, bit for bit."""
    import copy

    def letters(model):
        return [(s.t, s.x, s.y, s.cov) for t in synthesize(model, 6, seed=4) for s in t.strokes]

    model = copy.deepcopy(model_A)
    before = letters(model)
    assert before == letters(model)  # the plan made by the first draw gives the same letters
    for S, anchors in model.anchors_.items():
        weight = np.zeros(len(anchors))
        weight[model.usable_anchors(S)[:1]] = 1.0  # one anchor only
        model.anchors_[S] = dataclasses.replace(anchors, weight=weight)
    fresh = copy.deepcopy(model)
    fresh.__dict__.pop("_synthesis_plans", None)
    after = letters(model)
    assert after == letters(fresh) and after != before


def test_the_duration_draw_is_numpys_normal_draw_for_draw():
    """synthesis draws durations as mean + sd z: rng.normal(mean, sd) exactly (same values,
    same stream), without its per-call checks."""
    mean, sd = np.array([0.8, 1.2, 0.5]), np.array([0.01, 0.0, 0.3])
    a, b = np.random.default_rng(9), np.random.default_rng(9)
    assert np.array_equal(a.normal(mean, sd), mean + sd * b.standard_normal(mean.shape))
    assert np.array_equal(a.random(4), b.random(4))

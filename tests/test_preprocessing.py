import numpy as np
import pytest
from quill.preprocessing import (
    N_POINTS,
    group_by_stroke_count,
    normalization,
    prepare,
    prepare_all,
    resample,
    stroke_points,
    stroke_vector,
    writer_split,
)
from quill.samples import Sample, Stroke


def test_normalized_positive_extent_is_one(uji_v1):
    prepared, dropped = prepare_all(uji_v1.samples[:200])
    assert dropped < 10
    for s in uji_v1.samples[:50]:
        n = normalization(s)
        raw = np.concatenate([(k.xy - n.center) / n.scale for k in s.strokes])
        assert raw.max() == pytest.approx(1.0)
    for p in prepared[:50]:
        pts = stroke_points(p.strokes).reshape(-1, 2)
        # smoothing (sigma = 3 samples) pulls the extremes in a little, never out
        assert 0.4 < pts.max() <= 1.0 + 1e-9
        assert p.strokes.shape == (p.n_strokes, 2 * N_POINTS)


def test_normalization_uses_pooled_mean_and_max_positive_excursion():
    s = Sample("x", "w", "t", (Stroke(np.array([0.0, 2.0, 4.0]), np.array([0.0, 0.0, 6.0])),))
    n = normalization(s)
    np.testing.assert_allclose(n.center, [2.0, 2.0])
    assert n.scale == 4.0  # y: 6 - 2 beats x: 4 - 2; negative side is ignored


def test_layout_round_trip():
    xy = np.random.default_rng(0).normal(size=(N_POINTS, 2))
    v = stroke_vector(xy)
    np.testing.assert_array_equal(v[:N_POINTS], xy[:, 0])
    np.testing.assert_array_equal(stroke_points(v), xy)


def test_resample_is_time_uniform_and_interpolating():
    tau = np.linspace(0, 1, 37)
    xy = np.column_stack([tau**2, np.sin(3 * tau)])
    out = resample(xy, tau, n=N_POINTS)
    z = np.linspace(0, 1, N_POINTS)
    np.testing.assert_allclose(out[:, 0], z**2, atol=1e-4)
    np.testing.assert_allclose(out[0], xy[0]) and np.testing.assert_allclose(out[-1], xy[-1])


def test_short_strokes_drop_the_instance():
    short = Stroke(np.arange(5.0), np.arange(5.0))
    long = Stroke(np.arange(20.0), np.arange(20.0) ** 0.5)
    assert prepare(Sample("i", "w", "t", (long, short))) is None
    assert prepare(Sample("i", "w", "t", (long,))) is not None


def test_timed_duration_from_time_stamps():
    t = np.linspace(0, 0.8, 30)
    p = prepare(Sample("l", "w", "unipen", (Stroke(np.sin(t), t, t),)))
    assert p.durations[0] == pytest.approx(0.8)


def test_grouping_and_writer_split(uji_v1):
    prepared, _ = prepare_all([s for s in uji_v1.samples if s.char == "A"])
    groups = group_by_stroke_count(prepared)
    assert sum(len(g) for g in groups.values()) == len(prepared)
    assert all(p.n_strokes == S for S, g in groups.items() for p in g)
    writers = [s.writer for s in uji_v1.samples]
    train, test = writer_split(writers, 0.3, random_state=1)
    assert train.isdisjoint(test) and train | test == set(writers)
    assert len(test) == 3
    with pytest.raises(ValueError):
        writer_split(["only"])

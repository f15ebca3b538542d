"""Disturbances (friction mismatch, paper drag, a push) and what learned stiffness buys."""

from __future__ import annotations

import numpy as np
import pytest
from quill.messages.controller import Placement
from quill_services.controller import variance_parts
from quill_services.controller.disturbance import DisturbanceParams, realize
from quill_services.controller.stiffness import eigen_axes, matched_fixed

PLACE = Placement(x_mm=120, y_mm=60)


def test_ordinary_writes_are_undisturbed(writer, plus_traj):
    out = writer.write(plus_traj, PLACE, "learned")
    assert out.ok and out.disturbance is None
    assert not np.any(out.sim.log.f_ext) and not np.any(out.sim.log.f_push)
    assert realize(out.plan, DisturbanceParams()) is None


def test_parts_split_the_writing_at_the_median_across_path_variance(writer, plus_traj):
    plan = writer.plan(plus_traj, PLACE, "fixed")  # the split does not depend on the mode
    stiff, compliant = variance_parts.split(plan)
    assert not (stiff & compliant).any() and np.array_equal(stiff | compliant, plan.writing)
    var = plan.var_across_mm2
    assert var[stiff].max() <= var[compliant].min()
    # stroke 0 runs along x, so its across-path variance is σ_y², from 0.2 to 4 mm² (scale 1)
    v0 = var[plan.writing & (plan.stroke == 0)]
    assert v0.min() >= 0.2 - 1e-6 and v0.max() <= 4.0 + 1e-6
    np.testing.assert_allclose(v0[[0, -1]], [0.2, 4.0], rtol=1e-3)
    assert np.all(np.diff(v0) >= -1e-9)
    core_s, core_c = variance_parts.cores(stiff, compliant, plan.dt, 0.05)
    assert (core_s <= stiff).all() and (core_c <= compliant).all() and core_s.sum() < stiff.sum()


def test_disturbance_is_seeded_and_the_push_lands_in_a_compliant_part(writer, plus_traj):
    plan = writer.plan(plus_traj, PLACE, "learned")
    p = DisturbanceParams(friction=0.3, drag_rms=0.05, push_n=3.0, seed=7)
    a, b = realize(plan, p), realize(plan, p)
    np.testing.assert_array_equal(a.drag, b.drag)
    assert a.push_t == b.push_t and a.friction == 0.3
    assert realize(plan, DisturbanceParams(drag_rms=0.05, seed=8)).drag[0, 0] != a.drag[0, 0]
    np.testing.assert_allclose(a.drag.std(axis=0), 0.05, rtol=1e-9)  # ν RMS per axis
    i0, i1 = a.push_t
    assert i1 - i0 == 100  # 100 ms at 1 kHz
    _, compliant = variance_parts.split(plan)
    assert compliant[i0:i1].all()
    assert a.push_travel.max() == pytest.approx(3.0 / p.push_k, rel=1e-3)
    v = plan.vel[i0, :2]
    assert abs(np.dot(a.push_dir, v)) < 1e-9 * np.linalg.norm(v)  # sideways to the path


def test_friction_mismatch_makes_the_pen_lag_and_a_push_moves_it(writer, line_traj):
    place = Placement(x_mm=60, y_mm=40)
    plain = writer.write(line_traj, place, "fixed")
    rough = writer.write(line_traj, place, "fixed", disturbance=DisturbanceParams(friction=0.35))
    assert plain.ok and rough.ok
    on = plain.plan.writing[: plain.sim.steps] & (plain.plan.vel[: plain.sim.steps, 0] > 0.05)
    lag_plain = np.mean(plain.sim.log.tip[on, 0] - plain.sim.log.ref[on, 0])
    lag_rough = np.mean(rough.sim.log.tip[on, 0] - rough.sim.log.ref[on, 0])
    # the uncompensated (μ − μ̂) f_n ≈ 0.4 N against the motion, on 600 N/m: ~0.5-0.7 mm behind
    assert lag_rough < lag_plain - 3e-4
    pushed = writer.write(
        line_traj, place, "fixed", disturbance=DisturbanceParams(push_n=3.0, push_part="any")
    )
    assert pushed.ok and 1.0 < pushed.sim.log.f_push.max() <= 3.0 * 1.05
    i0, i1 = pushed.disturbance.push_t
    e = pushed.sim.log.tip[i0 : i1 + 200, :2] - pushed.sim.log.ref[i0 : i1 + 200, :2]
    assert np.max(e @ np.asarray(pushed.disturbance.push_dir)) > 0.3e-3  # pushed sideways


def test_matched_fixed_is_the_median_eigenvalue():
    k = np.array([[800.0, 0.0, 200.0], [400.0, 0.0, 400.0], [1000.0, 0.0, 600.0]])
    assert matched_fixed(k) == pytest.approx(500.0)  # median of 800, 200, 400, 400, 1000, 600
    l1, l2, _ = eigen_axes(np.full((4, 3), [450.0, 0.0, 450.0]))
    assert matched_fixed(np.full((4, 3), [450.0, 0.0, 450.0])) == pytest.approx(l1[0]) == l2[0]


def _designed_letters():
    """Two letters whose (isotropic) learned variance grows from 1 to 16 mm² along the path."""
    from quill.messages.trajectory import StrokeMsg, Trajectory

    n = 161
    t, u = np.linspace(0.0, 1.6, n), _min_jerk(n)
    var = 1.0 + 15.0 / (1.0 + np.exp(-(u - 0.5) * 20.0))
    cov = np.column_stack([var, np.zeros(n), var])
    wave = StrokeMsg.from_arrays(t, 40 * u, 8 * np.sin(3 * np.pi * u), cov)
    th = 2 * np.pi * u
    ring = StrokeMsg.from_arrays(t, 15 + 15 * np.cos(th), 15 + 15 * np.sin(th), cov[::-1].copy())
    return [Trajectory(char="~", strokes=[wave]), Trajectory(char="o", strokes=[ring])]


def _min_jerk(n: int) -> np.ndarray:
    s = np.linspace(0.0, 1.0, n)
    return 10 * s**3 - 15 * s**4 + 6 * s**5


DESIGNED_AT = (Placement(x_mm=40, y_mm=60), Placement(x_mm=120, y_mm=60))


def _compare_designed(writer):
    from quill_services.controller.bench import compare_disturbed

    letters = _designed_letters()
    return [
        compare_disturbed(writer, t, p, seed=i)
        for i, (t, p) in enumerate(zip(letters, DESIGNED_AT, strict=True))
    ]


def test_learned_is_stiff_where_people_agree_and_gives_way_where_they_vary(writer):
    """Paper Eq. 3 under the bench's disturbances (seeds 0, 1) against the matched fixed K.

    Fails if the learned profile were constant (it then equals its matched fixed stiffness
    and every learned/fixed ratio is 1, see the control below) or did not follow Σ.
    """
    for c in _compare_designed(writer):
        learned, fixed = c["learned"], c["fixed"]
        assert learned["disturbed_faults"] == fixed["disturbed_faults"] == 0
        assert learned["k_across_stiff_parts_n_per_m"] > 2 * fixed["k_across_stiff_parts_n_per_m"]
        assert learned["k_across_compliant_parts_n_per_m"] < 0.6 * fixed["fixed_k_n_per_m"]
        # friction mismatch + paper drag: less ink error where people agree, more where they vary
        assert (
            learned["ink_rms_mm_disturbed_stiff_parts"]
            < 0.85 * fixed["ink_rms_mm_disturbed_stiff_parts"]
        )
        assert (
            learned["ink_rms_mm_disturbed_compliant_parts"]
            > fixed["ink_rms_mm_disturbed_compliant_parts"]
        )
        # a sideways push in a compliant part: the pen gives way, the finger feels less
        assert learned["push_mean_force_n"] < 0.95 * fixed["push_mean_force_n"]
        assert learned["push_peak_force_n"] < fixed["push_peak_force_n"]
        assert learned["push_peak_dev_mm"] > 1.1 * fixed["push_peak_dev_mm"]


def test_a_constant_profile_buys_nothing(writer, monkeypatch):
    """The control: with K_t constant, learned == matched fixed, and the test above fails."""
    import quill_services.controller.writing_plan as wp
    from quill_services.controller.bench import compare_disturbed

    real = wp.learned_stiffness

    def constant(cov, p):
        k = real(cov, p)
        out = np.zeros_like(k)
        out[:, 0] = out[:, 2] = matched_fixed(k)
        return out

    monkeypatch.setattr(wp, "learned_stiffness", constant)
    c = compare_disturbed(writer, _designed_letters()[0], DESIGNED_AT[0], seed=0)
    for key in ("ink_rms_mm_disturbed_stiff_parts", "push_mean_force_n", "push_peak_dev_mm"):
        assert c["learned"][key] == pytest.approx(c["fixed"][key], rel=1e-9), key


def test_on_synthesized_letters_the_learned_pen_gives_way_in_compliant_parts(writer, uji_v1_dir):
    """Three letters synthesized by the learned models (seed 0): stiffer across the stiff
    parts in each; under the same push, the learned pen gives way more (less force, more
    deviation) over the letters together, not necessarily in each one.

    (Their ink error by part is not asserted: the bench shows learned ahead in the stiff
    parts of about two letters in three, not in each; see README.)
    """
    from quill_services.controller.bench import compare_disturbed, placement_for
    from quill_services.controller.letters import bench_letters

    letters = bench_letters(uji_v1_dir, 3, height_mm=40.0, seed=0)
    push = {"learned": [], "fixed": []}
    for i, t in enumerate(letters):
        c = compare_disturbed(writer, t, placement_for(t, i), seed=i)
        learned, fixed = c["learned"], c["fixed"]
        assert learned["k_across_stiff_parts_n_per_m"] > 1.1 * fixed["k_across_stiff_parts_n_per_m"]
        assert learned["k_across_compliant_parts_n_per_m"] < learned["k_across_stiff_parts_n_per_m"]
        for mode in push:
            push[mode].append((c[mode]["push_mean_force_n"], c[mode]["push_peak_dev_mm"]))
    (f_learned, dev_learned), (f_fixed, dev_fixed) = (np.mean(push[m], axis=0) for m in push)
    assert f_learned < 0.99 * f_fixed and dev_learned > 1.01 * dev_fixed, push

"""Writing with the simulated arm: accuracy, no ink while the pen is up, force, torque limits."""

from __future__ import annotations

import numpy as np
import pytest
from quill.messages.controller import Placement
from quill.messages.trajectory import StrokeMsg, Trajectory


@pytest.fixture(scope="module")
def line_out(writer, line_traj):
    return writer.write(line_traj, Placement(x_mm=60, y_mm=40), "fixed")


@pytest.fixture(scope="module")
def plus_out(writer, plus_traj):
    return writer.write(plus_traj, Placement(x_mm=120, y_mm=60), "learned")


def _applied_within_limits(writer, out) -> None:
    tau = out.sim.log.tau
    assert np.all(np.abs(tau) <= writer.robot.limits.tau_max + 1e-12)
    assert out.metrics.torque_violations == 0
    assert out.metrics.joint_limit_violations == 0
    lim = writer.robot.limits
    assert np.all((out.sim.log.q >= lim.q_min) & (out.sim.log.q <= lim.q_max))


def test_straight_line_is_written_accurately(writer, line_out):
    m = line_out.metrics
    assert line_out.ok, line_out.fault_detail
    assert m.ink_rms_mm < 0.2 and m.ink_max_mm < 0.5
    assert m.ink_coverage_share > 0.99
    ink = np.concatenate(line_out.ink_strokes_mm)
    assert ink[:, 0].min() == pytest.approx(60.0, abs=0.5)  # the whole 40 mm are inked
    assert ink[:, 0].max() == pytest.approx(100.0, abs=0.5)
    np.testing.assert_allclose(ink[:, 1], 45.0, atol=0.5)
    _applied_within_limits(writer, line_out)


def test_circle_is_written_accurately(writer, circle_traj):
    out = writer.write(circle_traj, Placement(x_mm=90, y_mm=50), "learned")
    assert out.ok, out.fault_detail
    assert out.metrics.ink_rms_mm < 0.2 and out.metrics.ink_coverage_share > 0.99
    ink = np.concatenate(out.ink_strokes_mm)
    r = np.hypot(ink[:, 0] - 105.0, ink[:, 1] - 65.0)
    assert np.abs(r - 15.0).max() < 0.5
    assert any("no covariance" in w for w in out.warnings)  # learned without cov -> fixed


def test_no_ink_while_the_pen_is_up(writer, plus_out):
    assert plus_out.ok, plus_out.fault_detail
    m = plus_out.metrics
    assert m.ink_between_strokes_mm < 0.05
    assert len(plus_out.ink_strokes_mm) == 2  # one trace per stroke, nothing in between
    assert m.ink_max_mm < 0.5  # no ink away from the commanded strokes
    # while travelling between the strokes the pen is ~20 mm above the sheet
    log, plan = plus_out.sim.log, plus_out.plan
    travel = (plan.stroke[: len(log.t)] < 0) & (np.abs(plan.vel[: len(log.t), 2]) < 1e-9)
    travel &= plan.pos[: len(log.t), 2] > 0.019
    assert travel.any() and np.all(log.force[travel] == 0.0)
    assert log.tip[travel, 2].min() > 0.015
    _applied_within_limits(writer, plus_out)


@pytest.mark.parametrize("target", [2.0, 4.0])
def test_force_is_regulated_on_the_sheet(writer, line_traj, target):
    out = writer.write(line_traj, Placement(x_mm=60, y_mm=40), "fixed", target)
    assert out.ok, out.fault_detail
    log = out.sim.log
    on = log.force_on
    start = np.flatnonzero(np.diff(on.astype(int)) == 1)[0] + 1
    steady = on.copy()
    steady[: start + 100] = False  # 100 ms after the force loop takes over
    assert abs(log.force[steady].mean() - target) < 0.1 * target
    assert out.metrics.force_in_band_share > 0.95


def test_learned_stiffness_follows_the_covariance(plus_out):
    plan = plus_out.plan
    K = plan.stiffness_2x2[plan.force_on & (plan.stroke == 0)]
    assert np.all(np.linalg.eigvalsh(K) > 0)  # SPD everywhere
    k = plan.stiffness[plan.force_on & (plan.stroke == 0)]
    # stroke 0: σ_y² grows from 0.2 to 4 mm² along the stroke -> k_yy falls
    assert k[0, 2] > 2 * k[-1, 2]
    assert k[:, [0, 2]].min() >= 100 - 1e-9 and k[:, [0, 2]].max() <= 1500 + 1e-9


def test_fast_letter_is_slowed_down_not_failed(writer):
    t = np.linspace(0.0, 0.1, 21)  # 40 mm in 0.1 s: 0.75 m/s peak
    s = 40.0 * (10 * (t / 0.1) ** 3 - 15 * (t / 0.1) ** 4 + 6 * (t / 0.1) ** 5)
    traj = Trajectory(char="-", strokes=[StrokeMsg.from_arrays(t, s, np.zeros(21))])
    out = writer.write(traj, Placement(x_mm=60, y_mm=40), "fixed")
    assert out.ok and out.plan.time_scale > 2.0
    assert any("slowed down" in w for w in out.warnings)
    assert out.metrics.torque_saturated_steps == 0


def test_result_message_round_trip(line_out):
    from quill.messages.controller import WriteResult

    msg = line_out.to_message()
    back = WriteResult.from_json(msg.to_json())
    assert back.ok and back.fault is None and back.char == "-"
    assert back.ink and back.commanded and len(back.force_t) == len(back.force_n) > 100
    assert back.torque_violations == 0 and back.ink_rms_mm == pytest.approx(
        line_out.metrics.ink_rms_mm
    )

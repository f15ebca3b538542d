"""Every fault stops the motion safely: pen lifted, no torque beyond the limits, a code."""

from __future__ import annotations

import numpy as np
import pytest
from quill.messages.controller import Placement
from quill_services.controller.faults import Fault, FaultLimits
from quill_services.controller.impedance import ImpedanceController
from quill_services.controller.simulation import simulate
from quill_services.controller.writer import Writer, WriterConfig

PLACE = Placement(x_mm=60, y_mm=40)


def _writer_with(writer: Writer, **limits) -> Writer:
    return Writer(writer.robot, writer.plane, WriterConfig(faults=FaultLimits(**limits)))


def _stopped_safely(writer: Writer, out, code: str) -> None:
    assert out.fault == code, (out.fault, out.fault_detail)
    assert not out.ok and out.fault_detail
    log = out.sim.log
    assert np.all(np.abs(log.tau) <= writer.robot.limits.tau_max + 1e-12)
    assert out.metrics.torque_violations == 0
    assert log.tip[-1, 2] > 0.015, "the pen must end lifted (~20 mm above the sheet)"
    assert log.force[-50:].max() == 0.0
    assert log.t[-1] < out.plan.t[-1]  # the plan was not carried on
    msg = out.to_message()
    assert msg.fault == code and not msg.ok


def test_unreachable_placement_is_refused_before_moving(writer, line_traj):
    out = writer.write(line_traj, Placement(x_mm=195, y_mm=40), "fixed")
    assert out.fault == Fault.UNREACHABLE and out.sim is None
    assert "sheet" in out.fault_detail and "placement" in out.fault_detail
    assert out.to_message().duration_s == 0.0


def test_unreachable_point_in_the_plan_is_refused(writer, line_traj):
    plan = writer.plan(line_traj, PLACE, "fixed")
    plan.pos[len(plan) // 2, :2] = [0.5, 0.5]  # 0.5 m off the sheet's corner
    assert "sheet" in writer.check_reachable(plan)


def test_nan_in_the_reference_lifts_the_pen(writer, line_traj):
    plan = writer.plan(line_traj, PLACE, "fixed")
    mid = np.flatnonzero(plan.force_on)[300]
    plan.pos[mid:, :] = np.nan
    out = writer.run(plan, stiffness="fixed")
    _stopped_safely(writer, out, Fault.NAN_COMMAND)
    assert out.sim.fault_t == pytest.approx(plan.t[mid])


def test_excessive_force_lifts_the_pen(writer, line_traj):
    w = _writer_with(writer, max_force_n=1.5)
    out = w.write(line_traj, PLACE, "fixed", target_force_n=2.0)
    _stopped_safely(w, out, Fault.EXCESSIVE_FORCE)
    assert out.sim.log.force.max() < 3.0  # stopped as it crossed the threshold


def test_excessive_tracking_error_lifts_the_pen(writer, line_traj):
    w = _writer_with(writer, max_error_down_mm=0.01)
    out = w.write(line_traj, PLACE, "fixed")
    _stopped_safely(w, out, Fault.TRACKING_ERROR)
    assert "tracking error" in out.fault_detail


def test_abort_request_lifts_the_pen(writer, line_traj):
    plan = writer.plan(line_traj, PLACE, "fixed")
    t_stop = plan.t[np.flatnonzero(plan.force_on)[400]]
    out = writer.run(plan, observer=lambda view: view.t >= t_stop)
    _stopped_safely(writer, out, Fault.ABORTED)


def test_non_finite_state_stops_at_once(writer, line_traj):
    plan = writer.plan(line_traj, PLACE, "fixed")
    ctrl = ImpedanceController(
        writer.robot, writer.plane, writer.check.paper_R_pen, writer.check.q_centre, 2.0
    )
    q0 = writer.q_ready.copy()
    q0[2] = np.nan
    sim = simulate(writer.robot, plan, ctrl, q0)
    assert sim.fault == Fault.NAN_STATE and sim.steps == 0
    assert sim.torque_violations == 0


def test_dynamics_turning_non_finite_mid_write_stop_it(writer, line_traj, monkeypatch):
    import quill_services.controller.simulation as simulation

    plan = writer.plan(line_traj, PLACE, "fixed")
    real, calls = simulation.pin.aba, []

    def aba(*args):
        calls.append(1)
        a = real(*args)
        return a * np.nan if len(calls) == 500 else a

    monkeypatch.setattr(simulation.pin, "aba", aba)
    out = writer.run(plan, stiffness="fixed")
    assert out.fault == Fault.NAN_STATE and "non-finite" in out.fault_detail
    assert out.sim.steps == 500  # caught by the next step's command check
    assert np.isfinite(out.sim.log.q).all() and np.isfinite(out.sim.log.tau).all()

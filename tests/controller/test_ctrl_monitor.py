"""The simulation loop's parts on their own: the fault monitor and the disturbance model."""

from __future__ import annotations

import math

import numpy as np
import pytest
from quill_services.controller.contact import ContactParams
from quill_services.controller.disturbance import Disturbance, DisturbanceModel
from quill_services.controller.fault_monitor import FaultMonitor
from quill_services.controller.faults import Fault, FaultLimits

TAU_MAX = np.array([50.0, 50.0, 50.0, 50.0, 15.0, 15.0, 15.0])
TIP = [0.10, 0.05, 0.0]  # paper m


def _monitor(**limits) -> FaultMonitor:
    return FaultMonitor(FaultLimits(**limits), TAU_MAX)


def _off(dx_mm: float = 0.0, dy_mm: float = 0.0, dz_mm: float = 0.0) -> list[float]:
    return [TIP[0] + dx_mm * 1e-3, TIP[1] + dy_mm * 1e-3, TIP[2] + dz_mm * 1e-3]


# -- fault monitor --


def test_torque_load_is_the_squared_share_of_the_limits():
    m = _monitor()
    assert m.torque_load(TAU_MAX.tolist()) == pytest.approx(7.0)
    assert m.torque_load([0.0] * 7) == 0.0
    half = (0.5 * TAU_MAX).tolist()
    assert m.torque_load(half) == pytest.approx(7 * 0.25)
    assert math.isnan(m.torque_load([math.nan] + [0.0] * 6))
    assert m.torque_load([math.inf] + [0.0] * 6) == math.inf


def test_an_ordinary_step_is_within_the_limits():
    m = _monitor()
    assert m.within(0.5, 2.0, TIP, _off(1.0, 1.0), True)
    assert m.within(3.0, 0.0, TIP, _off(dz_mm=20.0), False)  # load > 1 is clipping, not a fault


@pytest.mark.parametrize(
    ("load", "fn", "pd", "regulating", "fault", "words"),
    [
        (math.nan, 2.0, _off(), True, Fault.NAN_COMMAND, "not finite"),
        (0.5, 10.5, _off(), True, Fault.EXCESSIVE_FORCE, "10.50 N > 10.0 N"),
        (0.5, 2.0, _off(6.0), True, Fault.TRACKING_ERROR, "6.00 mm > 5.0 mm while writing"),
        (0.5, 0.0, _off(dz_mm=31.0), False, Fault.TRACKING_ERROR, "31.0 mm > 30.0 mm"),
    ],
)
def test_each_broken_limit_is_named(load, fn, pd, regulating, fault, words):
    m = _monitor()
    assert not m.within(load, fn, TIP, pd, regulating)
    tau = [math.nan] * 7 if math.isnan(load) else [1.0] * 7
    event = m.diagnose(tau, TIP, pd, regulating, fn, 1.25)
    assert event is not None and event.fault == fault and event.t == 1.25
    assert words in event.detail


def test_in_plane_error_counts_only_while_the_force_is_regulated():
    m = _monitor()
    assert not m.within(0.5, 2.0, TIP, _off(6.0), True)
    assert m.within(0.5, 0.0, TIP, _off(6.0), False)  # pen up: only the 3-D bound applies
    assert m.diagnose([1.0] * 7, TIP, _off(6.0), False, 0.0, 0.0) is None


def test_the_force_fault_comes_before_the_tracking_fault():
    event = _monitor().diagnose([1.0] * 7, TIP, _off(40.0), True, 12.0, 0.0)
    assert event is not None and event.fault == Fault.EXCESSIVE_FORCE


def test_an_overflowing_but_finite_command_is_no_fault():
    m = _monitor()
    tau = [1e200] + [0.0] * 6
    load = m.torque_load(tau)
    assert load == math.inf and not m.within(load, 0.0, TIP, TIP, False)
    assert m.diagnose(tau, TIP, TIP, False, 0.0, 0.0) is None


def test_a_non_finite_state_is_a_nan_state_fault():
    q, v = np.zeros(7), np.zeros(7)
    assert FaultMonitor.state_fault(q, v, 0.3) is None
    assert FaultMonitor.initial_fault(q, v) is None
    v[3] = math.inf
    event = FaultMonitor.state_fault(q, v, 0.3)
    assert event is not None and event.fault == Fault.NAN_STATE and event.t == 0.3
    assert "non-finite" in event.detail
    q[0] = math.nan
    start = FaultMonitor.initial_fault(q, np.zeros(7))
    assert start is not None and start.t == 0.0 and "initial state" in start.detail


def test_the_retract_lifts_the_pen_from_the_tip_and_holds_x_y():
    limits = FaultLimits(lift_m=0.02, retract_s=0.4, settle_s=0.3)
    m, dt = FaultMonitor(limits, TAU_MAX), 1e-3
    tip = [0.10, 0.05, -1e-4]
    r = m.retract(tip, dt)
    assert len(r) == m.retract_steps(dt) == 700
    pos = np.asarray(r.pos)
    np.testing.assert_allclose(pos[:, :2], np.tile(tip[:2], (700, 1)))
    assert pos[0, 2] == pytest.approx(tip[2]) and pos[-1, 2] == pytest.approx(0.02)
    assert np.all(np.diff(pos[:, 2]) >= 0.0)  # up only
    assert r.acc.shape == (700, 6) and not r.acc[:, 3:].any()
    assert np.asarray(r.vel)[400:, 2].max() == 0.0  # settled after the lift


def test_the_monitor_is_for_a_seven_joint_arm():
    with pytest.raises(ValueError, match="7 joints"):
        FaultMonitor(FaultLimits(), np.ones(6))


# -- disturbance model --


def _disturbance(friction=0.3, n=10, i0=5, travel=(1e-3, 1e-3, 1e-3)) -> Disturbance:
    drag = np.column_stack([np.arange(n) * 0.01, -np.arange(n) * 0.02])
    return Disturbance(friction, drag, i0, np.asarray(travel), (0.0, 1.0), 2000.0)


def test_the_sheet_friction_replaces_the_assumed_one():
    params = ContactParams()
    assert DisturbanceModel(_disturbance(0.3), 20).contact(params).friction == 0.3
    assert DisturbanceModel(_disturbance(None), 20).contact(params) is params


def test_drag_scales_with_the_normal_force_and_needs_contact():
    model = DisturbanceModel(_disturbance(), 20)
    assert model.force(2, 0.0, TIP, TIP) == (0.0, 0.0, 0.0)  # pen lifted: no drag
    fx, fy, f_push = model.force(2, 2.0, TIP, TIP)
    assert (fx, fy, f_push) == pytest.approx((2.0 * 0.02, -2.0 * 0.04, 0.0))
    assert model.force(15, 2.0, TIP, TIP) == (0.0, 0.0, 0.0)  # past the plan's 10 steps


def test_the_finger_pushes_along_the_normal_and_never_pulls():
    model = DisturbanceModel(_disturbance(), 20)
    assert model.force(4, 0.0, TIP, TIP) == (0.0, 0.0, 0.0)  # before the push
    assert model.force(8, 0.0, TIP, TIP) == (0.0, 0.0, 0.0)  # after it (steps 5..7)
    fx, fy, f_push = model.force(5, 0.0, TIP, TIP)  # rigid pen: k_h s = 2 N along n = +y
    assert (fx, fy, f_push) == pytest.approx((0.0, 2.0, 2.0))
    gave = _off(dy_mm=0.5)  # the pen gave way half the finger's travel: half the force
    assert model.force(6, 0.0, gave, TIP) == pytest.approx((0.0, 1.0, 1.0))
    ahead = _off(dy_mm=1.5)  # the pen is past the finger: no contact, no pull
    assert model.force(6, 0.0, ahead, TIP) == (0.0, 0.0, 0.0)


def test_drag_and_push_add_up():
    model = DisturbanceModel(_disturbance(), 20)
    fx, fy, f_push = model.force(5, 2.0, TIP, TIP)
    assert (fx, fy, f_push) == pytest.approx((2.0 * 0.05, -2.0 * 0.10 + 2.0, 2.0))

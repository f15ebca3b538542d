"""Fixed-step simulation of the arm writing: forward dynamics, contact, ink, faults.

Every 1 ms step: the controller senses (q, q̇); the contact law gives the tip wrench from the
tip's height and velocity; the controller computes τ, which is saturated at the URDF effort
limits *before* it is applied; then q̈ = ABA(q, q̇, τ + J_tipᵀ (f_contact + f_ext) − b q̇) and
semi-implicit Euler: q̇ ← q̇ + dt q̈, q ← q + dt q̇. The contact Jacobian is the controller's
(same q, same model): the plant and the controller have separate Pinocchio Data. f_ext is an
optional `Disturbance` (paper drag, a push; off unless given), and the sheet's friction may
differ from the controller's feed-forward (disturbance.py). A `FaultMonitor` checks every step
(fault_monitor.py); on a fault the pen is retracted and the run ends.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import pinocchio as pin

from quill_services.controller.contact import ContactParams, contact_force
from quill_services.controller.disturbance import Disturbance, DisturbanceModel
from quill_services.controller.fault_monitor import FaultEvent, FaultMonitor, Retract
from quill_services.controller.faults import Fault, FaultLimits
from quill_services.controller.impedance import ImpedanceController
from quill_services.controller.ink import InkRecorder
from quill_services.controller.robot_model import RobotModel
from quill_services.controller.writing_plan import WritingPlan

Observer = Callable[["StepView"], bool | None]  # a True return asks to stop (pen is lifted)


@dataclass(frozen=True)
class StepView:
    """What an observer sees at a step: arrays are copies; `ink` is the live recorder."""

    t: float
    q: np.ndarray
    v: np.ndarray
    tau: np.ndarray
    tip_mm: tuple[float, float, float]
    force_n: float
    inking: bool
    planned_down: bool
    ink: InkRecorder
    stiffness: tuple[float, float, float] = (0.0, 0.0, 0.0)  # commanded k_xx, k_xy, k_yy N/m


@dataclass
class SimLog:
    """Per-step records of the steps actually run."""

    t: np.ndarray
    tip: np.ndarray  # (n, 3) paper frame, m
    ref: np.ndarray  # (n, 3) reference actually commanded, paper frame, m
    force: np.ndarray  # (n,) normal contact force, N
    planned_down: np.ndarray  # (n,) bool: the plan puts the pen on the sheet
    force_on: np.ndarray  # (n,) bool: the normal force was being regulated
    q: np.ndarray  # (n, 7)
    tau: np.ndarray  # (n, 7) applied
    saturated: np.ndarray  # (n,) bool: the command had to be clipped
    f_ext: np.ndarray  # (n, 2) in-plane disturbance force on the tip (drag + push), N
    f_push: np.ndarray  # (n,) force of the pushing finger, N


@dataclass
class SimOutcome:
    """Simulation output: log, ink, counts, fault (None when the plan ran to its end)."""

    log: SimLog
    ink: InkRecorder
    steps: int
    wall_s: float
    cpu_s: float
    torque_violations: int
    torque_saturated_steps: int
    joint_limit_violations: int
    fault: Fault | None = None
    fault_detail: str = ""
    fault_t: float | None = None


class _Trace:
    """The per-step records of one run, preallocated for at most `n_max` steps."""

    def __init__(self, n_max: int, n_joints: int) -> None:
        self.rows: list[tuple[float, ...]] = []  # per step: tip (3), reference (3), normal force
        self.q = np.zeros((n_max, n_joints))
        self.tau = np.zeros((n_max, n_joints))
        self.f_ext = np.zeros((n_max, 2))
        self.f_push = np.zeros(n_max)
        self.saturated: list[int] = []  # steps whose command was clipped

    def record(
        self, i: int, p: list[float], pd: list[float], fn: float, q: np.ndarray, tau: np.ndarray
    ) -> None:
        """Step i: tip p and reference pd (paper m), normal force fn, joints q, applied tau."""
        self.rows.append((p[0], p[1], p[2], pd[0], pd[1], pd[2], fn))
        self.q[i] = q
        self.tau[i] = tau

    def disturbed(self, i: int, fx: float, fy: float, f_push: float) -> None:
        """Step i's disturbance force on the tip (drag + push) and the finger's force, N."""
        self.f_ext[i, 0], self.f_ext[i, 1] = fx, fy
        self.f_push[i] = f_push

    def log(self, steps: int, plan: WritingPlan, n_down: int) -> SimLog:
        """The log of the first `steps` steps; the plan's pen-down flags up to step `n_down`."""
        planned_down, regulated = np.zeros(steps, bool), np.zeros(steps, bool)
        saturated = np.zeros(steps, bool)
        planned_down[:n_down] = plan.pen_down[:n_down]
        regulated[:n_down] = plan.force_on[:n_down]
        saturated[self.saturated] = True
        rows = np.array(self.rows, float).reshape(steps, 7)
        return SimLog(
            t=np.arange(steps) * plan.dt,
            tip=rows[:, 0:3],
            ref=rows[:, 3:6],
            force=rows[:, 6],
            planned_down=planned_down,
            force_on=regulated,
            q=self.q[:steps],
            tau=self.tau[:steps],
            saturated=saturated,
            f_ext=self.f_ext[:steps],
            f_push=self.f_push[:steps],
        )


def simulate(
    robot: RobotModel,
    plan: WritingPlan,
    controller: ImpedanceController,
    q0: np.ndarray,
    *,
    contact: ContactParams | None = None,
    ink: InkRecorder | None = None,
    faults: FaultLimits | None = None,
    observer: Observer | None = None,
    observe_every: int = 10,
    disturbance: Disturbance | None = None,
) -> SimOutcome:
    """Run `plan` from rest at q0; stop with a retract on a fault (module docstring).

    The observer sees every `observe_every`-th step, and the steps where an ink trace begins
    and ends (so the first ink of a letter is streamed the millisecond the pen touches, and a
    trace's last points the millisecond it lifts: their messages' times span the trace).

    Deliberately one flat loop: it runs 1000 times per simulated second, and Python function
    calls and small NumPy operations (~0.5-1 µs each) are what it costs. Hence: the plan is
    turned into Python lists once; the state (q, q̇, q̈) lives in the controller's product
    vector and one product integrates it, [q; q̇] += G [q̇; q̈] with G = [[dt I, dt² I],
    [0, dt I]] (semi-implicit Euler); the fault monitor's cheap test runs on floats (its load
    ‖τ/τ_max‖² ≤ 1 means nothing can be clipped; NaN fails it), and a non-finite state is
    caught by the next step's command, which then fails that test.
    """
    ink = ink or InkRecorder()
    ctrl, model, pdata, dt, n = controller, robot.model, robot.data(), plan.dt, robot.nq
    monitor = FaultMonitor(faults or FaultLimits(), robot.limits.tau_max)
    n_plan = len(plan)
    n_max = n_plan + monitor.retract_steps(dt) + 2
    dist = None if disturbance is None else DisturbanceModel(disturbance, n_max)
    cp = contact or ContactParams()
    cp = cp if dist is None else dist.contact(cp)
    trace = _Trace(n_max, n)
    tau_max = robot.limits.tau_max.astype(float)
    neg_tau_max = -tau_max
    b_diag = np.diag(robot.viscous_damping)
    q, v, qdd = ctrl.q, ctrl.v, ctrl.a  # views into the controller's product vector
    qv, va = ctrl.qva[: 2 * n], ctrl.qva[n:]
    q[:], v[:], qdd[:] = np.asarray(q0, float), 0.0, 0.0
    G = np.block([[dt * np.eye(n), dt * dt * np.eye(n)], [np.zeros((n, n)), dt * np.eye(n)]])
    tau_plant = np.zeros(n)  # applied − joint friction + J_tipᵀ (contact + disturbance)
    f6 = np.zeros(6)  # tip force in paper axes (no moment)
    pos, vel, kk = plan.pos.tolist(), plan.vel.tolist(), [tuple(k) for k in plan.stiffness.tolist()]
    acc = np.zeros((n_plan, 6))
    acc[:, :3] = plan.acc
    down, force_on = plan.pen_down.tolist(), plan.force_on.tolist()
    k_retract = (float(plan.stiffness[0, 0]), 0.0, float(plan.stiffness[0, 0]))
    fault: FaultEvent | None = monitor.initial_fault(q, v)
    retract = Retract([], [], np.zeros((0, 6)))
    j, i_retract, n_end = 0, n_max, n_plan if fault is None else 0
    t0, c0 = time.perf_counter(), time.process_time()
    i, was_inking = 0, False
    while i < n_end:
        t = i * dt
        ctrl.sense(q, v)
        p, xd = ctrl.p, ctrl.xdot
        fx, fy, fn = contact_force(p[2], xd[0], xd[1], xd[2], cp)
        if fault is None:  # follow the plan
            pd, planned, fon, k_now = pos[i], down[i], force_on[i], kk[i]
            tau = ctrl.command(q, v, pd, vel[i], acc[i], k_now, fon, fn, dt)
            load = monitor.torque_load(tau.tolist())
            if not monitor.within(load, fn, p, pd, fon):
                if (fault := monitor.state_fault(q, v, t)) is not None:
                    break
                if (fault := monitor.diagnose(tau.tolist(), p, pd, fon, fn, t)) is not None:
                    retract, j = monitor.retract(p, dt), 0
                    n_end = i + len(retract)
        if fault is not None:  # lift the pen
            if (nan := monitor.state_fault(q, v, t)) is not None:
                fault = nan
                break
            if j == 0:
                i_retract = i
            pd, planned, fon, k_now = retract.pos[j], False, False, k_retract
            tau = ctrl.command(q, v, pd, retract.vel[j], retract.acc[j], k_now, False, fn, dt)
            j += 1
            if not math.isfinite(tau.dot(tau)):  # cannot even retract: gravity compensation only
                tau = ctrl.nle.copy()
            load = math.inf
        if load > 1.0 and bool((np.abs(tau) > tau_max).any()):
            np.clip(tau, neg_tau_max, tau_max, out=tau)
            trace.saturated.append(i)
        inking = ink.step(t, p[0] * 1e3, p[1] * 1e3, fn, planned)
        np.subtract(tau, b_diag.dot(v), out=tau_plant)  # − joint friction b q̇
        if dist is not None:
            dx, dy, f_push = dist.force(i, fn, p, pd)
            fx, fy = fx + dx, fy + dy
            trace.disturbed(i, dx, dy, f_push)
        if fn > 0.0 or fx != 0.0 or fy != 0.0:
            f6[0], f6[1], f6[2] = fx, fy, fn
            tau_plant += f6.dot(ctrl.J)  # + J_tipᵀ f (paper axes)
        qdd[:] = pin.aba(model, pdata, q, v, tau_plant)
        trace.record(i, p, pd, fn, q, tau)
        edge = inking != was_inking  # a trace begins or ends: show it now, not ≤ 10 ms later
        was_inking = inking
        if observer is not None and (i % observe_every == 0 or edge):
            tip_mm = (p[0] * 1e3, p[1] * 1e3, p[2] * 1e3)
            view = StepView(
                t, q.copy(), v.copy(), tau.copy(), tip_mm, fn, inking, planned, ink, k_now
            )
            if observer(view) and fault is None:
                fault = FaultEvent(Fault.ABORTED, "stopped on request", t)
                retract, j = monitor.retract(p, dt), 0
                n_end = i + 1 + len(retract)
        qv += G.dot(va)  # q̇ += dt q̈; q += dt q̇
        i += 1
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    log = trace.log(i, plan, min(i, i_retract, n_plan))
    return SimOutcome(
        log=log,
        ink=ink,
        steps=i,
        wall_s=wall,
        cpu_s=cpu,
        torque_violations=int(np.count_nonzero((np.abs(log.tau) > tau_max).any(axis=1))),
        torque_saturated_steps=len(trace.saturated),
        joint_limit_violations=ctrl.guard.violations * ctrl.guard.gains.check_every,
        fault=None if fault is None else fault.fault,
        fault_detail="" if fault is None else fault.detail,
        fault_t=None if fault is None else fault.t,
    )

"""Fixed-step simulation of the arm writing: forward dynamics, contact, ink, faults.

Every 1 ms step: the controller senses (q, q̇); the contact law gives the tip wrench from the
tip's height and velocity; the controller computes τ, which is saturated at the URDF effort
limits *before* it is applied; then q̈ = ABA(q, q̇, τ + J_tipᵀ f_contact − b q̇) and
semi-implicit Euler: q̇ ← q̇ + dt q̈, q ← q + dt q̇. The contact Jacobian is the controller's
(same q, same model): the plant and the controller have separate Pinocchio Data.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import pinocchio as pin

from services.controller.contact import ContactParams, contact_force
from services.controller.faults import Fault, FaultLimits, retract_reference
from services.controller.impedance import ImpedanceController
from services.controller.ink import InkRecorder
from services.controller.limits import saturate
from services.controller.robot_model import RobotModel
from services.controller.writing_plan import WritingPlan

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


@dataclass
class SimLog:
    """Per-step records (preallocated, trimmed to the steps actually run)."""

    t: np.ndarray
    tip: np.ndarray  # (n, 3) paper frame, m
    ref: np.ndarray  # (n, 3) reference actually commanded, paper frame, m
    force: np.ndarray  # (n,) normal contact force, N
    planned_down: np.ndarray  # (n,) bool: the plan puts the pen on the sheet
    force_on: np.ndarray  # (n,) bool: the normal force was being regulated
    q: np.ndarray  # (n, 7)
    tau: np.ndarray  # (n, 7) applied
    saturated: np.ndarray  # (n,) bool: the command had to be clipped

    def trim(self, n: int) -> SimLog:
        return SimLog(*(getattr(self, f)[:n] for f in self.__dataclass_fields__))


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


def _finite(x: np.ndarray) -> bool:
    """True if every entry of x is finite (one dot product, NaN/inf propagate)."""
    return math.isfinite(float(np.dot(x, x)))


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
) -> SimOutcome:
    """Run `plan` from rest at q0; stop with a retract on a fault (module docstring).

    Deliberately one flat loop: it runs 1000 times per simulated second, and Python function
    calls and small NumPy temporaries are what it costs.
    """
    cp = contact or ContactParams()
    fl = faults or FaultLimits()
    ink = ink or InkRecorder()
    model, pdata, dt = robot.model, robot.data(), plan.dt
    tau_max, b = robot.limits.tau_max.tolist(), robot.viscous_damping
    n_plan = len(plan)
    n_max = n_plan + int(round((fl.retract_s + fl.settle_s) / dt)) + 2
    log = SimLog(
        t=np.arange(n_max) * dt,
        tip=np.zeros((n_max, 3)),
        ref=np.zeros((n_max, 3)),
        force=np.zeros(n_max),
        planned_down=np.zeros(n_max, bool),
        force_on=np.zeros(n_max, bool),
        q=np.zeros((n_max, 7)),
        tau=np.zeros((n_max, 7)),
        saturated=np.zeros(n_max, bool),
    )
    q = np.asarray(q0, float).copy()
    v = np.zeros(robot.nq)
    tau_app = np.zeros(robot.nq)  # saturated command, what the motors apply
    tau_plant = np.zeros(robot.nq)  # + contact − joint friction
    buf = np.zeros(robot.nq)
    f_paper = np.zeros(3)
    pos, vel, acc, kk = plan.pos, plan.vel, plan.acc, plan.stiffness
    down, force_on = plan.pen_down.tolist(), plan.force_on.tolist()
    k_retract = np.array([plan.stiffness[0, 0], 0.0, plan.stiffness[0, 0]])
    max_down_m, max_err_m = fl.max_error_down_mm * 1e-3, fl.max_error_mm * 1e-3
    fault: Fault | None = None
    detail, fault_t, j, n_end = "", None, 0, n_plan
    n_sat = 0
    r_pos = r_vel = r_acc = pos
    t0, c0 = time.perf_counter(), time.process_time()
    i = 0
    if not (_finite(q) and _finite(v)):
        fault, detail, fault_t, n_end = Fault.NAN_STATE, "the initial state is not finite", 0.0, 0
    while i < n_end:
        t = i * dt
        controller.sense(q, v)
        p, xd = controller.p, controller.xdot
        fx, fy, fn = contact_force(p[2], xd[0], xd[1], xd[2], cp)
        if fault is None:
            pd, planned, fon = pos[i], down[i], force_on[i]
            tau = controller.command(q, v, pd, vel[i], acc[i], kk[i], fon, fn, dt).tolist()
            code, detail = _check(tau, p, pd.tolist(), fon, fn, fl, max_down_m, max_err_m)
            if code is not None:
                fault, fault_t = code, t
                r_pos, r_vel, r_acc = retract_reference(np.array(p), fl, dt)
                j, n_end = 0, i + len(r_pos)
        if fault is not None:
            pd, planned, fon = r_pos[j], False, False
            tau = controller.command(q, v, pd, r_vel[j], r_acc[j], k_retract, False, fn, dt)
            tau = tau.tolist()
            j += 1
            if not math.isfinite(sum(tau)):  # cannot even retract: gravity compensation only
                tau = controller.data.nle.tolist()
        applied, sat = saturate(tau, tau_max)
        n_sat += sat
        inking = ink.step(t, p[0] * 1e3, p[1] * 1e3, fn, planned)
        tau_app[:] = applied
        np.subtract(tau_app, np.multiply(b, v, out=buf), out=tau_plant)  # − joint friction
        if fn > 0.0:
            f_paper[0], f_paper[1], f_paper[2] = fx, fy, fn
            tau_plant += np.dot(f_paper, controller.J[:3])  # + J_tipᵀ f_contact (paper axes)
        a = pin.aba(model, pdata, q, v, tau_plant)
        if not _finite(a):  # with q, q̇ finite so far, a finite a keeps them finite
            fault, detail, fault_t = Fault.NAN_STATE, "the simulated dynamics became non-finite", t
            break
        log.tip[i] = p
        log.ref[i] = pd
        log.force[i] = fn
        log.planned_down[i] = planned
        log.force_on[i] = fon
        log.q[i] = q
        log.tau[i] = tau_app
        log.saturated[i] = sat
        if observer is not None and i % observe_every == 0:
            view = StepView(
                t,
                q.copy(),
                v.copy(),
                tau_app.copy(),
                (p[0] * 1e3, p[1] * 1e3, p[2] * 1e3),
                fn,
                inking,
                planned,
                ink,
            )
            if observer(view) and fault is None:
                fault, detail, fault_t = Fault.ABORTED, "stopped on request", t
                r_pos, r_vel, r_acc = retract_reference(np.array(p), fl, dt)
                j, n_end = 0, i + 1 + len(r_pos)
        v += dt * a
        q += dt * v
        i += 1
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    log = log.trim(i)
    n_viol = int(np.count_nonzero((np.abs(log.tau) > robot.limits.tau_max).any(axis=1)))
    return SimOutcome(
        log=log,
        ink=ink,
        steps=i,
        wall_s=wall,
        cpu_s=cpu,
        torque_violations=n_viol,
        torque_saturated_steps=n_sat,
        joint_limit_violations=controller.guard.violations * controller.guard.gains.check_every,
        fault=fault,
        fault_detail=detail,
        fault_t=fault_t,
    )


def _check(
    tau: list[float],
    p: list[float],
    pd: list[float],
    writing: bool,
    fn: float,
    fl: FaultLimits,
    max_down_m: float,
    max_err_m: float,
) -> tuple[Fault | None, str]:
    """Fault code (or None) for this step's command, force and tracking error."""
    if not math.isfinite(sum(tau)):
        return Fault.NAN_COMMAND, "the commanded torque is not finite (bad reference?)"
    if fn > fl.max_force_n:
        return Fault.EXCESSIVE_FORCE, f"contact force {fn:.2f} N > {fl.max_force_n} N"
    ex, ey, ez = pd[0] - p[0], pd[1] - p[1], pd[2] - p[2]
    if writing and ex * ex + ey * ey > max_down_m * max_down_m:
        return Fault.TRACKING_ERROR, (
            f"in-plane tracking error {math.hypot(ex, ey) * 1e3:.2f} mm "
            f"> {fl.max_error_down_mm} mm while writing"
        )
    if ex * ex + ey * ey + ez * ez > max_err_m * max_err_m:
        return Fault.TRACKING_ERROR, (
            f"tracking error {math.sqrt(ex * ex + ey * ey + ez * ez) * 1e3:.1f} mm "
            f"> {fl.max_error_mm} mm"
        )
    return None, ""

"""Fixed-step simulation of the arm writing: forward dynamics, contact, ink, faults.

Every 1 ms step: the controller senses (q, q̇); the contact law gives the tip wrench from the
tip's height and velocity; the controller computes τ, which is saturated at the URDF effort
limits *before* it is applied; then q̈ = ABA(q, q̇, τ + J_tipᵀ (f_contact + f_ext) − b q̇) and
semi-implicit Euler: q̇ ← q̇ + dt q̈, q ← q + dt q̇. The contact Jacobian is the controller's
(same q, same model): the plant and the controller have separate Pinocchio Data. f_ext is an
optional `Disturbance` (paper drag, a push; off unless given), and the sheet's friction may
differ from the controller's feed-forward (disturbance.py).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, replace

import numpy as np
import pinocchio as pin

from quill_services.controller.contact import ContactParams, contact_force
from quill_services.controller.disturbance import Disturbance
from quill_services.controller.faults import Fault, FaultLimits, retract_reference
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
    f_ext: np.ndarray  # (n, 2) in-plane disturbance force on the tip (drag + push), N
    f_push: np.ndarray  # (n,) force of the pushing finger, N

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
    return math.isfinite(x.dot(x))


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

    Deliberately one flat loop: it runs 1000 times per simulated second, and Python function
    calls and small NumPy operations (~0.5-1 µs each) are what it costs. Hence: the plan is
    turned into Python lists once; the state (q, q̇, q̈) lives in the controller's product
    vector and one product integrates it, [q; q̇] += G [q̇; q̈] with G = [[dt I, dt² I],
    [0, dt I]] (semi-implicit Euler); the saturation test is ‖τ/τ_max‖² ≤ 1 on floats (nothing
    can be clipped then; NaN fails it), and a non-finite state is caught by the next step's
    command, which then fails that test.
    """
    cp = contact or ContactParams()
    fl = faults or FaultLimits()
    ink = ink or InkRecorder()
    ctrl = controller
    model, pdata, dt, n = robot.model, robot.data(), plan.dt, robot.nq
    tau_max = robot.limits.tau_max.astype(float)
    neg_tau_max = -tau_max
    w0, w1, w2, w3, w4, w5, w6 = (1.0 / tau_max**2).tolist()  # ‖τ/τ_max‖² weights (7 joints)
    b_diag = np.diag(robot.viscous_damping)
    n_plan = len(plan)
    n_max = n_plan + int(round((fl.retract_s + fl.settle_s) / dt)) + 2
    rec: list[tuple[float, ...]] = []  # per step: tip (3), reference (3), normal force
    log_q, log_tau = np.zeros((n_max, n)), np.zeros((n_max, n))
    f_ext, f_push = np.zeros((n_max, 2)), np.zeros(n_max)
    sat_steps: list[int] = []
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
    max_down2 = (fl.max_error_down_mm * 1e-3) ** 2
    max_err2 = (fl.max_error_mm * 1e-3) ** 2
    max_force = fl.max_force_n
    dist = disturbance
    if dist is not None and dist.friction is not None:
        cp = replace(cp, friction=dist.friction)  # the sheet's true μ
    if dist is not None:
        drag_x, drag_y = dist.drag_rows(n_max)
        push_i0, push_i1 = dist.push_i0, dist.push_i0 + len(dist.push_travel)
        push_s, (push_nx, push_ny), push_k = dist.push_travel.tolist(), dist.push_dir, dist.push_k
    fault: Fault | None = None
    detail, fault_t, j, n_end, i_retract = "", None, 0, n_plan, n_max
    r_pos, r_vel, r_acc = pos, vel, acc
    inf = math.inf
    t0, c0 = time.perf_counter(), time.process_time()
    i = 0
    if not (_finite(q) and _finite(v)):
        fault, detail, fault_t, n_end = Fault.NAN_STATE, "the initial state is not finite", 0.0, 0
    while i < n_end:
        t = i * dt
        ctrl.sense(q, v)
        p, xd = ctrl.p, ctrl.xdot
        fx, fy, fn = contact_force(p[2], xd[0], xd[1], xd[2], cp)
        if fault is None:
            pd, planned, fon = pos[i], down[i], force_on[i]
            tau = ctrl.command(q, v, pd, vel[i], acc[i], kk[i], fon, fn, dt)
            t0_, t1_, t2_, t3_, t4_, t5_, t6_ = tau.tolist()
            s2 = (
                w0 * t0_ * t0_
                + w1 * t1_ * t1_
                + w2 * t2_ * t2_
                + w3 * t3_ * t3_
                + w4 * t4_ * t4_
                + w5 * t5_ * t5_
                + w6 * t6_ * t6_
            )
            ex, ey, ez = pd[0] - p[0], pd[1] - p[1], pd[2] - p[2]
            e2 = ex * ex + ey * ey
            if not (
                s2 < inf
                and fn <= max_force
                and e2 + ez * ez <= max_err2
                and not (fon and e2 > max_down2)
            ):
                if not (_finite(q) and _finite(v)):
                    fault, detail = Fault.NAN_STATE, "the simulated dynamics became non-finite"
                    fault_t = t
                    break
                code, detail = _check(tau.tolist(), p, pd, fon, fn, fl, max_down2, max_err2)
                if code is not None:
                    fault, fault_t = code, t
                    r_pos, r_vel, r_acc = _retract_rows(p, fl, dt)
                    j, n_end = 0, i + len(r_pos)
        if fault is not None:
            if not (_finite(q) and _finite(v)):
                fault, detail = Fault.NAN_STATE, "the simulated dynamics became non-finite"
                fault_t = t
                break
            if j == 0:
                i_retract = i
            pd, planned, fon = r_pos[j], False, False
            tau = ctrl.command(q, v, pd, r_vel[j], r_acc[j], k_retract, False, fn, dt)
            j += 1
            if not _finite(tau):  # cannot even retract: gravity compensation only
                tau = ctrl.nle.copy()
            s2 = inf
        if s2 > 1.0 and bool((np.abs(tau) > tau_max).any()):
            np.clip(tau, neg_tau_max, tau_max, out=tau)
            sat_steps.append(i)
        inking = ink.step(t, p[0] * 1e3, p[1] * 1e3, fn, planned)
        np.subtract(tau, b_diag.dot(v), out=tau_plant)  # − joint friction b q̇
        if dist is not None:
            dx = dy = 0.0
            if fn > 0.0:  # paper drag acts while the pen touches the sheet
                dx, dy = fn * drag_x[i], fn * drag_y[i]
            if push_i0 <= i < push_i1:  # finger: k_h (s − e_n)⁺ along n
                e_n = (p[0] - pd[0]) * push_nx + (p[1] - pd[1]) * push_ny
                fp = push_k * (push_s[i - push_i0] - e_n)
                if fp > 0.0:
                    dx, dy = dx + fp * push_nx, dy + fp * push_ny
                    f_push[i] = fp
            fx, fy = fx + dx, fy + dy
            f_ext[i, 0], f_ext[i, 1] = dx, dy
        if fn > 0.0 or fx != 0.0 or fy != 0.0:
            f6[0], f6[1], f6[2] = fx, fy, fn
            tau_plant += f6.dot(ctrl.J)  # + J_tipᵀ f (paper axes)
        qdd[:] = pin.aba(model, pdata, q, v, tau_plant)
        rec.append((p[0], p[1], p[2], pd[0], pd[1], pd[2], fn))
        log_q[i] = q
        log_tau[i] = tau
        if observer is not None and i % observe_every == 0:
            view = StepView(
                t,
                q.copy(),
                v.copy(),
                tau.copy(),
                (p[0] * 1e3, p[1] * 1e3, p[2] * 1e3),
                fn,
                inking,
                planned,
                ink,
            )
            if observer(view) and fault is None:
                fault, detail, fault_t = Fault.ABORTED, "stopped on request", t
                r_pos, r_vel, r_acc = _retract_rows(p, fl, dt)
                j, n_end = 0, i + 1 + len(r_pos)
        qv += G.dot(va)  # q̇ += dt q̈; q += dt q̇
        i += 1
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    n_down = min(i, i_retract, n_plan)
    planned_down, regulated, saturated = np.zeros(i, bool), np.zeros(i, bool), np.zeros(i, bool)
    planned_down[:n_down] = plan.pen_down[:n_down]
    regulated[:n_down] = plan.force_on[:n_down]
    saturated[sat_steps] = True
    rows = np.array(rec, float).reshape(i, 7)
    log = SimLog(
        t=np.arange(i) * dt,
        tip=rows[:, 0:3],
        ref=rows[:, 3:6],
        force=rows[:, 6],
        planned_down=planned_down,
        force_on=regulated,
        q=log_q[:i],
        tau=log_tau[:i],
        saturated=saturated,
        f_ext=f_ext[:i],
        f_push=f_push[:i],
    )
    n_viol = int(np.count_nonzero((np.abs(log.tau) > tau_max).any(axis=1)))
    return SimOutcome(
        log=log,
        ink=ink,
        steps=i,
        wall_s=wall,
        cpu_s=cpu,
        torque_violations=n_viol,
        torque_saturated_steps=len(sat_steps),
        joint_limit_violations=ctrl.guard.violations * ctrl.guard.gains.check_every,
        fault=fault,
        fault_detail=detail,
        fault_t=fault_t,
    )


def _retract_rows(p: list[float], fl: FaultLimits, dt: float) -> tuple[list, list, np.ndarray]:
    """The retract reference as the loop reads it: pos, vel as lists; acc as (n, 6) rows."""
    r_pos, r_vel, r_acc = retract_reference(np.array(p), fl, dt)
    acc6 = np.zeros((len(r_acc), 6))
    acc6[:, :3] = r_acc
    return r_pos.tolist(), r_vel.tolist(), acc6


def _check(
    tau: list[float],
    p: list[float],
    pd: list[float],
    writing: bool,
    fn: float,
    fl: FaultLimits,
    max_down2: float,
    max_err2: float,
) -> tuple[Fault | None, str]:
    """Fault code (or None) for this step's command, force and tracking error."""
    if not math.isfinite(sum(tau)):
        return Fault.NAN_COMMAND, "the commanded torque is not finite (bad reference?)"
    if fn > fl.max_force_n:
        return Fault.EXCESSIVE_FORCE, f"contact force {fn:.2f} N > {fl.max_force_n} N"
    ex, ey, ez = pd[0] - p[0], pd[1] - p[1], pd[2] - p[2]
    if writing and ex * ex + ey * ey > max_down2:
        return Fault.TRACKING_ERROR, (
            f"in-plane tracking error {math.hypot(ex, ey) * 1e3:.2f} mm "
            f"> {fl.max_error_down_mm} mm while writing"
        )
    if ex * ex + ey * ey + ez * ez > max_err2:
        return Fault.TRACKING_ERROR, (
            f"tracking error {math.sqrt(ex * ex + ey * ey + ez * ez) * 1e3:.1f} mm "
            f"> {fl.max_error_mm} mm"
        )
    return None, ""

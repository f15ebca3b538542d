"""`FaultMonitor`: the per-step checks of a write against its `FaultLimits`, and the retract.

Checked every 1 ms step, in two tiers so that an ordinary step costs a few float operations:
`within` holds on every step where nothing is wrong (commanded torque finite, normal force at
most `max_force_n`, 3-D tracking error at most `max_error_mm`, in-plane error at most
`max_error_down_mm` while the force is regulated); only when it fails does `diagnose` name the
fault (`nan_command`, `excessive_force`, `tracking_error`, in that order of precedence).
`state_fault` catches a non-finite arm state (`nan_state`: nothing can be commanded then, the
simulation stops at once); every other fault is followed by `retract`, the pen lifted under
control (faults.retract_reference).

Torque saturation is not a fault: the monitor gives the load ‖τ/τ_max‖² (`torque_load`), and a
load above 1 tells the loop to clip the command at the URDF effort limits.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from quill_services.controller.faults import Fault, FaultLimits, retract_reference

N_JOINTS = 7  # `torque_load` is unrolled for the 7-joint arm (it runs 1000 times a second)


@dataclass(frozen=True)
class FaultEvent:
    """A fault raised at simulated time `t` s: its code and one line saying what happened."""

    fault: Fault
    detail: str
    t: float


@dataclass(frozen=True)
class Retract:
    """The retract reference as the loop reads it: pos, vel rows as lists, acc as (n, 6) rows."""

    pos: list[list[float]]
    vel: list[list[float]]
    acc: np.ndarray

    def __len__(self) -> int:
        return len(self.pos)


def state_finite(q: np.ndarray, v: np.ndarray) -> bool:
    """True if every joint position and velocity is finite (NaN/inf propagate through a dot)."""
    return math.isfinite(q.dot(q)) and math.isfinite(v.dot(v))


class FaultMonitor:
    """Checks each step's command, contact force and tracking error against `limits`."""

    def __init__(self, limits: FaultLimits, tau_max: np.ndarray) -> None:
        tau_max = np.asarray(tau_max, float)
        if tau_max.shape != (N_JOINTS,):
            raise ValueError(f"the fault monitor is for {N_JOINTS} joints, got {tau_max.shape}")
        self.limits = limits
        self._w = tuple((1.0 / tau_max**2).tolist())
        self._max_force = limits.max_force_n
        self._max_err2 = (limits.max_error_mm * 1e-3) ** 2
        self._max_down2 = (limits.max_error_down_mm * 1e-3) ** 2

    def retract_steps(self, dt: float) -> int:
        """How many steps a retract (lift and settle) takes at step `dt` s."""
        return int(round((self.limits.retract_s + self.limits.settle_s) / dt))

    def torque_load(self, tau: list[float]) -> float:
        """‖τ/τ_max‖²: at most 1 means nothing needs clipping; inf or NaN if τ is not finite."""
        w0, w1, w2, w3, w4, w5, w6 = self._w
        t0, t1, t2, t3, t4, t5, t6 = tau
        return (
            w0 * t0 * t0
            + w1 * t1 * t1
            + w2 * t2 * t2
            + w3 * t3 * t3
            + w4 * t4 * t4
            + w5 * t5 * t5
            + w6 * t6 * t6
        )

    def within(
        self, load: float, fn: float, p: list[float], pd: list[float], regulating: bool
    ) -> bool:
        """True if this step breaks no limit (`load` from `torque_load`; p, pd tip and
        reference in paper m; `regulating`: the normal force is being regulated)."""
        ex, ey, ez = pd[0] - p[0], pd[1] - p[1], pd[2] - p[2]
        e2 = ex * ex + ey * ey
        return (
            load < math.inf
            and fn <= self._max_force
            and e2 + ez * ez <= self._max_err2
            and not (regulating and e2 > self._max_down2)
        )

    def diagnose(
        self,
        tau: list[float],
        p: list[float],
        pd: list[float],
        regulating: bool,
        fn: float,
        t: float,
    ) -> FaultEvent | None:
        """The fault of a step that `within` refused, or None if no limit is actually broken."""
        fl = self.limits
        if not math.isfinite(sum(tau)):
            return FaultEvent(
                Fault.NAN_COMMAND, "the commanded torque is not finite (bad reference?)", t
            )
        if fn > fl.max_force_n:
            return FaultEvent(
                Fault.EXCESSIVE_FORCE, f"contact force {fn:.2f} N > {fl.max_force_n} N", t
            )
        ex, ey, ez = pd[0] - p[0], pd[1] - p[1], pd[2] - p[2]
        if regulating and ex * ex + ey * ey > self._max_down2:
            return FaultEvent(
                Fault.TRACKING_ERROR,
                f"in-plane tracking error {math.hypot(ex, ey) * 1e3:.2f} mm "
                f"> {fl.max_error_down_mm} mm while writing",
                t,
            )
        if ex * ex + ey * ey + ez * ez > self._max_err2:
            return FaultEvent(
                Fault.TRACKING_ERROR,
                f"tracking error {math.sqrt(ex * ex + ey * ey + ez * ez) * 1e3:.1f} mm "
                f"> {fl.max_error_mm} mm",
                t,
            )
        return None

    @staticmethod
    def initial_fault(q: np.ndarray, v: np.ndarray) -> FaultEvent | None:
        """`nan_state` if the state the write starts from is not finite, else None."""
        if state_finite(q, v):
            return None
        return FaultEvent(Fault.NAN_STATE, "the initial state is not finite", 0.0)

    @staticmethod
    def state_fault(q: np.ndarray, v: np.ndarray, t: float) -> FaultEvent | None:
        """`nan_state` if the simulated state became non-finite by time `t`, else None."""
        if state_finite(q, v):
            return None
        return FaultEvent(Fault.NAN_STATE, "the simulated dynamics became non-finite", t)

    def retract(self, p: list[float], dt: float) -> Retract:
        """Lift the pen from the tip position `p` (paper m): hold x, y, raise z, settle."""
        pos, vel, acc = retract_reference(np.array(p), self.limits, dt)
        acc6 = np.zeros((len(acc), 6))
        acc6[:, :3] = acc
        return Retract(pos.tolist(), vel.tolist(), acc6)

"""Joint limits: torque saturation, position-limit barrier, velocity-limit brake.

Saturation happens before a torque is applied, so an applied torque never exceeds
`tau_max`; a step whose commanded torque had to be clipped counts as saturated.
The barrier and brake are switched on by `LimitGuard`, which looks at (q, q̇) every
`check_every` steps and arms them when a joint is within twice the margin band or above
`v_fraction`·v_max minus a safety step; while armed they are evaluated every step.
"""

from __future__ import annotations

from dataclasses import dataclass
from operator import gt, lt

import numpy as np


@dataclass(frozen=True)
class JointLimits:
    """Per-joint bounds from the URDF: position (rad), velocity (rad/s), effort (N·m)."""

    q_min: np.ndarray
    q_max: np.ndarray
    v_max: np.ndarray
    tau_max: np.ndarray

    def position_margin(self, q: np.ndarray) -> float:
        """min_i distance (rad) of q_i to its nearest position limit (< 0: outside)."""
        return float(np.min(np.minimum(q - self.q_min, self.q_max - q)))

    def within(self, q: np.ndarray, margin: float = 0.0) -> bool:
        """True if q_min + margin <= q <= q_max - margin for every joint."""
        return self.position_margin(q) >= margin


@dataclass(frozen=True)
class LimitGains:
    """Barrier near position limits and brake near velocity limits."""

    q_margin: float = 0.08  # rad: the barrier acts inside this band
    k_barrier: float = 200.0  # N·m/rad inside the band
    v_fraction: float = 0.8  # brake beyond this share of v_max
    k_brake: float = 5.0  # N·m·s/rad beyond it
    check_every: int = 5  # steps between guard checks


def limit_torque(q: np.ndarray, v: np.ndarray, lim: JointLimits, gains: LimitGains) -> np.ndarray:
    """τ_lim = k_b·(push out of the margin band) − k_v·(excess speed beyond v_fraction·v_max)."""
    lo = lim.q_min + gains.q_margin - q
    hi = q - (lim.q_max - gains.q_margin)
    tau = gains.k_barrier * (np.maximum(lo, 0.0) - np.maximum(hi, 0.0))
    v_cap = gains.v_fraction * lim.v_max
    excess = np.maximum(np.abs(v) - v_cap, 0.0)
    return tau - gains.k_brake * np.sign(v) * excess


class LimitGuard:
    """Arms `limit_torque` near the limits; counts the checks that saw a limit exceeded."""

    def __init__(self, lim: JointLimits, gains: LimitGains) -> None:
        self.lim, self.gains = lim, gains
        self.active = False
        self.violations = 0  # guard checks that found q or q̇ outside its limit
        self._lo = (lim.q_min + 2.0 * gains.q_margin).tolist()
        self._hi = (lim.q_max - 2.0 * gains.q_margin).tolist()
        self._v_arm = (0.7 * gains.v_fraction * lim.v_max).tolist()
        self._v_neg = [-x for x in self._v_arm]

    def update(self, step: int, q: np.ndarray, v: np.ndarray) -> None:
        """Every `check_every` steps: arm/disarm, count violations (Python floats: 7 joints)."""
        if step % self.gains.check_every:
            return
        ql, vl = q.tolist(), v.tolist()
        self.active = (
            any(map(lt, ql, self._lo))
            or any(map(gt, ql, self._hi))
            or any(map(gt, vl, self._v_arm))
            or any(map(lt, vl, self._v_neg))
        )
        lim = self.lim
        if self.active and not (lim.within(q) and bool((np.abs(v) <= lim.v_max).all())):
            self.violations += 1

    def torque(self, q: np.ndarray, v: np.ndarray) -> np.ndarray:
        return limit_torque(q, v, self.lim, self.gains)


def saturate(tau: list[float], tau_max: list[float]) -> tuple[list[float], bool]:
    """(clip(τ, −τ_max, τ_max), whether any component had to be clipped), on Python floats.

    NaN components come out as NaN (callers check finiteness before applying).
    """
    out = [
        t if -m <= t <= m else (m if t > m else (-m if t < -m else t))
        for t, m in zip(tau, tau_max, strict=True)
    ]
    return out, out != tau and not any(t != t for t in tau)

"""Fault codes, the thresholds that raise them, and the retract motion that follows.

On a fault during motion the pen is lifted under control (hold x, y; raise z to `lift_m` along
the normal with the pen-up impedance) and the write ends with the code. `nan_state` is the
exception: with a non-finite state nothing can be commanded, so the simulation stops at once.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import StrEnum

import numpy as np


class Fault(StrEnum):
    """Stable fault codes carried in WriteResult.fault."""

    PLANE_UNREACHABLE = "plane_unreachable"
    UNREACHABLE = "unreachable"  # the plan leaves the sheet or the arm's workspace
    BAD_REQUEST = "bad_request"
    TOO_LONG = "too_long"  # the motion would exceed PlanParams.max_duration_s (not sampled)
    TOO_LARGE = "too_large"  # the letter has more points than the message limits allow
    NAN_COMMAND = "nan_command"
    NAN_STATE = "nan_state"
    EXCESSIVE_FORCE = "excessive_force"
    TRACKING_ERROR = "tracking_error"
    ABORTED = "aborted"  # stopped on request (service shutting down)
    CANCELLED = "cancelled"  # stopped by a CancelRequest (quill/controller/cancel)


# Faults that refuse a request before anything moved (the service answers an ErrorReply).
REFUSALS = frozenset({Fault.BAD_REQUEST, Fault.TOO_LONG, Fault.TOO_LARGE})


@dataclass(frozen=True)
class FaultLimits:
    """Thresholds checked every step, and the retract timing."""

    max_force_n: float = 10.0  # normal contact force
    max_error_down_mm: float = 5.0  # in-plane tracking error while the pen is down
    max_error_mm: float = 30.0  # 3-D tracking error at any time
    lift_m: float = 0.02
    retract_s: float = 0.4
    settle_s: float = 0.3


def retract_reference(
    tip_paper_m: np.ndarray, limits: FaultLimits, dt: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(pos, vel, acc) rows: hold x, y at the tip; z min-jerk from the tip to lift_m; hold."""
    n_move = max(int(round(limits.retract_s / dt)), 1)
    n_hold = max(int(round(limits.settle_s / dt)), 1)
    z0 = float(tip_paper_m[2])
    dz = limits.lift_m - z0
    T = n_move * dt
    s = np.arange(n_move) / n_move
    pos = np.repeat(np.asarray(tip_paper_m, float)[None, :], n_move + n_hold, 0)
    vel = np.zeros_like(pos)
    acc = np.zeros_like(pos)
    pos[:n_move, 2] = z0 + dz * (10 * s**3 - 15 * s**4 + 6 * s**5)
    pos[n_move:, 2] = limits.lift_m
    vel[:n_move, 2] = dz * (30 * s**2 - 60 * s**3 + 30 * s**4) / T
    acc[:n_move, 2] = dz * (60 * s - 180 * s**2 + 120 * s**3) / T**2
    return pos, vel, acc

"""Disturbances and model mismatch for robustness runs (off unless asked for).

- Friction mismatch: the sheet's true μ differs from the μ̂ the controller's feed-forward
  assumes (`ImpedanceGains.friction_ff`): a force (μ − μ̂) f_n against the motion is left over.
- Paper drag: a band-limited random in-plane force while the pen touches the sheet,
  f_drag(t) = f_n(t) ν(t), with ν a 2-D Gaussian process (white noise through a 2nd-order
  Butterworth low-pass at `drag_hz`, scaled to `drag_rms` per axis: a ripple of the friction
  coefficient), seeded.
- Push: a finger of stiffness k_h presses the pen sideways for `push_s`,
  f_push = k_h (s(t) − e_n)⁺ n̂, with n̂ the path normal at the onset (random sign),
  e_n = (x − x_d)·n̂ the tip's deviation along it and s(t) the finger's travel, a raised-cosine
  plateau of height push_n / k_h: a rigid pen would feel push_n, a compliant one gives way and
  feels less. The onset is drawn among the writing samples of one kind of part
  (variance_parts.py; compliant by default) where the pen moves at ≥ `push_min_speed`.

`realize` draws one `Disturbance` for a plan (seeded); `DisturbanceModel` is what the simulation
loop calls each step for the force it puts on the tip.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Literal

import numpy as np
from scipy.signal import butter, sosfilt

from quill_services.controller import variance_parts
from quill_services.controller.contact import ContactParams
from quill_services.controller.writing_plan import WritingPlan

PushPart = Literal["compliant", "stiff", "any"]


@dataclass(frozen=True)
class DisturbanceParams:
    """What to disturb and how much; the defaults disturb nothing."""

    friction: float | None = None  # true μ of the sheet (None: ContactParams.friction)
    drag_rms: float = 0.0  # RMS per axis of ν = drag force / normal force
    drag_hz: float = 2.0  # low-pass corner of the drag ripple
    push_n: float = 0.0  # finger force on a rigid pen, N (0: no push)
    push_s: float = 0.10  # duration of the push
    push_ramp_s: float = 0.03  # raised-cosine rise and fall within push_s
    push_k: float = 2000.0  # N/m, finger stiffness k_h
    push_part: PushPart = "compliant"
    push_min_speed: float = 0.02  # m/s at the onset (the path normal must be defined)
    seed: int = 0

    @property
    def active(self) -> bool:
        return self.friction is not None or self.drag_rms > 0.0 or self.push_n > 0.0

    @classmethod
    def bench_drag(cls, seed: int = 0) -> DisturbanceParams:
        """Robustness bench, ink run: sheet μ 0.25 vs μ̂ 0.15, a 5 % drag ripple below 2 Hz."""
        return cls(friction=0.25, drag_rms=0.05, drag_hz=2.0, seed=seed)

    @classmethod
    def bench_push(cls, seed: int = 0) -> DisturbanceParams:
        """Robustness bench, push run: a 3 N, 100 ms finger push in a compliant part."""
        return cls(push_n=3.0, seed=seed)


@dataclass(frozen=True)
class Disturbance:
    """One realization for one plan: drag ripple per step, the push window and direction."""

    friction: float | None
    drag: np.ndarray  # (n, 2) ν per plan step
    push_i0: int  # first step of the push (len(plan) if none)
    push_travel: np.ndarray  # (m,) finger travel s per push step, m (empty if none)
    push_dir: tuple[float, float]  # n̂, paper axes
    push_k: float

    @property
    def push_t(self) -> tuple[float, float] | None:
        """(start, end) of the push in plan steps, or None."""
        if len(self.push_travel) == 0:
            return None
        return self.push_i0, self.push_i0 + len(self.push_travel)

    def drag_rows(self, n: int) -> tuple[list[float], list[float]]:
        """ν_x, ν_y for steps 0..n−1 as lists (zeros past the plan)."""
        d = np.zeros((n, 2))
        m = min(n, len(self.drag))
        d[:m] = self.drag[:m]
        return d[:, 0].tolist(), d[:, 1].tolist()


class DisturbanceModel:
    """The in-plane force a `Disturbance` puts on the pen tip, step by step, for `n_steps` steps.

    `force(i, fn, p, pd)` at step i, for normal force fn N and tip / reference positions p, pd
    (paper m): paper drag fn ν_i while the pen touches the sheet (fn > 0), plus, during the push,
    the finger's k_h (s_i − e_n)⁺ n̂ with e_n = (p − pd)·n̂. Steps past the plan have no drag.
    """

    def __init__(self, disturbance: Disturbance, n_steps: int) -> None:
        self.disturbance = disturbance
        self._drag_x, self._drag_y = disturbance.drag_rows(n_steps)
        self._i0 = disturbance.push_i0
        self._i1 = disturbance.push_i0 + len(disturbance.push_travel)
        self._travel = disturbance.push_travel.tolist()
        self._nx, self._ny = disturbance.push_dir
        self._k = disturbance.push_k

    def contact(self, params: ContactParams) -> ContactParams:
        """The contact law with the sheet's true friction μ (unchanged if not mismatched)."""
        friction = self.disturbance.friction
        return params if friction is None else replace(params, friction=friction)

    def force(
        self, i: int, fn: float, p: list[float], pd: list[float]
    ) -> tuple[float, float, float]:
        """(f_x, f_y) of drag and push together, and the finger's force alone, N, at step i."""
        fx = fy = f_push = 0.0
        if fn > 0.0:  # paper drag acts while the pen touches the sheet
            fx, fy = fn * self._drag_x[i], fn * self._drag_y[i]
        if self._i0 <= i < self._i1:  # finger: k_h (s − e_n)⁺ along n
            nx, ny = self._nx, self._ny
            e_n = (p[0] - pd[0]) * nx + (p[1] - pd[1]) * ny
            f = self._k * (self._travel[i - self._i0] - e_n)
            if f > 0.0:
                fx, fy, f_push = fx + f * nx, fy + f * ny, f
        return fx, fy, f_push


def realize(plan: WritingPlan, params: DisturbanceParams) -> Disturbance | None:
    """Draw the disturbance of `params` for `plan` (seeded); None if it disturbs nothing."""
    if not params.active:
        return None
    rng = np.random.default_rng(params.seed)
    n, dt = len(plan), plan.dt
    drag = np.zeros((n, 2))
    if params.drag_rms > 0.0 and n > 1:
        sos = butter(2, params.drag_hz, fs=1.0 / dt, output="sos")
        ripple = sosfilt(sos, rng.standard_normal((n, 2)), axis=0)
        drag = params.drag_rms * ripple / np.maximum(ripple.std(axis=0), 1e-12)
    i0, travel, direction = n, np.zeros(0), (0.0, 0.0)
    if params.push_n > 0.0:
        m = max(int(round(params.push_s / dt)), 1)
        onset = _push_onsets(plan, params, m)
        if len(onset):
            i0 = int(rng.choice(onset))
            vx, vy = plan.vel[i0, 0], plan.vel[i0, 1]
            sign = 1.0 if rng.random() < 0.5 else -1.0
            speed = float(np.hypot(vx, vy))
            direction = (-sign * vy / speed, sign * vx / speed)
            travel = params.push_n / params.push_k * _plateau(m, params.push_ramp_s / params.push_s)
    return Disturbance(params.friction, drag, i0, travel, direction, params.push_k)


def _push_onsets(plan: WritingPlan, params: DisturbanceParams, m: int) -> np.ndarray:
    """Steps where a push of m steps may start: moving, and all m steps in the chosen part."""
    stiff, compliant = variance_parts.split(plan)
    writing = plan.writing if plan.writing is not None else plan.force_on
    part = {"stiff": stiff, "compliant": compliant, "any": writing}[params.push_part]
    speed = np.hypot(plan.vel[:, 0], plan.vel[:, 1])
    run = np.convolve(part.astype(int), np.ones(m, int))[m - 1 :]  # part holds on [i, i + m)
    return np.flatnonzero((run == m) & (speed >= params.push_min_speed))


def _plateau(m: int, ramp_share: float) -> np.ndarray:
    """m samples of a unit plateau with raised-cosine rise and fall of ramp_share·m each."""
    u = (np.arange(m) + 0.5) / m
    r = min(max(ramp_share, 1e-9), 0.5)
    rise = 0.5 * (1.0 - np.cos(np.pi * np.clip(u / r, 0.0, 1.0)))
    fall = 0.5 * (1.0 - np.cos(np.pi * np.clip((1.0 - u) / r, 0.0, 1.0)))
    return np.minimum(rise, fall)

"""Writing plan: the whole motion as a time-indexed reference sampled at 1 kHz.

Sequence: hold where the pen is (`start`: by default the ready pose above the sheet's centre)
→ approach above the first stroke → pen down (descend to the surface, come to rest, press to
`press` = −f*/k_z below it, dwell; while pressing, the normal reference moves but its velocity
and acceleration are zero, so the force builds on the spring alone and the damper only acts on
the pen's own motion)
→ stroke along the trajectory with its own time stamps → pen up (lift `lift_m`) → travel to
the next stroke → … → retreat to `rest` (by default the ready pose). Pen-up moves are
minimum-jerk. From a hover (a pen at most `hover_max_m` above the sheet: the controller's rest
pose, `rest_height_m` above where its next letter most likely begins) the first stroke is
approached directly (`approach`): one min-jerk clock u(t) carries the pen over the sheet to
the stroke's start while its height drops as 1 − u^`approach_drop_power` (late: at 90% of the
way the pen is still at a fifth of its height), the whole move within `approach_acc` and
`approach_speed`; it comes to rest `approach_gap_m` above the start (landing at speed on the
surface itself makes the pen bounce; the height only ever decreases, so the pen stays above
the sheet and touches it only at the stroke's start), takes the reference to the
press depth in `approach_touch_s` and holds it there for `approach_press_s` while the force
builds on the spring (as the slower touch does), so the first ink comes ~0.1-0.25 s after the
plan starts instead of ~2 s.

A letter whose pen speed or acceleration would exceed `max_speed` / `max_acc` is slowed down
uniformly (all stroke clocks stretched by the same factor; a warning says so).
Bounds, checked before any sample is allocated: with `sheet` given, the placed letter (or word)
inside the sheet's writable area (PlanError `off_sheet`, saying what would fit); the letter
itself within
quill.messages.trajectory's MAX_LETTER_S / MAX_POINTS_PER_LETTER, and the whole plan (moves,
strokes after slowing down) within `max_duration_s` (PlanError `too_long`): at most
`max_duration_s / dt` rows of PLAN_ROW_BYTES each. MAX_PLAN_ALLOC_MB bounds the peak memory of
building a plan: those rows twice (the parts, then their concatenation) and the splines of
the largest letter the messages allow (LETTER_SPLINES_MB; `quill bench trust` measures the
peak as `max_plan_alloc_mb` with tracemalloc, tests/test_bounds.py holds it under the bound).
Strokes are cubic splines through their points, evaluated at a warped time τ(u): over the
first and last `ramp_s` the clock speed w = dτ/du rises from 0 to 1 (and falls back) as a
quintic smoothstep, so the pen starts and stops at rest on the path without changing it;
each stroke lasts `ramp_s` longer than its time stamps say. v = w·x'(τ), a = w'·x'(τ) + w²·x''(τ).
Positions are in the paper frame (m; z = height above the sheet); strokes come from paper
millimetres: p = placement offset + scale · trajectory point. Where the trajectory carries a
covariance Σ (both stiffness modes), every writing sample also gets the variance across the
path σ⊥² = n̂ᵀΣn̂ (n̂ the unit normal of the spline, Σ interpolated, paper mm²): it tells the
stiff (consistent) parts of a letter from the compliant ones (variance_parts.py).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from quill.errors import QuillError
from quill.messages.controller import Placement, StiffnessMode
from quill.messages.trajectory import (
    MAX_LETTER_S,
    MAX_POINTS_PER_LETTER,
    StrokeMsg,
    Trajectory,
    letter_span_s,
)
from scipy.interpolate import CubicSpline

from quill_services.controller.stiffness import (
    StiffnessParams,
    fixed_stiffness,
    learned_stiffness,
    smooth,
)


class PlanError(QuillError, ValueError):
    """The trajectory cannot be turned into a plan; `code` is stable."""

    code = "bad_plan"

    def __init__(self, code: str, message: str) -> None:
        super().__init__(message, code=code)


@dataclass(frozen=True)
class PlanParams:
    """Timing and heights of the non-writing parts of the motion."""

    dt: float = 1e-3
    lift_m: float = 0.02
    ready_height_m: float = 0.05
    travel_speed: float = 0.10  # m/s, average speed of pen-up moves
    min_move_s: float = 0.25
    descend_s: float = 0.40  # lift height -> surface, arriving at rest
    touch_s: float = 0.25  # surface -> press depth (the force builds up on the normal spring)
    dwell_s: float = 0.15
    ramp_s: float = 0.10  # stroke clock ramp at each end (module docstring)
    max_speed: float = 0.30  # m/s: a faster letter is slowed down uniformly
    max_acc: float = 5.0  # m/s²: likewise (Baxter's 50 N·m shoulder saturates beyond)
    lift_s: float = 0.30
    hold_s: float = 0.20
    press_stiffness: float = 1000.0  # N/m of the pen-up normal spring (sets the press depth)
    max_duration_s: float = 120.0  # a longer plan is refused before it is sampled
    # From a hover (the rest pose after a write, `rest_height_m` above where the next letter
    # most likely begins, writer.py) the first stroke is approached directly (`approach`):
    # the pen slides over the sheet at hover height, then lands just above the stroke's start
    # at rest; then presses (module docstring). A pen higher than `hover_max_m`, or further
    # than `hover_reach_m` from the first stroke (in the plane), takes the full approach
    # instead (up, over, down).
    rest_height_m: float = 0.002
    hover_max_m: float = 0.01
    hover_reach_m: float = 0.06  # a first stroke further away (in the plane): full approach
    approach_acc: float = 6.5  # m/s², peak of the hover approach (in-plane and height
    # together): the shoulder (S1) then peaks at 0.81-0.85 of its effort limit writing UJI a, b
    # letters 30 mm high on the default sheet (0.84-0.89 at 7 m/s²)
    approach_speed: float = 0.3  # m/s, likewise
    approach_min_s: float = 0.04  # shortest approach
    approach_drop_power: float = 2.0  # height ∝ 1 − u^p along the approach (module doc); on
    # those letters (5 mm slack) first ink p50 120 ms after the plan starts, against 135 ms
    # sliding at height, then landing (each at 7 m/s², shoulder at 0.78)
    approach_gap_m: float = 5e-5  # the landing stops this far above the stroke's start
    approach_touch_s: float = 0.01  # that gap -> press depth (the pen touches on the way;
    # first ink 10 ms sooner than with 0.03 s, same force peak, no bounce: UJI a, b letters)
    approach_press_s: float = 0.20  # then held there while the force builds on the spring


PLAN_ROW_BYTES = 8 * (1 + 3 * 4 + 1) + 4 + 8  # t, pos/vel/acc/stiffness, var; flags, stroke
LETTER_SPLINES_MB = 8.0  # splines and clocks of a MAX_POINTS_PER_LETTER letter (5.6 measured)
MAX_PLAN_ALLOC_MB = (
    2 * PlanParams.max_duration_s / PlanParams.dt * PLAN_ROW_BYTES / 2**20 + LETTER_SPLINES_MB
)


@dataclass
class WritingPlan:
    """Reference arrays, one row per step of `dt` (vectorized; built once)."""

    t: np.ndarray  # (n,) s
    pos: np.ndarray  # (n, 3) paper frame, m
    vel: np.ndarray  # (n, 3) m/s
    acc: np.ndarray  # (n, 3) m/s²
    stiffness: np.ndarray  # (n, 3) [kxx, kxy, kyy] N/m
    pen_down: np.ndarray  # (n,) bool: the plan puts the pen on the sheet (touch, dwell, stroke)
    force_on: np.ndarray  # (n,) bool: normal force regulated to the target (dwell, stroke)
    stroke: np.ndarray  # (n,) int: index of the stroke being written, −1 otherwise
    dt: float
    target_force_n: float
    ready_m: np.ndarray  # (3,) ready pose above the sheet, paper frame
    time_scale: float = 1.0  # the stroke clocks were slowed this many times
    warnings: list[str] = field(default_factory=list)
    writing: np.ndarray | None = None  # (n,) bool: tracing a stroke (force_on minus the dwell)
    var_across_mm2: np.ndarray | None = None  # (n,) σ⊥² = n̂ᵀΣn̂ while writing, NaN elsewhere
    q_start: np.ndarray | None = None  # joints the arm starts from (None: the ready pose)
    placement: Placement | None = None  # where the letter is written on the sheet

    def __len__(self) -> int:
        return len(self.t)

    @property
    def duration_s(self) -> float:
        return float(len(self.t) * self.dt)

    @property
    def stiffness_2x2(self) -> np.ndarray:
        """(n, 2, 2) in-plane stiffness matrices K_t, N/m."""
        k = self.stiffness
        return np.stack([k[:, [0, 1]], k[:, [1, 2]]], axis=1)

    def commanded_strokes_mm(self) -> list[np.ndarray]:
        """Pen-down reference per stroke, (n_i, 2) paper mm (the path ink is judged by).

        Non-finite samples (a corrupted reference) are left out.
        """
        out = []
        finite = np.isfinite(self.pos[:, :2]).all(axis=1)
        for i in range(int(self.stroke.max(initial=-1)) + 1):
            out.append(self.pos[(self.stroke == i) & finite, :2] * 1e3)
        return out


def placement_scale(traj: Trajectory, placement: Placement) -> float:
    """Paper mm per trajectory mm: height_mm / bounding-box height, or `scale`."""
    if placement.height_mm is None:
        return placement.scale
    y = np.concatenate([s.y for s in traj.strokes])
    h = float(np.ptp(y))
    if h <= 1e-9:
        raise PlanError("flat_letter", "the trajectory has zero height; give `scale` instead")
    return placement.height_mm / h


@dataclass(frozen=True)
class Sheet:
    """The writable area: a `width_mm` x `height_mm` sheet less `margin_mm` at every edge."""

    width_mm: float
    height_mm: float
    margin_mm: float = 0.0


def check_on_sheet(traj: Trajectory, placement: Placement, sheet: Sheet) -> None:
    """PlanError `off_sheet` unless every placed point lies in the writable area; the message
    says how far it reaches and what would fit (a smaller size, or another origin)."""
    scale = placement_scale(traj, placement)
    xs = np.concatenate([s.x for s in traj.strokes])
    ys = np.concatenate([s.y for s in traj.strokes])
    x0, x1 = placement.x_mm + scale * xs.min(), placement.x_mm + scale * xs.max()
    y0, y1 = placement.y_mm + scale * ys.min(), placement.y_mm + scale * ys.max()
    m = sheet.margin_mm
    lo_x, hi_x, lo_y, hi_y = m, sheet.width_mm - m, m, sheet.height_mm - m
    if x0 >= lo_x and x1 <= hi_x and y0 >= lo_y and y1 <= hi_y:
        return
    what = f"the word {traj.char!r}" if len(traj.char) > 1 else f"the letter {traj.char!r}"
    w, h = x1 - x0, y1 - y0
    fit = min((hi_x - lo_x) / max(w, 1e-9), (hi_y - lo_y) / max(h, 1e-9))
    hint = (
        f"change the placement (it fits from x {lo_x:g} to {hi_x - w:.0f} mm, y {lo_y:g} to "
        f"{hi_y - h:.0f} mm)"
        if fit >= 1.0
        else f"write it at most {fit:.2f} times this size (and change the placement to fit)"
    )
    raise PlanError(
        "off_sheet",
        f"{what} would span x {x0:.1f}..{x1:.1f} mm, y {y0:.1f}..{y1:.1f} mm ({w:.0f} x "
        f"{h:.0f} mm) but the sheet's writable area is x {lo_x:g}..{hi_x:g}, y {lo_y:g}..{hi_y:g}"
        f" mm; {hint}",
    )


# the min-jerk clock u(s), s = t / T ∈ [0, 1], and its derivatives times T and T²
_S = np.linspace(0.0, 1.0, 257)
_U = 10 * _S**3 - 15 * _S**4 + 6 * _S**5
_DU = 30 * _S**2 - 60 * _S**3 + 30 * _S**4
_DDU = 60 * _S - 180 * _S**2 + 120 * _S**3


def _drop(u: np.ndarray, du: np.ndarray, ddu: np.ndarray, p: float) -> tuple:
    """The height's share g = 1 − u^p of the hover approach and dg/dt, d²g/dt² (chain rule)."""
    up = np.power(u, p - 2.0, out=np.zeros_like(u), where=u > 0)  # u^(p−2), 0 at u = 0
    g1 = -p * up * u
    return 1.0 - up * u * u, g1 * du, -p * (p - 1.0) * up * du**2 + g1 * ddu


def approach_time(here: np.ndarray, start: np.ndarray, pp: PlanParams) -> float:
    """Seconds of the hover approach from `here` to `start` (module doc): the shortest whose
    peak speed and acceleration (in-plane and height together) stay within `approach_speed`
    and `approach_acc`, at least `approach_min_s`."""
    d = float(np.linalg.norm(start[:2] - here[:2]))
    h = max(float(here[2] - start[2]), 0.0)
    _g, dg, ddg = _drop(_U, _DU, _DDU, pp.approach_drop_power)
    acc = float(np.max(np.hypot(d * _DDU, h * ddg)))  # × 1/T² m/s²
    speed = float(np.max(np.hypot(d * _DU, h * dg)))  # × 1/T m/s
    return max(pp.approach_min_s, np.sqrt(acc / pp.approach_acc), speed / pp.approach_speed)


def hovers(here: np.ndarray, first: _StrokeCurve, pp: PlanParams) -> bool:
    """Whether the pen at `here` (m) takes the hover approach to the stroke `first`."""
    reach = float(np.hypot(first.xy[0, 0] * 1e-3 - here[0], first.xy[0, 1] * 1e-3 - here[1]))
    return bool(0.0 <= here[2] <= pp.hover_max_m and reach <= pp.hover_reach_m)


def letter_start_m(traj: Trajectory, placement: Placement) -> np.ndarray:
    """Where the placed letter's first stroke begins on the sheet, (x, y, 0) m."""
    scale = placement_scale(traj, placement)
    s = traj.strokes[0]
    return np.array(
        [(placement.x_mm + scale * s.x[0]) / 1e3, (placement.y_mm + scale * s.y[0]) / 1e3, 0.0]
    )


def letter_box_m(traj: Trajectory, placement: Placement) -> tuple[np.ndarray, np.ndarray]:
    """The placed letter's bounding box on the sheet: (lower left, upper right) (x, y) m."""
    scale = placement_scale(traj, placement)
    xy = np.column_stack(
        [np.concatenate([s.x for s in traj.strokes]), np.concatenate([s.y for s in traj.strokes])]
    )
    origin = np.array([placement.x_mm, placement.y_mm])
    return (origin + scale * xy.min(axis=0)) / 1e3, (origin + scale * xy.max(axis=0)) / 1e3


def moved_toward(
    traj: Trajectory, placement: Placement, here_m: np.ndarray, sheet: Sheet
) -> Placement:
    """`placement` moved by at most its `slack_mm` so that the letter begins nearer to the pen
    at `here_m` ((x, y) m), the whole letter still in the sheet's writable area (and the
    origin at x, y >= 0); unmoved without slack or if it is not in that area to begin with."""
    slack = placement.slack_mm
    if slack <= 0.0:
        return placement
    shift = np.asarray(here_m[:2], dtype=float) * 1e3 - letter_start_m(traj, placement)[:2] * 1e3
    far = float(np.hypot(*shift))
    if far > slack:
        shift *= slack / far
    lo, hi = (b * 1e3 for b in letter_box_m(traj, placement))
    m = sheet.margin_mm
    origin = np.array([placement.x_mm, placement.y_mm])
    least = np.maximum(m - lo, -origin)  # the shifts that keep the letter where it may go
    most = np.array([sheet.width_mm - m, sheet.height_mm - m]) - hi
    if not (np.all(least <= 0.0) and np.all(most >= 0.0)):
        return placement
    x, y = origin + np.clip(shift, least, most)
    return placement.model_copy(update={"x_mm": float(x), "y_mm": float(y)})


def approach(here: np.ndarray, start: np.ndarray, pp: PlanParams) -> tuple:
    """(pos, vel, acc) of the hover approach from `here` to `start`, rest to rest: the
    in-plane move along the min-jerk clock u, the height dropping as 1 − u^p (module doc)."""
    dt = pp.dt
    n = max(int(round(approach_time(here, start, pp) / dt)), 1)
    T = n * dt
    s = np.arange(n) * dt / T
    u = 10 * s**3 - 15 * s**4 + 6 * s**5
    du = (30 * s**2 - 60 * s**3 + 30 * s**4) / T
    ddu = (60 * s - 180 * s**2 + 120 * s**3) / T**2
    g, dg, ddg = _drop(u, du, ddu, pp.approach_drop_power)
    d_xy, h = start[:2] - here[:2], max(float(here[2] - start[2]), 0.0)
    pos, vel, acc = np.empty((n, 3)), np.empty((n, 3)), np.empty((n, 3))
    pos[:, :2] = here[:2] + d_xy * u[:, None]
    vel[:, :2], acc[:, :2] = d_xy * du[:, None], d_xy * ddu[:, None]
    pos[:, 2], vel[:, 2], acc[:, 2] = start[2] + h * g, h * dg, h * ddg
    return pos, vel, acc


def _min_jerk(p0: np.ndarray, p1: np.ndarray, duration: float, dt: float) -> tuple:
    """Quintic rest-to-rest p(s) = p0 + (p1 − p0)(10s³ − 15s⁴ + 6s⁵), samples k·dt, k < n."""
    n = max(int(round(duration / dt)), 1)
    T = n * dt
    s = np.arange(n) * dt / T
    d = (p1 - p0)[None, :]
    pos = p0 + d * (10 * s**3 - 15 * s**4 + 6 * s**5)[:, None]
    vel = d * ((30 * s**2 - 60 * s**3 + 30 * s**4) / T)[:, None]
    acc = d * ((60 * s - 180 * s**2 + 120 * s**3) / T**2)[:, None]
    return pos, vel, acc


def _smoothstep(s: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Quintic S(s) = 10s³ − 15s⁴ + 6s⁵ on [0, 1]: (∫₀ˢS, S, S')."""
    return 2.5 * s**4 - 3 * s**5 + s**6, 10 * s**3 - 15 * s**4 + 6 * s**5, 30 * s**2 * (1 - s) ** 2


def clock_warp(duration: float, ramp: float, dt: float) -> tuple:
    """Samples u = k·dt of the warped clock: (τ(u), w = dτ/du, w' = d²τ/du²), τ ∈ [0, T]."""
    L = min(ramp, duration)
    if L <= 0.0:
        u = np.arange(max(int(np.ceil(duration / dt)), 1)) * dt
        return u, np.ones_like(u), np.zeros_like(u)
    U = duration + L
    u = np.arange(int(np.ceil(U / dt))) * dt
    tau, w, wd = u - 0.5 * L, np.ones_like(u), np.zeros_like(u)
    head, tail = u < L, u > U - L
    i0, s0, d0 = _smoothstep(u[head] / L)
    tau[head], w[head], wd[head] = L * i0, s0, d0 / L
    i1, s1, d1 = _smoothstep((U - u[tail]) / L)
    tau[tail], w[tail], wd[tail] = duration - L * i1, s1, -d1 / L
    return np.clip(tau, 0.0, duration), w, wd


@dataclass(frozen=True)
class _StrokeCurve:
    """A stroke on the sheet: cubic spline of paper mm over its own time (s, from 0)."""

    spline: CubicSpline
    t: np.ndarray  # knot times, s (distinct)
    xy: np.ndarray  # knot points, paper mm
    keep: np.ndarray  # indices of the kept input points

    @property
    def duration(self) -> float:
        return float(self.t[-1])

    def peaks(self, dt: float) -> tuple[float, float]:
        """(max speed m/s, max acceleration m/s²) on the stroke's own clock."""
        ts = np.arange(0.0, self.duration + dt, dt)
        v = np.linalg.norm(self.spline(ts, 1), axis=1).max() * 1e-3
        a = np.linalg.norm(self.spline(ts, 2), axis=1).max() * 1e-3
        return float(v), float(a)

    def samples(self, time_scale: float, pp: PlanParams) -> tuple:
        """Warped samples at dt for the clock slowed `time_scale` times: pos/vel/acc (m), τ."""
        tau, w, wd = clock_warp(self.duration * time_scale, pp.ramp_s, pp.dt)
        tau_d = tau / time_scale  # the stroke's own time
        d1 = self.spline(tau_d, 1) / time_scale
        d2 = self.spline(tau_d, 2) / time_scale**2
        z = np.zeros((len(tau), 1))
        pos = np.hstack([self.spline(tau_d) * 1e-3, z])
        vel = np.hstack([w[:, None] * d1 * 1e-3, z])
        acc = np.hstack([(wd[:, None] * d1 + (w**2)[:, None] * d2) * 1e-3, z])
        return pos, vel, acc, tau_d


def _stroke_curve(stroke: StrokeMsg, scale: float, offset_mm: np.ndarray) -> _StrokeCurve:
    """Place a stroke on the sheet (offset + scale·point) and fit its spline."""
    t = np.asarray(stroke.t, float) - stroke.t[0]
    xy = offset_mm + scale * np.column_stack([stroke.x, stroke.y])
    t, keep = np.unique(t, return_index=True)  # stamps may repeat; keep the first point
    xy = xy[keep]
    if len(t) < 2:
        raise PlanError("bad_timing", "a stroke needs at least 2 distinct time stamps")
    spline = CubicSpline(t, xy, bc_type="clamped" if len(xy) == 2 else "not-a-knot")
    return _StrokeCurve(spline, t, xy, keep)


def effective_time_scale(curves: list[_StrokeCurve], time_scale: float, pp: PlanParams) -> float:
    """max(requested, v_peak / max_speed, √(a_peak / max_acc)): slow down, never speed up."""
    need = time_scale
    for c in curves:
        v, a = c.peaks(pp.dt)
        need = max(need, v / pp.max_speed, float(np.sqrt(a / pp.max_acc)))
    return float(need)


def _interp_rows(ts: np.ndarray, t_knots: np.ndarray, rows: np.ndarray) -> np.ndarray:
    """Each column of `rows` (given at t_knots) interpolated linearly at ts."""
    return np.column_stack([np.interp(ts, t_knots, rows[:, i]) for i in range(rows.shape[1])])


class _Builder:
    """Accumulates segments: each gives samples k·dt, k < n, and ends where the next starts."""

    def __init__(self, dt: float, k_travel: float) -> None:
        self.dt, self.k_travel = dt, k_travel
        self.parts: list[tuple] = []

    def add(
        self, pos, vel, acc, k=None, down=False, force=False, stroke=-1, var=None, writing=False
    ) -> None:
        n = len(pos)
        kk = fixed_stiffness(n, self.k_travel) if k is None else k
        vv = np.full(n, np.nan) if var is None else var
        flags = (np.full(n, down), np.full(n, force), np.full(n, stroke), np.full(n, writing))
        self.parts.append((pos, vel, acc, kk, vv, *flags))

    def move(self, p0, p1, duration, **kw) -> None:
        self.add(*_min_jerk(p0, p1, duration, self.dt), **kw)

    def hold(self, p, duration, **kw) -> None:
        n = max(int(round(duration / self.dt)), 1)
        z = np.zeros((n, 3))
        self.add(np.repeat(p[None, :], n, 0), z, z.copy(), **kw)

    def arrays(self) -> tuple:
        return tuple(np.concatenate([part[i] for part in self.parts]) for i in range(9))


def build_plan(
    traj: Trajectory,
    placement: Placement,
    stiffness_mode: StiffnessMode,
    target_force_n: float,
    *,
    ready_mm: tuple[float, float],
    time_scale: float = 1.0,
    params: PlanParams | None = None,
    stiffness_params: StiffnessParams | None = None,
    sheet: Sheet | None = None,
    start: np.ndarray | None = None,
    rest: np.ndarray | None = None,
) -> WritingPlan:
    """Turn a Trajectory (mm, y up) into a 1 kHz reference on the sheet (module docstring).

    start: where the pen is (paper frame, m) when the plan begins; rest: where it ends (m); both
    default to the ready pose (`ready_mm` at `ready_height_m`)."""
    pp = params or PlanParams()
    sp = stiffness_params or StiffnessParams()
    dt = pp.dt
    check_letter(traj)
    if sheet is not None:
        check_on_sheet(traj, placement, sheet)
    scale = placement_scale(traj, placement)
    offset = np.array([placement.x_mm, placement.y_mm])
    warnings: list[str] = []
    k_knots = _knot_stiffness(traj, scale, stiffness_mode, sp, warnings)
    cov_knots = _knot_covariance(traj, scale)
    press = -target_force_n / pp.press_stiffness
    ready = np.array([ready_mm[0] / 1e3, ready_mm[1] / 1e3, pp.ready_height_m])
    here = ready if start is None else np.asarray(start, dtype=float)
    rest = ready if rest is None else np.asarray(rest, dtype=float)
    curves = [_stroke_curve(s, scale, offset) for s in traj.strokes]
    ts = effective_time_scale(curves, time_scale, pp)
    planned = plan_duration_s(curves, ts, pp, ready, press, start=here, rest=rest)
    if not planned <= pp.max_duration_s:
        raise PlanError(
            "too_long",
            f"the motion would last {planned:.4g} s (the letter slowed {ts:.3g}x); at most "
            f"{pp.max_duration_s:g} s: write it faster (time_scale) or smaller",
        )
    if ts > time_scale * (1 + 1e-9):
        warnings.append(
            f"slowed down {ts:.2f}x (asked {time_scale:g}x) to keep the pen within "
            f"{pp.max_speed} m/s and {pp.max_acc} m/s²"
        )
    b = _Builder(dt, sp.nominal)  # pen-up moves: the nominal stiffness in both modes
    hover = hovers(here, curves[0], pp)
    if not hover:
        b.hold(here, pp.hold_s)
    for i, curve in enumerate(curves):
        pos, vel, acc, tau = curve.samples(ts, pp)
        ks = _interp_rows(tau, curve.t, k_knots[i][curve.keep])
        xy_knots = curve.xy
        n_dwell = max(int(round(pp.dwell_s / dt)), 1)
        start = pos[0].copy()
        if i == 0 and hover:
            landed = start + np.array([0.0, 0.0, pp.approach_gap_m])
            b.add(*approach(here, landed, pp))
            touch = _min_jerk(landed, start + [0.0, 0.0, press], pp.approach_touch_s, dt)
            touch[1][:] = touch[2][:] = 0.0
            b.add(*touch, k=ks[:1].repeat(len(touch[0]), 0), down=True, stroke=i)
            n_press = max(int(round(pp.approach_press_s / dt)), 1)
            touch = (
                np.repeat((start + [0.0, 0.0, press])[None, :], n_press, 0),
                np.zeros((n_press, 3)),
                np.zeros((n_press, 3)),
            )
        else:
            above = start + np.array([0.0, 0.0, pp.lift_m])
            dist = float(np.linalg.norm(above - here))
            b.move(here, above, max(pp.min_move_s, 1.875 * dist / pp.travel_speed))
            b.move(above, start, pp.descend_s)
            touch = _min_jerk(start, start + [0.0, 0.0, press], pp.touch_s, dt)
        touch[1][:] = touch[2][:] = 0.0  # pressing into the sheet: no feed-forward motion
        b.add(*touch, k=ks[:1].repeat(len(touch[0]), 0), down=True, stroke=i)
        b.hold(
            start + [0.0, 0.0, press],
            pp.dwell_s,
            k=ks[:1].repeat(n_dwell, 0),
            down=True,
            force=True,
            stroke=i,
        )
        pos[:, 2] = press
        var = None if cov_knots is None else _across_variance(curve, tau, cov_knots[i])
        b.add(pos, vel, acc, k=ks, down=True, force=True, stroke=i, var=var, writing=True)
        end = np.array([xy_knots[-1, 0] * 1e-3, xy_knots[-1, 1] * 1e-3, press])
        top = end + np.array([0.0, 0.0, pp.lift_m - press])
        b.move(end, top, pp.lift_s)
        here = top
    dist = float(np.linalg.norm(rest - here))
    b.move(here, rest, max(pp.min_move_s, 1.875 * dist / pp.travel_speed))
    b.hold(rest, pp.hold_s)
    pos, vel, acc, k, var, down, force, idx, writing = b.arrays()
    t = np.arange(len(pos)) * dt
    return WritingPlan(
        t=t,
        pos=pos,
        vel=vel,
        acc=acc,
        stiffness=smooth(k, dt, sp.smooth_s),
        pen_down=down.astype(bool),
        force_on=force.astype(bool),
        stroke=idx.astype(int),
        dt=dt,
        target_force_n=target_force_n,
        ready_m=ready,
        time_scale=ts,
        warnings=warnings,
        writing=writing.astype(bool),
        var_across_mm2=var,
        placement=placement,
    )


def check_letter(traj: Trajectory) -> None:
    """PlanError `too_large`/`too_long` for a letter over the message limits (the Trajectory
    may have been built without validation, e.g. by `model_construct`)."""
    points = sum(len(s.x) for s in traj.strokes)
    if points > MAX_POINTS_PER_LETTER:
        raise PlanError(
            "too_large", f"the letter has {points} points; at most {MAX_POINTS_PER_LETTER}"
        )
    span = letter_span_s(traj.strokes)
    if not span <= MAX_LETTER_S:
        raise PlanError("too_long", f"the letter lasts {span:.4g} s; at most {MAX_LETTER_S:g} s")


def plan_duration_s(
    curves: list[_StrokeCurve],
    ts: float,
    pp: PlanParams,
    ready: np.ndarray,
    press: float,
    *,
    start: np.ndarray | None = None,
    rest: np.ndarray | None = None,
) -> float:
    """Seconds `build_plan` will sample for these curves at time scale `ts` (no arrays made)."""

    def move(a: np.ndarray, b: np.ndarray) -> float:
        return max(pp.min_move_s, 1.875 * float(np.linalg.norm(b - a)) / pp.travel_speed)

    here = ready if start is None else start
    rest = ready if rest is None else rest
    hover = hovers(here, curves[0], pp)
    total = pp.hold_s * (1 if hover else 2)
    for i, c in enumerate(curves):
        first = np.array([c.xy[0, 0] * 1e-3, c.xy[0, 1] * 1e-3, 0.0])
        stroke = c.duration * ts + min(pp.ramp_s, c.duration * ts)
        if i == 0 and hover:
            landed = first + [0.0, 0.0, pp.approach_gap_m]
            total += approach_time(here, landed, pp) + pp.approach_touch_s + pp.approach_press_s
        else:
            above = first + np.array([0.0, 0.0, pp.lift_m])
            total += move(here, above) + pp.descend_s + pp.touch_s
        total += pp.dwell_s + stroke + pp.lift_s
        here = np.array([c.xy[-1, 0] * 1e-3, c.xy[-1, 1] * 1e-3, pp.lift_m])
    return total + move(here, rest)


def _knot_stiffness(
    traj: Trajectory, scale: float, mode: StiffnessMode, sp: StiffnessParams, warnings: list[str]
) -> list[np.ndarray]:
    """Per stroke, stiffness rows at the trajectory's own points (learned or fixed)."""
    sizes = [len(s.x) for s in traj.strokes]
    k_fixed = sp.fixed_k
    if mode == "learned":
        if all(s.cov is not None for s in traj.strokes):
            cov = np.concatenate([np.asarray(s.cov, float) for s in traj.strokes]) * scale**2
            k = learned_stiffness(cov, sp)
            return np.split(k, np.cumsum(sizes)[:-1])
        warnings.append(
            "stiffness 'learned' asked for but the trajectory has no covariance; "
            f"used the fixed {k_fixed:.0f} N/m"
        )
    return [fixed_stiffness(n, k_fixed) for n in sizes]


def _knot_covariance(traj: Trajectory, scale: float) -> list[np.ndarray] | None:
    """Per stroke, covariance rows [sxx, sxy, syy] in paper mm² at the points; None if absent."""
    if not all(s.cov is not None for s in traj.strokes):
        return None
    return [np.asarray(s.cov, float) * scale**2 for s in traj.strokes]


def _across_variance(curve: _StrokeCurve, tau: np.ndarray, cov: np.ndarray) -> np.ndarray:
    """σ⊥² at stroke times tau (module docstring): Σ interpolated, n̂ ⟂ the spline (mm²).

    Where the path has no direction (the spline stops), tr Σ / 2 stands in.
    """
    c = _interp_rows(tau, curve.t, cov[curve.keep])
    d = curve.spline(tau, 1)
    norm2 = d[:, 0] ** 2 + d[:, 1] ** 2
    var = 0.5 * (c[:, 0] + c[:, 2])
    ok = norm2 > 1e-18
    nx2, nxy, ny2 = (
        d[ok, 1] ** 2 / norm2[ok],
        -d[ok, 0] * d[ok, 1] / norm2[ok],
        d[ok, 0] ** 2 / norm2[ok],
    )
    var[ok] = c[ok, 0] * nx2 + 2.0 * c[ok, 1] * nxy + c[ok, 2] * ny2
    return var

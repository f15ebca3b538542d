"""What learned stiffness buys: ink error by part and the push response of one write.

Ink error by part: every ink point's distance to the nearest commanded pen-down point
(metrics.py), grouped by the part (variance_parts.py: stiff, compliant, and their cores) of the
plan sample at the ink point's time. Ink laid from a push onset to `settle_s` after its end
can be left out.

Push response (disturbance.py): the finger's peak force and its mean force while it pushes,
and the peak deviation of the tip from the reference along the push, e_n = (x − x_d)·n̂, from
the onset to `settle_s` after the end. A stiffer pen feels more force and deviates less.

Stiffness by part: the median across-path stiffness k⊥ = n̂ᵀK n̂ (n̂ ⟂ the reference velocity)
over the part's moving samples, the mechanism behind the two.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

from quill_services.controller import variance_parts
from quill_services.controller.disturbance import Disturbance
from quill_services.controller.simulation import SimOutcome
from quill_services.controller.writing_plan import WritingPlan

SETTLE_S = 0.3


def push_window(plan: WritingPlan, dist: Disturbance | None, settle_s: float = SETTLE_S):
    """(first, last + 1) step of the push and its settling, or None without a push."""
    if dist is None or dist.push_t is None:
        return None
    i0, i1 = dist.push_t
    return i0, min(i1 + int(round(settle_s / plan.dt)), len(plan))


def part_ink_errors(
    plan: WritingPlan, sim: SimOutcome, window: tuple[int, int] | None = None
) -> dict[str, np.ndarray]:
    """Ink-to-path distances (mm) of the ink points in each part and core (keys as named)."""
    stiff, compliant = variance_parts.split(plan)
    stiff_core, compliant_core = variance_parts.cores(stiff, compliant, plan.dt)
    masks = {
        "stiff": stiff,
        "compliant": compliant,
        "stiff_core": stiff_core,
        "compliant_core": compliant_core,
    }
    cmd = plan.commanded_strokes_mm()
    strokes = [s for s in sim.ink.strokes if s.x]
    if not strokes or not any(len(c) for c in cmd):
        return {name: np.zeros(0) for name in masks}
    t = np.concatenate([s.t for s in strokes])
    xy = np.concatenate([np.column_stack([s.x, s.y]) for s in strokes])
    d, _ = cKDTree(np.concatenate(cmd)).query(xy)
    keep = np.ones(len(t), bool)
    if window is not None:
        i = np.rint(t / plan.dt)
        keep = (i < window[0]) | (i >= window[1])
    return {name: d[keep & variance_parts.at_times(m, t, plan.dt)] for name, m in masks.items()}


def push_response(
    plan: WritingPlan, sim: SimOutcome, dist: Disturbance | None
) -> dict[str, float] | None:
    """Peak and mean finger force (N), peak deviation along the push (mm); None if no push."""
    win = push_window(plan, dist)
    if win is None or dist is None or dist.push_t is None:
        return None
    i0, i1 = win[0], min(win[1], sim.steps)
    j1 = min(dist.push_t[1], sim.steps)
    if j1 <= i0:
        return None
    nx, ny = dist.push_dir
    e = sim.log.tip[i0:i1, :2] - sim.log.ref[i0:i1, :2]
    return {
        "peak_force_n": float(sim.log.f_push[i0:j1].max()),
        "mean_force_n": float(sim.log.f_push[i0:j1].mean()),
        "peak_dev_mm": float(np.abs(e[:, 0] * nx + e[:, 1] * ny).max() * 1e3),
    }


def across_stiffness(plan: WritingPlan, min_speed: float = 0.02) -> dict[str, float]:
    """Median k⊥ = n̂ᵀK n̂ (N/m) over the moving samples of each part (NaN if none)."""
    stiff, compliant = variance_parts.split(plan)
    vx, vy = plan.vel[:, 0], plan.vel[:, 1]
    speed = np.hypot(vx, vy)
    moving = speed >= min_speed
    with np.errstate(invalid="ignore", divide="ignore"):
        nx, ny = -vy / speed, vx / speed
    k = plan.stiffness
    k_n = k[:, 0] * nx * nx + 2.0 * k[:, 1] * nx * ny + k[:, 2] * ny * ny
    out = {}
    for name, mask in (("stiff", stiff), ("compliant", compliant)):
        sel = mask & moving
        out[name] = float(np.median(k_n[sel])) if sel.any() else float("nan")
    return out

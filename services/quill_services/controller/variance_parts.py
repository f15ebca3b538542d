"""Stiff and compliant parts of a letter, from the learned covariance along the path.

Per writing sample (1 kHz, the pen tracing a stroke) the plan holds σ⊥² = n̂ᵀΣn̂: the
demonstrations' variance across the path (n̂ the path normal, Σ the learned 2x2 covariance,
paper mm²), i.e. the spread in the direction the ink error is measured. Samples with σ⊥² at or
below the letter's median over its writing samples (time-weighted) are its *stiff* parts —
people agree where the line goes, Eq. 3 makes the pen stiff there — and those above it its
*compliant* parts. The split depends on the trajectory only, never on the stiffness mode, so
learned and fixed runs of a letter are judged on the same samples. No covariance, no parts.

The *core* of a part leaves out its samples within `guard_s` of the other part: the arm
settles in ~0.1 s (ξ = 0.8, ω_n = √(K/Λ) ≈ 8-12 rad/s with Λ ≈ 4-10 kg in the plane), so a
deflection picked up in one part is still decaying well into the next.
"""

from __future__ import annotations

import numpy as np

from quill_services.controller.writing_plan import WritingPlan


def split(plan: WritingPlan) -> tuple[np.ndarray, np.ndarray]:
    """(stiff, compliant) boolean masks over the plan's samples (both empty without Σ)."""
    n = len(plan)
    var = plan.var_across_mm2
    if var is None or plan.writing is None:
        return np.zeros(n, bool), np.zeros(n, bool)
    ok = plan.writing & np.isfinite(var)
    if not ok.any():
        return np.zeros(n, bool), np.zeros(n, bool)
    med = float(np.median(var[ok]))
    return ok & (var <= med), ok & (var > med)


def at_times(mask: np.ndarray, t: np.ndarray, dt: float) -> np.ndarray:
    """mask[round(t / dt)] for times t (s); False past the end."""
    i = np.rint(np.asarray(t, float) / dt).astype(int)
    inside = (i >= 0) & (i < len(mask))
    out = np.zeros(len(i), bool)
    out[inside] = mask[i[inside]]
    return out


def cores(
    stiff: np.ndarray, compliant: np.ndarray, dt: float, guard_s: float = 0.1
) -> tuple[np.ndarray, np.ndarray]:
    """(stiff, compliant) without the samples within guard_s of the other part."""
    m = int(round(guard_s / dt))
    if m <= 0:
        return stiff.copy(), compliant.copy()
    window = np.ones(2 * m + 1)
    near_c = np.convolve(compliant.astype(float), window, "same") > 0.5
    near_s = np.convolve(stiff.astype(float), window, "same") > 0.5
    return stiff & ~near_c, compliant & ~near_s

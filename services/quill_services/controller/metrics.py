"""Figures of a write: ink-to-command distance, force-in-band share.

Ink error: for every ink point, the distance to the nearest point of the commanded pen-down
path (1 kHz samples, ≤ 0.1 mm apart at writing speeds); RMS and max over ink points.
Coverage: the share of commanded points with ink within `cover_mm` (ink that never came
scores 0 here even though its RMS is undefined).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree


@dataclass(frozen=True)
class WriteMetrics:
    """The figures of one write; the defaults are those of a write that never moved.

    None: not measurable (no ink for the ink figures, no regulated step for the force ones).
    """

    ink_rms_mm: float | None = None  # ink to commanded path, RMS over ink points
    ink_max_mm: float | None = None
    ink_coverage_share: float | None = None  # commanded points with ink within 1 mm
    force_in_band_share: float | None = None  # regulated steps with |f − f*| <= 25 % f*
    force_mean_down_n: float | None = None  # mean normal force while regulated
    ink_between_strokes_mm: float = 0.0  # ink laid where the plan has the pen up
    torque_violations: int = 0  # steps with an applied torque beyond the URDF limit
    torque_saturated_steps: int = 0  # steps whose command had to be clipped
    joint_limit_violations: int = 0  # steps with a joint outside its limits
    duration_s: float = 0.0  # simulated
    wall_s: float = 0.0
    rtf: float = 0.0  # simulated / wall time
    step_us: float = 0.0  # wall time per 1 ms step
    step_us_cpu: float = 0.0  # CPU time per step


def ink_errors_mm(ink_mm: np.ndarray, commanded_mm: np.ndarray) -> tuple[float, float] | None:
    """(RMS, max) nearest-point distance of ink points to the commanded path; None if empty."""
    if len(ink_mm) == 0 or len(commanded_mm) == 0:
        return None
    d, _ = cKDTree(commanded_mm).query(ink_mm)
    return float(np.sqrt(np.mean(d**2))), float(np.max(d))


def coverage_share(ink_mm: np.ndarray, commanded_mm: np.ndarray, cover_mm: float = 1.0) -> float:
    """Share of commanded points that have ink within cover_mm."""
    if len(commanded_mm) == 0:
        return 1.0
    if len(ink_mm) == 0:
        return 0.0
    d, _ = cKDTree(ink_mm).query(commanded_mm)
    return float(np.mean(d <= cover_mm))


def force_in_band_share(
    force_n: np.ndarray, regulated: np.ndarray, target_n: float, band: float = 0.25
) -> float | None:
    """Share of regulated (pen-down) steps with |f − f*| <= band·f*; None if there are none."""
    sel = np.asarray(regulated, bool)
    if not sel.any():
        return None
    return float(np.mean(np.abs(force_n[sel] - target_n) <= band * target_n))

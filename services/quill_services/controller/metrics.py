"""Figures of a write: ink-to-command distance, force-in-band share.

Ink error: for every ink point, the distance to the nearest point of the commanded pen-down
path (1 kHz samples, ≤ 0.1 mm apart at writing speeds); RMS and max over ink points.
Coverage: the share of commanded points with ink within `cover_mm` (ink that never came
scores 0 here even though its RMS is undefined).
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree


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

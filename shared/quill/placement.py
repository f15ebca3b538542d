"""Place normalized strokes as a trajectory in millimetres with time stamps (design.md shape)."""

from __future__ import annotations

from functools import lru_cache

import numpy as np

from quill.messages.trajectory import Trajectory

__all__ = ["PEN_UP_GAP_S", "place"]

PEN_UP_GAP_S = 0.25  # time between strokes when the source gives none


def place(
    char: str,
    strokes: list[np.ndarray],
    durations: np.ndarray,
    scale_mm: float,
    height_mm: float | None = None,
    speed: float = 1.0,
    covs: list[np.ndarray] | None = None,
) -> Trajectory:
    """Strokes (n_i, 2) normalized -> mm, y up, origin at the lower left of the character.

    height_mm rescales so the character is that tall; speed > 1 writes faster. covs are
    per-point 2x2 normalized covariances, scaled to mm^2 alongside.
    """
    pts = np.concatenate(strokes)
    lo = np.minimum.reduce(pts, axis=0)  # pts.min(axis=0) without its Python wrapper
    k = scale_mm
    if height_mm is not None:
        k = height_mm / max(float(np.ptp(pts[:, 1])), 1e-9)
    out, t0 = [], 0.0
    for i, s in enumerate(strokes):
        T = float(durations[i]) / speed
        t = t0 + T * _unit_grid(len(s))
        mm = (s - lo) * k
        cov = None
        if covs is not None:
            c = np.asarray(covs[i]) * k * k
            cov = np.column_stack([c[:, 0, 0], c[:, 0, 1], c[:, 1, 1]])
        out.append((t, mm[:, 0], mm[:, 1], cov))
        t0 = t[-1] + PEN_UP_GAP_S / speed
    return Trajectory.from_points(char, out)


@lru_cache(maxsize=64)
def _unit_grid(n: int) -> np.ndarray:
    """np.linspace(0, 1, n), made once per n (read-only)."""
    grid = np.linspace(0.0, 1.0, n)
    grid.flags.writeable = False
    return grid

"""Ink on the sheet: wherever the normal force exceeds a threshold, the tip leaves a trace.

Traces are strokes of points in paper millimetres (y up, the sheet's lower-left corner as
origin). A point is stored once the tip has moved `min_step_mm` since the last one; the length
inked while the plan says "pen up" is accumulated from every step, so nothing is missed.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np


@dataclass
class InkStroke:
    """One continuous trace: times s and positions mm."""

    t: list[float] = field(default_factory=list)
    x: list[float] = field(default_factory=list)
    y: list[float] = field(default_factory=list)

    def arrays(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        return np.asarray(self.t), np.asarray(self.x), np.asarray(self.y)

    def length_mm(self) -> float:
        return float(np.sum(np.hypot(np.diff(self.x), np.diff(self.y)))) if self.x else 0.0


class InkRecorder:
    """Feed it the tip every step; it keeps the ink strokes and the ink laid while pen-up."""

    def __init__(self, threshold_n: float = 0.5, min_step_mm: float = 0.05) -> None:
        self.threshold_n = threshold_n
        self.min_step_mm = min_step_mm
        self.strokes: list[InkStroke] = []
        self.between_strokes_mm = 0.0
        self._inking = False
        self._last = (0.0, 0.0)  # last stored point
        self._prev = (0.0, 0.0)  # previous step's tip

    def step(self, t: float, x_mm: float, y_mm: float, force_n: float, planned_down: bool) -> bool:
        """Record one step; return True if ink is being laid."""
        if force_n <= self.threshold_n:
            self._inking = False
            return False
        if not self._inking:
            self.strokes.append(InkStroke([t], [x_mm], [y_mm]))
            self._inking = True
            self._last = (x_mm, y_mm)
            self._prev = (x_mm, y_mm)
            return True
        px, py = self._prev
        if not planned_down:
            self.between_strokes_mm += math.hypot(x_mm - px, y_mm - py)
        self._prev = (x_mm, y_mm)
        lx, ly = self._last
        if math.hypot(x_mm - lx, y_mm - ly) >= self.min_step_mm:
            s = self.strokes[-1]
            s.t.append(t)
            s.x.append(x_mm)
            s.y.append(y_mm)
            self._last = (x_mm, y_mm)
        return True

    def points_mm(self) -> np.ndarray:
        """All stored ink points, (n, 2) mm."""
        if not self.strokes:
            return np.zeros((0, 2))
        return np.concatenate([np.column_stack([s.x, s.y]) for s in self.strokes])

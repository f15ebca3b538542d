"""Fixtures for the controller tests: one Writer (real Pinocchio, real Baxter URDF) per session."""

from __future__ import annotations

import numpy as np
import pytest
from quill.messages.trajectory import StrokeMsg, Trajectory


@pytest.fixture(scope="session")
def writer():
    from quill_services.controller.writer import Writer

    return Writer()


def _min_jerk(n: int) -> np.ndarray:
    s = np.linspace(0.0, 1.0, n)
    return 10 * s**3 - 15 * s**4 + 6 * s**5


@pytest.fixture(scope="session")
def line_traj() -> Trajectory:
    """A 40 mm horizontal line in 0.8 s (rest to rest)."""
    t = np.linspace(0.0, 0.8, 81)
    x = 40.0 * _min_jerk(81)
    return Trajectory(char="-", strokes=[StrokeMsg.from_arrays(t, x, np.full(81, 5.0))])


@pytest.fixture(scope="session")
def circle_traj() -> Trajectory:
    """A circle of radius 15 mm in 1.5 s (100 Hz points)."""
    t = np.linspace(0.0, 1.5, 151)
    th = 2 * np.pi * _min_jerk(151)
    return Trajectory(
        char="o", strokes=[StrokeMsg.from_arrays(t, 15 + 15 * np.cos(th), 15 + 15 * np.sin(th))]
    )


@pytest.fixture(scope="session")
def plus_traj() -> Trajectory:
    """Two strokes (a '+', 30 mm), with a learned-like covariance on each point."""
    t = np.linspace(0.0, 0.6, 61)
    s = 30.0 * _min_jerk(61)
    cov = np.column_stack([np.full(61, 1.0), np.zeros(61), np.linspace(0.2, 4.0, 61)])
    h = StrokeMsg.from_arrays(t, s, np.full(61, 15.0), cov)
    v = StrokeMsg.from_arrays(t + 1.0, np.full(61, 15.0), 30.0 - s, cov[::-1])
    return Trajectory(char="+", strokes=[h, v])

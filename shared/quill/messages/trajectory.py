"""Trajectory shape used everywhere: datasets, synthesizer output, controller input, ink.

Limits of a decoded `Trajectory` (reply codes in quill.messages.base):
- at most MAX_STROKES strokes, MAX_POINTS_PER_STROKE points per stroke and
  MAX_POINTS_PER_LETTER points in all (`too_large`);
- from its first to its last time stamp at most MAX_LETTER_S seconds (`too_long`): a
  handwritten letter takes about 1 s, the slowest synthesis (speed 0.1) about 30 s.
"""

from __future__ import annotations

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, PrivateAttr, model_validator

from quill.messages.base import Message, construct, limit_error

__all__ = [
    "MAX_POINTS_PER_STROKE",
    "MAX_STROKES",
    "MAX_POINTS_PER_LETTER",
    "MAX_LETTER_S",
    "StrokeMsg",
    "letter_span_s",
    "check_letter_bounds",
    "Trajectory",
]

MAX_POINTS_PER_STROKE = 20_000
MAX_STROKES = 64
MAX_POINTS_PER_LETTER = 20_000
MAX_LETTER_S = 60.0


class StrokeMsg(BaseModel):
    """One stroke: `t` s from the character start, `x`, `y` mm (y up, origin lower left).

    `cov` optionally gives the learned 2x2 position covariance per point as
    [sxx, sxy, syy] in mm^2 (the controller turns it into stiffness).
    """

    model_config = ConfigDict(extra="forbid")
    t: list[float] = Field(max_length=MAX_POINTS_PER_STROKE)
    x: list[float] = Field(max_length=MAX_POINTS_PER_STROKE)
    y: list[float] = Field(max_length=MAX_POINTS_PER_STROKE)
    pressure: list[float] | None = Field(default=None, max_length=MAX_POINTS_PER_STROKE)
    cov: list[tuple[float, float, float]] | None = Field(
        default=None, max_length=MAX_POINTS_PER_STROKE
    )

    @model_validator(mode="after")
    def _check(self) -> StrokeMsg:
        n = len(self.x)
        if n < 2:
            raise ValueError("a stroke needs at least 2 points")
        for name in ("t", "y", "pressure", "cov"):
            v = getattr(self, name)
            if v is not None and len(v) != n:
                raise ValueError(f"stroke field {name!r} has {len(v)} values, x has {n}")
        arr = np.asarray([self.t, self.x, self.y], dtype=float)
        if not np.isfinite(arr).all():
            raise ValueError("stroke values must be finite numbers")
        if np.any(np.diff(self.t) < 0):
            raise ValueError("stroke time stamps must not decrease")
        return self

    @classmethod
    def from_arrays(
        cls, t: np.ndarray, x: np.ndarray, y: np.ndarray, cov: np.ndarray | None = None
    ) -> StrokeMsg:
        c = None if cov is None else [tuple(r) for r in np.asarray(cov, float).tolist()]
        return cls(
            t=np.asarray(t, float).tolist(),
            x=np.asarray(x, float).tolist(),
            y=np.asarray(y, float).tolist(),
            cov=c,
        )


def letter_span_s(strokes: list[StrokeMsg]) -> float:
    """Seconds from the first to the last time stamp of a letter's strokes (0 if none)."""
    if not strokes:
        return 0.0
    first = min(s.t[0] for s in strokes if s.t)
    last = max(s.t[-1] for s in strokes if s.t)
    return float(last - first)


def check_letter_bounds(strokes: list[StrokeMsg]) -> None:
    """Raise a limit error (`too_large`, `too_long`) for a letter over the module's limits."""
    points = sum(len(s.x) for s in strokes)
    if points > MAX_POINTS_PER_LETTER:
        raise limit_error(
            "too_large",
            f"the letter has {points} points; at most {MAX_POINTS_PER_LETTER} "
            "(resample it more coarsely)",
        )
    span = letter_span_s(strokes)
    if span > MAX_LETTER_S:
        raise limit_error(
            "too_long",
            f"the letter lasts {span:.4g} s; at most {MAX_LETTER_S:g} s "
            "(are the time stamps in seconds?)",
        )


class Trajectory(Message):
    """A written character: its strokes in order, in mm."""

    SCHEMA = "quill.Trajectory"
    char: str = ""
    strokes: list[StrokeMsg] = Field(min_length=1, max_length=MAX_STROKES)
    # The arrays `from_points` built it from, so a binary encoder (quill.messages.synth_binary)
    # packs them as they are instead of converting the lists back; None otherwise.
    _points: list | None = PrivateAttr(default=None)

    @model_validator(mode="after")
    def _bounded(self) -> Trajectory:
        check_letter_bounds(self.strokes)
        return self

    @property
    def duration_s(self) -> float:
        """From the first to the last time stamp, s."""
        return letter_span_s(self.strokes)

    @classmethod
    def from_points(
        cls, char: str, strokes: list[tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray | None]]
    ) -> Trajectory:
        """Build from finite arrays made in this process (t, x, y, cov (n, 3)), unvalidated.

        For the synthesizer's hot path: pydantic validation of 100-point lists costs more than
        the synthesis. Anything decoded from the wire goes through `from_json` instead.
        """
        out = [
            construct(
                StrokeMsg,
                t=t.tolist(),
                x=x.tolist(),
                y=y.tolist(),
                pressure=None,
                cov=None if c is None else [tuple(r) for r in c.tolist()],
            )
            for t, x, y, c in strokes
        ]
        traj = construct(cls, char=char, strokes=out)
        traj._points = strokes
        return traj

"""Trajectory shape used everywhere: datasets, synthesizer output, controller input, ink."""

from __future__ import annotations

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, model_validator

from shared.messages.base import Message
from shared.samples import Stroke

MAX_POINTS_PER_STROKE = 20_000
MAX_STROKES = 64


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

    def to_stroke(self) -> Stroke:
        p = None if self.pressure is None else np.asarray(self.pressure, float)
        return Stroke(
            x=np.asarray(self.x, float),
            y=np.asarray(self.y, float),
            t=np.asarray(self.t, float),
            pressure=p,
        )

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


class Trajectory(Message):
    """A written character: its strokes in order, in mm."""

    SCHEMA = "quill.Trajectory"
    char: str = ""
    strokes: list[StrokeMsg] = Field(min_length=1, max_length=MAX_STROKES)

    @classmethod
    def from_points(
        cls, char: str, strokes: list[tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray | None]]
    ) -> Trajectory:
        """Build from finite arrays made in this process (t, x, y, cov (n, 3)), unvalidated.

        For the synthesizer's hot path: pydantic validation of 100-point lists costs more than
        the synthesis. Anything decoded from the wire goes through `from_json` instead.
        """
        out = [
            StrokeMsg.model_construct(
                t=t.tolist(),
                x=x.tolist(),
                y=y.tolist(),
                pressure=None,
                cov=None if c is None else [tuple(r) for r in c.tolist()],
            )
            for t, x, y, c in strokes
        ]
        return cls.model_construct(
            schema_=cls.SCHEMA, schema_version=cls.SCHEMA_VERSION, char=char, strokes=out
        )

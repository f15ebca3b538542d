"""Stroke-order checks: a child's letter in (`OrderCheckRequest`), the verdict out (the reply).

The reply is what a tutor page shows: whether the stroke count, order and direction are the
ways people write the letter, where it started, the most likely intended way and a score
(quill.stroke_order computes it; quill.wire converts it to this reply).
"""

from __future__ import annotations

from pydantic import Field, field_validator

from quill.messages.base import Message
from quill.messages.synth import check_char
from quill.messages.trajectory import Trajectory

__all__ = ["OrderCheckRequest", "IntendedWay", "OrderCheckReply"]


class OrderCheckRequest(Message):
    """Check how `letter` (its strokes in writing order, mm, y up) was written as `char`."""

    SCHEMA = "quill.OrderCheckRequest"
    char: str = Field(min_length=1, max_length=1)
    letter: Trajectory

    @field_validator("char")
    @classmethod
    def _char(cls, value: str) -> str:
        return check_char(value)


class IntendedWay(Message):
    """The most likely intended way: `order[i]` is the stroke (1-based, as written) to write
    i-th; `reversed` the strokes (1-based, as written) to draw the other way."""

    SCHEMA = "quill.IntendedWay"
    order: list[int]
    reversed: list[int] = Field(default_factory=list)
    start: tuple[float, float]
    start_label: str


class OrderCheckReply(Message):
    """The verdict on one letter (positions in its box, (0, 0) lower left to (1, 1) upper right)."""

    SCHEMA = "quill.OrderCheckReply"
    char: str
    ok: bool
    n_strokes: int
    count_ok: bool
    usual_counts: dict[int, float]
    order_ok: bool | None = None
    direction_ok: bool | None = None
    score: float = Field(ge=0.0, le=1.0)
    start: tuple[float, float]
    start_label: str
    intended: IntendedWay | None = None
    message: str
    model_version: int = 0

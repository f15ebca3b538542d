"""Synthesis requests and replies: `quill/synth` (JSON) and `quill/synth/<char>?...` (selector).

Limits of a `SynthRequest` (reply codes in quill.messages.base):
- `count` 1..MAX_COUNT letters (`too_large` above);
- `speed` MIN_SPEED..MAX_SPEED times the natural pace (`out_of_range`): a letter at speed s
  lasts 1/s of its natural time, so 0.1 makes a letter of about 10-30 s, never more than
  quill.messages.trajectory.MAX_LETTER_S (the synthesizer refuses it `too_long` otherwise);
- `height_mm` MIN_HEIGHT_MM..MAX_HEIGHT_MM, the letter's bounding-box height (`out_of_range`);
- at most MAX_DEFORMITIES deformities, seeds 0..MAX_SEED; a deformity's kind is one of
  DEFORMITY_KINDS, its amount in [0, 1] ([-1, 1] for TWO_SIDED_KINDS) (`check_deformity`;
  quill.deformities builds on these, quill.wire converts a `DeformSpec` to its `Deformity`).
"""

from __future__ import annotations

import math

from pydantic import BaseModel, ConfigDict, Field, field_validator, model_validator

from quill.keys import char_segment
from quill.messages.base import Message, limit_error
from quill.messages.trajectory import Trajectory

__all__ = [
    "MAX_COUNT",
    "MAX_DEFORMITIES",
    "MAX_SEED",
    "MIN_HEIGHT_MM",
    "MAX_HEIGHT_MM",
    "MIN_SPEED",
    "MAX_SPEED",
    "DEFORMITY_KINDS",
    "TWO_SIDED_KINDS",
    "DISCRETE_KINDS",
    "check_char",
    "check_deformity",
    "DeformSpec",
    "SynthRequest",
    "SynthReply",
]

MAX_COUNT = 64  # letters per request: bounds the work and the reply size
MAX_DEFORMITIES = 16
MAX_SEED = 2**63 - 1
MIN_HEIGHT_MM = 1.0
MAX_HEIGHT_MM = 300.0
MIN_SPEED = 0.1
MAX_SPEED = 10.0

# The deformity kinds, in the order they compose (see quill.deformities for what each does).
DEFORMITY_KINDS = (
    "proportion",
    "alignment",
    "curvature",
    "continuity",
    "slant",
    "placement",
    "size",
    "order",
    "direction",
)
TWO_SIDED_KINDS = frozenset({"proportion", "curvature", "size"})  # amounts in [-1, 1]
# Discrete kinds: applied when amount >= 0.5, none below (a step, so still monotone).
DISCRETE_KINDS = frozenset({"order", "direction"})


def check_char(value: str) -> str:
    """One printable, non-space symbol (what a key segment can name)."""
    char_segment(value)  # raises KeyExprError (a ValueError) with a clear message
    return value


def check_deformity(kind: str, amount: float, target: int | None) -> None:
    """Raise ValueError unless `kind` is known, `amount` finite and in range, `target` >= 0."""
    if kind not in DEFORMITY_KINDS:
        raise ValueError(f"unknown deformity {kind!r}; choose from {', '.join(DEFORMITY_KINDS)}")
    lo = -1.0 if kind in TWO_SIDED_KINDS else 0.0
    if not (lo <= amount <= 1.0) or not math.isfinite(amount):
        raise ValueError(f"deformity {kind} amount must be in [{lo:g}, 1], got {amount}")
    if target is not None and target < 0:
        raise ValueError(f"deformity {kind} target must be >= 0")


class DeformSpec(BaseModel):
    """One named deformity: `kind` (DEFORMITY_KINDS), `amount`, optional `target`."""

    model_config = ConfigDict(extra="forbid", strict=True)
    kind: str = Field(min_length=1, max_length=32)
    amount: float
    target: int | None = Field(default=None, ge=0, le=64)

    @model_validator(mode="after")
    def _check(self) -> DeformSpec:
        check_deformity(self.kind, float(self.amount), self.target)
        return self


class SynthRequest(Message):
    """Ask for `count` letters `char`, optionally deformed, sized and seeded (reproducible)."""

    SCHEMA = "quill.SynthRequest"
    model_config = ConfigDict(strict=True)
    char: str = Field(min_length=1, max_length=1)
    count: int = Field(default=1, ge=1, le=MAX_COUNT)
    seed: int | None = Field(default=None, ge=0, le=MAX_SEED)
    deform: list[DeformSpec] = Field(default_factory=list, max_length=MAX_DEFORMITIES)
    height_mm: float | None = Field(
        default=None, description=f"letter height, {MIN_HEIGHT_MM:g}..{MAX_HEIGHT_MM:g} mm"
    )
    speed: float = Field(
        default=1.0, description=f"times the natural pace, {MIN_SPEED:g}..{MAX_SPEED:g}"
    )

    @field_validator("char")
    @classmethod
    def _char(cls, value: str) -> str:
        return check_char(value)

    @field_validator("height_mm", "speed")
    @classmethod
    def _bounded(cls, value: float | None, info) -> float | None:
        if value is None:
            return None
        if not math.isfinite(value):
            raise ValueError("must be a finite number")
        lo, hi, unit = (
            (MIN_SPEED, MAX_SPEED, "x")
            if info.field_name == "speed"
            else (MIN_HEIGHT_MM, MAX_HEIGHT_MM, " mm")
        )
        if not lo <= value <= hi:
            raise limit_error(
                "out_of_range",
                f"{info.field_name}={value:g} is outside {lo:g}..{hi:g}{unit}",
            )
        return value


class SynthReply(Message):
    """The letters, and which model (version, content hash) drew them."""

    SCHEMA = "quill.SynthReply"
    char: str
    model_version: int
    model_hash: str
    seed: int | None = None
    deform: list[DeformSpec] = Field(default_factory=list, max_length=MAX_DEFORMITIES)
    trajectories: list[Trajectory] = Field(max_length=MAX_COUNT)
    compute_ms: float = 0.0

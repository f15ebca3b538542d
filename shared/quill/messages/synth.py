"""Synthesis requests and replies: `quill/synth` (JSON) and `quill/synth/<char>?...` (selector).

Limits of a `SynthRequest` (reply codes in quill.messages.base):
- `count` 1..MAX_COUNT letters (`too_large` above);
- `speed` MIN_SPEED..MAX_SPEED times the natural pace (`out_of_range`): a letter at speed s
  lasts 1/s of its natural time, so 0.1 makes a letter of about 10-30 s, never more than
  quill.messages.trajectory.MAX_LETTER_S (the synthesizer refuses it `too_long` otherwise);
- `height_mm` MIN_HEIGHT_MM..MAX_HEIGHT_MM, the letter's bounding-box height (`out_of_range`);
- a word (`word` instead of `char`): 1..MAX_WORD_LETTERS letters (`too_large` above), each a
  letter; `height_mm` is then its x-height; a deformity's `index` names one of its letters
  (from 0; none: every letter), only in a word request;
- at most MAX_DEFORMITIES deformities, seeds 0..MAX_SEED; a deformity's kind is one of
  DEFORMITY_KINDS, its amount in [0, 1] ([-1, 1] for TWO_SIDED_KINDS) (`check_deformity`;
  quill.deformities builds on these, quill.wire converts a `DeformSpec` to its `Deformity`).

The reply is JSON unless the request asks `encoding="binary"` (quill.messages.synth_binary:
float32 arrays behind a JSON header); each point's covariance comes only with `cov=True`.
"""

from __future__ import annotations

import math
from typing import Literal

from pydantic import BaseModel, ConfigDict, Field, field_validator, model_validator

from quill.keys import char_segment, writer_segment
from quill.messages.base import Message, limit_error
from quill.messages.trajectory import Trajectory

__all__ = [
    "MAX_COUNT",
    "MAX_WORD_LETTERS",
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
    "ENCODINGS",
    "WordLetters",
]

MAX_COUNT = 64  # letters per request: bounds the work and the reply size
MAX_WORD_LETTERS = 16  # letters of a word request
MAX_DEFORMITIES = 16
MAX_SEED = 2**63 - 1
MIN_HEIGHT_MM = 1.0
MAX_HEIGHT_MM = 300.0
MIN_SPEED = 0.1
MAX_SPEED = 10.0
ENCODINGS = ("json", "binary")  # of the reply: quill.messages.synth_binary for "binary"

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
    """One named deformity: `kind` (DEFORMITY_KINDS), `amount`, optional `target`; in a word
    request, optionally the `index` of the one letter it deforms."""

    model_config = ConfigDict(extra="forbid", strict=True)
    kind: str = Field(min_length=1, max_length=32)
    amount: float
    target: int | None = Field(default=None, ge=0, le=64)
    index: int | None = Field(default=None, ge=0, lt=MAX_WORD_LETTERS)

    @model_validator(mode="after")
    def _check(self) -> DeformSpec:
        check_deformity(self.kind, float(self.amount), self.target)
        return self


class SynthRequest(Message):
    """Ask for `count` letters `char` (or words `word`), optionally deformed, sized and seeded
    (reproducible)."""

    SCHEMA = "quill.SynthRequest"
    model_config = ConfigDict(strict=True)
    char: str = Field(default="", max_length=1)
    word: str | None = Field(
        default=None, min_length=1, description=f"a word of 1..{MAX_WORD_LETTERS} letters"
    )
    join: bool = Field(default=False, description="word: join letters where people do")
    count: int = Field(default=1, ge=1, le=MAX_COUNT)
    seed: int | None = Field(default=None, ge=0, le=MAX_SEED)
    deform: list[DeformSpec] = Field(default_factory=list, max_length=MAX_DEFORMITIES)
    height_mm: float | None = Field(
        default=None, description=f"letter height, {MIN_HEIGHT_MM:g}..{MAX_HEIGHT_MM:g} mm"
    )
    speed: float = Field(
        default=1.0, description=f"times the natural pace, {MIN_SPEED:g}..{MAX_SPEED:g}"
    )
    encoding: Literal["json", "binary"] = Field(
        default="json", description="reply as JSON, or binary (quill.messages.synth_binary)"
    )
    cov: bool = Field(default=False, description="include each point's 2x2 covariance")
    # --- write in my style (issue 16.3): draw with that writer's adapted models
    writer: str | None = Field(
        default=None,
        description="a writer id (quill.keys.writer_segment): their adapted models, or the "
        "general ones with `writer_model` false in the reply when they have none",
    )

    @field_validator("writer")
    @classmethod
    def _writer(cls, value: str | None) -> str | None:
        return None if value is None else writer_segment(value)

    # --- end write in my style

    @field_validator("char")
    @classmethod
    def _char(cls, value: str) -> str:
        return check_char(value) if value else value

    @field_validator("word")
    @classmethod
    def _word(cls, value: str | None) -> str | None:
        if value is None:
            return None
        if len(value) > MAX_WORD_LETTERS:
            raise limit_error(
                "too_large", f"the word has {len(value)} letters; at most {MAX_WORD_LETTERS}"
            )
        bad = [c for c in value if not c.isalpha()]
        if bad:
            raise ValueError(f"a word is letters only; {bad[0]!r} in {value!r} is not a letter")
        for c in value:
            check_char(c)
        return value

    @model_validator(mode="after")
    def _one_of(self) -> SynthRequest:
        if bool(self.char) == (self.word is not None):
            raise ValueError("give exactly one of `char` (a letter) or `word`")
        for d in self.deform:
            if d.index is None:
                continue
            if self.word is None:
                raise ValueError("a deformity `index` names a letter of a `word` request")
            if d.index >= len(self.word):
                raise ValueError(
                    f"deformity {d.kind} index {d.index} is outside {self.word!r} "
                    f"({len(self.word)} letters, index 0..{len(self.word) - 1})"
                )
        return self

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


class WordLetters(BaseModel):
    """A synthesized word's letters: each alone in the word's frame (cut at the known letter
    boundaries, no connecting strokes), which boundaries were joined, baseline and x-height."""

    model_config = ConfigDict(extra="forbid")
    letters: list[Trajectory] = Field(max_length=MAX_WORD_LETTERS)
    joined: list[bool] = Field(default_factory=list, max_length=MAX_WORD_LETTERS)
    baseline_mm: float = 0.0
    x_height_mm: float = 0.0
    model_versions: dict[str, int] = Field(default_factory=dict)


class SynthReply(Message):
    """The letters (or words), and which model (version, content hash) drew them; for a word
    `model_hash` is over its letters' hashes and `words` has one WordLetters per word."""

    SCHEMA = "quill.SynthReply"
    char: str
    word: str | None = None
    model_version: int
    model_hash: str
    seed: int | None = None
    deform: list[DeformSpec] = Field(default_factory=list, max_length=MAX_DEFORMITIES)
    trajectories: list[Trajectory] = Field(max_length=MAX_COUNT)
    words: list[WordLetters] = Field(default_factory=list, max_length=MAX_COUNT)
    compute_ms: float = 0.0
    # --- write in my style: the writer asked for, whether their adapted model drew (every
    # letter of a word), and why not when it did not (the general model drew instead)
    writer: str | None = None
    writer_model: bool = False
    note: str = Field(default="", max_length=1024)

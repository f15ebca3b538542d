"""New demonstrations on `quill/demo/<char>` (put or query), their acks and rejections.

A demonstration may carry its source's Ed25519 `signature` (quill.signing) over
`signed_bytes()`, the canonical JSON of every other field: a learner that trusts source keys
(`QUILL_DEMO_TRUSTED_KEYS`) takes only demonstrations signed by the key of the source they
name, so the source (and the rate limit kept per source) is authenticated, not claimed.
"""

from __future__ import annotations

import json
from typing import Literal

from pydantic import Field, field_validator, model_validator

from quill.keys import writer_segment
from quill.messages.base import Message
from quill.messages.synth import check_char
from quill.messages.trajectory import StrokeMsg

__all__ = [
    "MAX_DEMO_STROKES",
    "MAX_DEMO_BYTES",
    "NAME_PATTERN",
    "SOURCE_PATTERN",
    "REQUEST_ID_PATTERN",
    "DemoSignature",
    "Demonstration",
    "DemoAck",
    "DemoRejected",
    "DemoSummary",
]

MAX_DEMO_STROKES = 16
MAX_DEMO_BYTES = 1024 * 1024  # a demonstration payload larger than this is refused unread
NAME_PATTERN = r"^[A-Za-z0-9][A-Za-z0-9 ._@:+-]{0,63}$"
SOURCE_PATTERN = r"^[a-z][a-z0-9_-]{0,31}$"
REQUEST_ID_PATTERN = r"^[A-Za-z0-9._:-]{0,64}$"


class DemoSignature(Message):
    """Ed25519 signature of a demonstration by its source's key (`key`: the key's id)."""

    SCHEMA = "quill.DemoSignature"
    alg: Literal["ed25519"] = "ed25519"
    key: str = Field(pattern=r"^[0-9a-f]{16}$")
    value: str = Field(min_length=1, max_length=128)


class Demonstration(Message):
    """One written example of `char` (mm, y up, `t` in s) with who wrote it and from where."""

    SCHEMA = "quill.Demonstration"
    char: str = Field(min_length=1, max_length=1)
    strokes: list[StrokeMsg] = Field(min_length=1, max_length=MAX_DEMO_STROKES)
    writer: str = Field(default="unknown", pattern=NAME_PATTERN)
    source: str = Field(default="tablet", pattern=SOURCE_PATTERN)
    session: str | None = Field(default=None, pattern=NAME_PATTERN)
    note: str | None = Field(default=None, max_length=512)
    time_ns: int = Field(default=0, ge=0)  # sender's wall clock, for provenance
    # Set by the client (a uuid) for exactly-once delivery: the learner answers a repeated id
    # with the first outcome and stores nothing new. Empty: no such guarantee.
    request_id: str = Field(default="", pattern=REQUEST_ID_PATTERN)
    signature: DemoSignature | None = None  # by the source's key (see the module docstring)
    # One of `writer`'s own letters for their style (issue 16.3): the learner keeps it in that
    # writer's store only (never in the general model) and adapts their models to it;
    # `writer` must then be a writer id (quill.keys.writer_segment), a pseudonym, not a name.
    adapt: bool = False

    @model_validator(mode="after")
    def _adapt_writer(self) -> Demonstration:
        if self.adapt:
            writer_segment(self.writer)  # KeyExprError (a ValueError) saying what is allowed
        return self

    @field_validator("char")
    @classmethod
    def _char(cls, value: str) -> str:
        return check_char(value)

    def signed_bytes(self) -> bytes:
        """What the signature covers: canonical JSON of every field but `signature`."""
        # `adapt` only when set: a demonstration signed before the field existed still verifies
        exclude = {"signature"} if self.adapt else {"signature", "adapt"}
        body = self.model_dump(mode="json", by_alias=True, exclude=exclude)
        return json.dumps(body, sort_keys=True, separators=(",", ":")).encode()


class DemoAck(Message):
    """A demonstration was stored (`accepted`) or was already stored (`duplicate`)."""

    SCHEMA = "quill.DemoAck"
    demo_id: str = Field(max_length=64)
    char: str = Field(max_length=1)
    status: Literal["accepted", "duplicate"]
    n_demos: int  # accepted demonstrations of this character, this one included
    current_version: int  # the version served now
    retrain_queued: bool  # a retrain will publish current_version + 1 (or later)
    request_id: str = Field(default="", max_length=64)  # the demonstration's request id


class DemoRejected(Message):
    """A demonstration changed nothing: `code` and a `message` saying what to fix.

    Identifies the demonstration by its request id, character and source only: events never
    carry the strokes or the writer's name.
    """

    SCHEMA = "quill.DemoRejected"
    key: str = Field(max_length=1024)
    char: str = Field(default="", max_length=1)
    code: str = Field(max_length=64)
    message: str = Field(max_length=4096)
    source: str = Field(default="", max_length=32)
    request_id: str = Field(default="", max_length=64)


class DemoSummary(Message):
    """What an event says of a demonstration request: no strokes, no writer name."""

    SCHEMA = "quill.DemoSummary"
    char: str = Field(default="", max_length=1)
    source: str = Field(default="", max_length=32)
    request_id: str = Field(default="", max_length=64)
    n_strokes: int = 0
    n_points: int = 0

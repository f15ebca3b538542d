"""Recorder control (queries on `quill/recorder/control`) and its status reply.

Flush/ack: a `RecorderControl` may name `after` marks, messages the caller knows were sent
(say the event and the result of its last write, by request id); the recorder then acts
(stop, rotate, flush) only once every mark has been recorded, or after `wait_s`, and its
status lists the marks still `missing`. This is how a client stops a recording without losing
what its services published last: their events leave after their replies.

Also the shapes the recorder itself writes: `PenPlot` (force and stiffness, for plots),
`SnapshotRef` (a model snapshot's version and hash, in place of the snapshot).
"""

from __future__ import annotations

from typing import Annotated, Literal

from pydantic import BaseModel, ConfigDict, Field

from quill.messages.base import Message

__all__ = [
    "HEALTH_OK",
    "HEALTH_WRITE_ERROR",
    "MAX_MARKS",
    "MAX_MARK_IDS",
    "RecordedMark",
    "RecorderControl",
    "RecorderStatus",
    "RecorderProbe",
    "PenPlot",
    "SnapshotRef",
]

HEALTH_OK = 0
HEALTH_WRITE_ERROR = 1
MAX_MARKS = 16
MAX_MARK_IDS = 1024
REQUEST_ID = r"^[A-Za-z0-9._:-]{1,128}$"


class RecordedMark(BaseModel):
    """Messages that must be in the recording: on keys matching `key` (a key expression), at
    least `count` of this session, and one for each of `request_ids` (the message's
    `request_id`, or its `request.request_id` for an event)."""

    model_config = ConfigDict(extra="forbid")
    key: str = Field(min_length=1, max_length=1024, pattern=r"^quill/[^?#$]*$")
    count: int = Field(default=0, ge=0, le=10_000_000)
    request_ids: list[Annotated[str, Field(pattern=REQUEST_ID)]] = Field(
        default_factory=list, max_length=MAX_MARK_IDS
    )

    def describe(self) -> str:
        ids = f" ids {','.join(self.request_ids[:3])}" if self.request_ids else ""
        more = "..." if len(self.request_ids) > 3 else ""
        return f"{self.key} (count >= {self.count}{ids}{more})"


class RecorderControl(Message):
    """Ask the recorder to start, stop, rotate or flush a session, or report its status.

    With `after` marks the action waits (at most `wait_s`) until they are all recorded;
    `flush` writes everything recorded so far to disk, so a reader sees it.
    """

    SCHEMA = "quill.RecorderControl"
    action: Literal["start", "stop", "rotate", "flush", "status"] = "status"
    label: str = Field(default="", max_length=64, pattern=r"^[A-Za-z0-9_.-]*$")
    after: list[RecordedMark] = Field(default_factory=list, max_length=MAX_MARKS)
    wait_s: float = Field(default=10.0, ge=0.0, le=60.0)


class RecorderStatus(Message):
    """Recorder state; `health` is 0 when fine, non-zero after a write error (`last_error`)."""

    SCHEMA = "quill.RecorderStatus"
    recording: bool
    session_id: str = ""
    path: str = ""
    messages: int = 0
    bytes: int = 0
    dropped: int = 0
    raw: int = 0
    files: list[str] = Field(default_factory=list)
    health: int = HEALTH_OK
    last_error: str = ""
    missing: list[str] = Field(default_factory=list)  # `after` marks not recorded in time
    waited_ms: float = 0.0  # how long the action waited for its marks


class RecorderProbe(Message):
    """A numbered probe message for recorder benchmarks and tests (`pad` sets its size)."""

    SCHEMA = "quill.RecorderProbe"
    seq: int = Field(ge=0)
    sent_ns: int = 0
    pad: str = Field(default="", max_length=65536)


class PenPlot(Message):
    """Force and stiffness at the pen, one sample per pen state (recorded for plots).

    Derived by the recorder from `quill.controller.PenState`: `t` s of robot time from the
    write's start, normal force and its target in N, in-plane stiffness N/m (`k_xx`, `k_xy`,
    `k_yy` of the commanded 2x2 matrix, `k_major`/`k_minor` its eigenvalues).
    """

    SCHEMA = "quill.PenPlot"
    request_id: str = ""
    t: float
    force_n: float
    inking: bool
    k_xx: float = 0.0
    k_xy: float = 0.0
    k_yy: float = 0.0
    k_major: float = 0.0
    k_minor: float = 0.0


class SnapshotRef(Message):
    """A model snapshot as recorded: which one (version, content hash), never the model."""

    SCHEMA = "quill.SnapshotRef"
    char: str = Field(default="", max_length=1)
    version: int = 0
    hash: str = Field(default="", max_length=64)
    n_train: int = 0
    created: float = 0.0
    schema_of: str = Field(default="", max_length=128)  # the snapshot message's schema
    payload_bytes: int = 0  # size of the snapshot message left out

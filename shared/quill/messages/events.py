"""Error replies and the event every request-reply publishes on `quill/events/<service>/<what>`."""

from __future__ import annotations

from typing import Any

from pydantic import Field

from quill.messages.base import Message

__all__ = ["ErrorReply", "Event", "ServiceFault", "ServiceStatus", "Liveliness"]


class ErrorReply(Message):
    """A request failed: a stable `code` and a `message` a person can act on; `retry_in_s`
    when asking again later should work (code `loading`: the model is on its way)."""

    SCHEMA = "quill.ErrorReply"
    code: str = Field(min_length=1, max_length=64)
    message: str = Field(max_length=4096)
    retry_in_s: float | None = Field(default=None, ge=0.0, le=86400.0)


class Event(Message):
    """One handled request: who served it, on which key, what came in and what went out.

    `request`/`reply` hold the decoded JSON messages (None when the request did not decode or
    the body was omitted because it exceeded the event size cap; `omitted` says so).
    """

    SCHEMA = "quill.Event"
    service: str
    what: str
    key: str
    ok: bool
    request: dict[str, Any] | None = None
    reply: dict[str, Any] | None = None
    error: ErrorReply | None = None
    duration_ms: float = 0.0
    time_ns: int = 0
    omitted: list[str] = Field(default_factory=list)
    repeat: bool = False  # a repeated request id, answered with the first outcome


class ServiceFault(Message):
    """A service could not do something it must (event `quill/events/<service>/failed`).

    `stage` says what (`storage` at start, `retrain`, `save`, `snapshot` ...), `message` why
    and what to do; `retry_in_s` when it tries again (None: it does not), `gave_up` after the
    last attempt.
    """

    SCHEMA = "quill.ServiceFault"
    service: str = Field(max_length=64)
    stage: str = Field(max_length=64)
    code: str = Field(default="storage_error", max_length=64)
    char: str = Field(default="", max_length=1)
    message: str = Field(max_length=4096)
    attempt: int = 0
    retry_in_s: float | None = None
    gave_up: bool = False


class ServiceStatus(Message):
    """Whether a service is ready and, when it is not, why (`quill/events/<service>/status`)."""

    SCHEMA = "quill.ServiceStatus"
    service: str = Field(max_length=64)
    ready: bool
    reason: str = Field(default="", max_length=4096)


class Liveliness(Message):
    """A service's liveliness token appeared (`alive`) or vanished; recorded by the recorder."""

    SCHEMA = "quill.Liveliness"
    service: str
    alive: bool

"""The `Event` every handled request publishes on `quill/events/<service>/<what>`.

The event carries the request and the reply as the JSON already encoded for the wire
(spliced in, not re-encoded: a synthesis reply can be megabytes); a body over
`MAX_EVENT_BODY_BYTES` is left out and named in `omitted`.
"""

from __future__ import annotations

import logging
import time

import zenoh

from quill import keys
from quill.messages.base import Message, construct
from quill.messages.events import ErrorReply, Event

__all__ = ["MAX_EVENT_BODY_BYTES", "MAX_EVENT_KEY", "event_json", "publish", "publish_event"]

log = logging.getLogger("quill.transport")

MAX_EVENT_BODY_BYTES = 1024 * 1024
MAX_EVENT_KEY = 2048  # characters of the selector (key and parameters) an event keeps


def event_json(
    service: str,
    what: str,
    key: str,
    request: bytes | None,
    reply: bytes | None,
    error: ErrorReply | None = None,
    duration_ms: float = 0.0,
    *,
    repeat: bool = False,
) -> bytes:
    """The JSON `Event` of one request-reply, `request`/`reply` being encoded messages."""
    omitted: list[str] = []

    def body(name: str, raw: bytes | None) -> bytes:
        if raw is not None and len(raw) > MAX_EVENT_BODY_BYTES:
            omitted.append(name)
            return b"null"
        return b"null" if raw is None else raw

    request_part, reply_part = body("request", request), body("reply", reply)
    # built from values made here (no validation pass: this runs after every reply)
    head = construct(
        Event,
        service=service,
        what=what,
        key=key[:MAX_EVENT_KEY],
        ok=error is None,
        error=error,
        duration_ms=duration_ms,
        time_ns=time.time_ns(),
        omitted=omitted,
        repeat=repeat,
        request=None,
        reply=None,
    ).model_dump_json(by_alias=True, exclude={"request", "reply"})
    return b"".join(
        [head.encode()[:-1], b',"request":', request_part, b',"reply":', reply_part, b"}"]
    )


def publish(session: zenoh.Session, key: str, payload: bytes) -> bool:
    """Put `payload` on `key`; False (logged at debug) if the session is closing."""
    try:
        session.put(key, payload)
        return True
    except zenoh.ZError as exc:  # the session is closing; the reply already went out
        log.debug("%s not published: %s", key, exc)
        return False


def publish_event(
    session: zenoh.Session,
    service: str,
    what: str,
    key: str,
    request: Message | None,
    reply: Message | None,
    error: ErrorReply | None = None,
    duration_ms: float = 0.0,
) -> None:
    """Publish the `Event` of one request-reply on `quill/events/<service>/<what>`."""
    raw_request = None if request is None else request.to_json()
    raw_reply = None if reply is None else reply.to_json()
    event = event_json(service, what, key, raw_request, raw_reply, error, duration_ms)
    publish(session, keys.event(service, what), event)

"""Request/reply: the one helper every service answers with, and `request` for callers.

An `Endpoint` is one kind of request a service answers (`what`, e.g. "synth", "demo"). For
each query (or put) on its keys it

1. decodes the payload with `decode(call)`: by default `request_type.from_json` (empty
   payload = `{}`, size-capped by the type's `MAX_BYTES` or `max_bytes`; pydantic's error
   types give the code: `bad_json`, `invalid`, `too_large`, `too_long`, `out_of_range`);
2. calls `handler(request, key) -> Message`;
3. answers the reply, or an `ErrorReply` built by `error_reply(exc)`: a `QuillError` gives
   its `code` and one-line message, anything else `internal` with the exception's type and
   text (never a traceback; that goes to the log);
4. publishes an `Event` on `quill/events/<service>/<what>` and calls `on_outcome(outcome)`.

With `work=WorkQueue(...)` steps 1-4 run off the zenoh thread, and a full queue answers
`busy` at once. Puts (`Endpoint.on_put`) go the same way with no reply.

`request(session, key, message, reply_type, timeout)` sends one query and decodes the reply,
raising `RequestError` (`.code`: the server's code, or `no_reply`).
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, TypeVar

import zenoh

from quill import keys
from quill.errors import QuillError, one_line
from quill.messages.base import Message, MessageError
from quill.messages.events import ErrorReply
from quill.transport.events import event_json, publish
from quill.transport.work import WorkQueue

__all__ = [
    "Call",
    "Endpoint",
    "Outcome",
    "RequestError",
    "decoder",
    "error_reply",
    "request",
    "serve",
]

log = logging.getLogger("quill.transport")

M = TypeVar("M", bound=Message)
Handler = Callable[[Any, str], Message]
RETRY_UNMATCHED_S = 0.05  # pause between queries that found no queryable at all


class RequestError(MessageError):
    """A request got an error reply (server's code) or no reply at all (`no_reply`)."""

    code = "no_reply"


@dataclass(frozen=True)
class Call:
    """One incoming query or put: the key it came on, its selector parameters, its payload."""

    key: str
    parameters: str = ""
    payload: bytes = b""

    @property
    def selector(self) -> str:
        return f"{self.key}?{self.parameters}" if self.parameters else self.key


@dataclass
class Outcome:
    """What became of one call: the decoded request, the reply (and its JSON) or the error."""

    call: Call
    request: Message | None = None
    reply: Message | None = None
    reply_json: bytes | None = None
    error: ErrorReply | None = None
    duration_ms: float = 0.0

    @property
    def ok(self) -> bool:
        return self.error is None


Decoder = Callable[[Call], Message]


def error_reply(exc: BaseException) -> ErrorReply:
    """The `ErrorReply` of an exception: a QuillError's code and message, else `internal`."""
    if isinstance(exc, QuillError):
        return ErrorReply(code=exc.code, message=exc.message)
    return ErrorReply(code="internal", message=one_line(f"{type(exc).__name__}: {exc}"))


def decoder(request_type: type[Message], max_bytes: int | None = None) -> Decoder:
    """Decode a call's payload as `request_type` (empty = `{}`), at most `max_bytes`."""
    limit = request_type.MAX_BYTES if max_bytes is None else max_bytes

    def decode(call: Call) -> Message:
        if len(call.payload) > limit:
            raise MessageError("too_large", f"{len(call.payload)} bytes; at most {limit}")
        return request_type.from_json(call.payload or b"{}")

    return decode


class Endpoint:
    """One request kind of a service: decode, handle, reply, event (module docstring)."""

    def __init__(
        self,
        session: zenoh.Session,
        service: str,
        what: str,
        handler: Handler,
        *,
        request_type: type[Message] | None = None,
        decode: Decoder | None = None,
        work: WorkQueue | None = None,
        on_outcome: Callable[[Outcome], None] | None = None,
        busy_message: str | None = None,
    ) -> None:
        if decode is None:
            if request_type is None:
                raise TypeError("an Endpoint needs a request_type or a decode function")
            decode = decoder(request_type)
        self.session, self.service, self.what = session, service, what
        self.handler, self.decode, self.work = handler, decode, work
        self.on_outcome = on_outcome
        self.busy_message = busy_message or f"{service} is busy; retry in a moment"

    # -- the steps --

    def handle(self, call: Call) -> Outcome:
        """Decode and handle one call (no reply sent); errors become the outcome's error."""
        started = time.perf_counter()
        outcome = Outcome(call)
        try:
            outcome.request = self.decode(call)
            outcome.reply = self.handler(outcome.request, call.key)
            outcome.reply_json = outcome.reply.to_json()
        except QuillError as exc:
            outcome.error = error_reply(exc)
        except Exception as exc:  # a bug must not take the service down
            log.exception("%s: %s on %s failed", self.service, self.what, call.key)
            outcome.error = error_reply(exc)
        if outcome.error is not None:
            outcome.reply = outcome.reply_json = None
        outcome.duration_ms = (time.perf_counter() - started) * 1e3
        return outcome

    def busy(self, call: Call) -> Outcome:
        """The outcome of a call refused because the work queue is full."""
        return Outcome(call, error=ErrorReply(code="busy", message=self.busy_message))

    def finish(self, outcome: Outcome) -> None:
        """Publish the event of `outcome` and hand it to `on_outcome`."""
        call = outcome.call
        request_json = None if outcome.request is None else outcome.request.to_json()
        event = event_json(
            self.service,
            self.what,
            call.selector,
            request_json,
            outcome.reply_json,
            outcome.error,
            outcome.duration_ms,
        )
        publish(self.session, keys.event(self.service, self.what), event)
        if self.on_outcome is not None:
            self.on_outcome(outcome)

    # -- zenoh callbacks --

    def _run(self, call: Call, answer: Callable[[Outcome], None]) -> None:
        def job() -> None:
            outcome = self.handle(call)
            answer(outcome)
            self.finish(outcome)

        if self.work is None:
            job()
        elif not self.work.submit(job):
            outcome = self.busy(call)
            answer(outcome)
            self.finish(outcome)

    def on_query(self, query: zenoh.Query) -> None:
        """Queryable callback: answer the query with the reply or an error reply."""
        payload = query.payload.to_bytes() if query.payload is not None else b""
        call = Call(str(query.key_expr), str(query.parameters), payload)

        def answer(outcome: Outcome) -> None:
            try:
                if outcome.reply_json is not None:
                    query.reply(query.key_expr, outcome.reply_json)
                else:
                    error = outcome.error or ErrorReply(code="internal", message="no reply")
                    query.reply_err(error.to_json())
            except zenoh.ZError as exc:  # the session is closing
                log.debug("%s: reply on %s not sent: %s", self.service, call.key, exc)
            finally:
                query.drop()

        self._run(call, answer)

    def on_put(self, sample: zenoh.Sample) -> None:
        """Subscriber callback: the same steps for a put, with no reply."""
        self._run(Call(str(sample.key_expr), "", sample.payload.to_bytes()), lambda _o: None)

    def declare(self, *key_exprs: str, puts: bool = False) -> list[Any]:
        """Queryables (and with `puts`, subscribers) on `key_exprs` answered here."""
        entities: list[Any] = [self.session.declare_queryable(k, self.on_query) for k in key_exprs]
        if puts:
            entities += [self.session.declare_subscriber(k, self.on_put) for k in key_exprs]
        return entities


def serve(
    session: zenoh.Session,
    service: str,
    what: str,
    key: str,
    request_type: type[Message],
    handler: Handler,
    work: WorkQueue | None = None,
) -> zenoh.Queryable:
    """Declare a queryable on `key` answering with `handler(request, key)` (an Endpoint)."""
    endpoint = Endpoint(session, service, what, handler, request_type=request_type, work=work)
    return endpoint.declare(key)[0]


def _first_reply(replies: Any, reply_type: type[M]) -> M | None:
    for reply in replies:
        if reply.ok is not None:
            return reply_type.from_json(reply.ok.payload.to_bytes())
        raw = reply.err.payload.to_bytes()
        try:
            err = ErrorReply.from_json(raw)
        except MessageError:
            raise RequestError("error", raw.decode(errors="replace")) from None
        raise RequestError(err.code, err.message)
    return None


def request(
    session: zenoh.Session,
    key: str,
    message: Message | None,
    reply_type: type[M],
    timeout: float = 5.0,
) -> M:
    """Query `key`; return the first reply decoded as `reply_type`, or raise RequestError.

    While no queryable is known for `key` (a service still starting, or its declaration not
    yet arrived), the query is retried until `timeout`; a query that reached a queryable is
    never sent twice.
    """
    payload = None if message is None else message.to_json()
    deadline = time.monotonic() + timeout
    while (left := deadline - time.monotonic()) > 0:
        found = _first_reply(session.get(key, payload=payload, timeout=left), reply_type)
        if found is not None:
            return found
        time.sleep(min(RETRY_UNMATCHED_S, max(0.0, deadline - time.monotonic())))
    raise RequestError(
        "no_reply",
        f"nothing answered {key} within {timeout:g} s; is the service up? "
        f"(liveliness: {keys.ALIVE_ALL})",
    )

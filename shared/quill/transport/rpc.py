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
4. publishes an `Event` on `quill/events/<service>/<what>` (the request as
   `summarize(request)` gives it, when the full request must not be republished) and calls
   `on_outcome(outcome)`.

`encode(request, reply) -> (payload, event JSON)` chooses the reply's wire form (default: its
JSON, which the event splices in); a binary reply gives the event its JSON header instead.
With `work=WorkQueue(...)` steps 1-4 run off the zenoh thread, and a full queue answers
`busy` at once. With `inline=cheap` too, a call of at most INLINE_MAX_BYTES is decoded on the
zenoh thread, and answered there when it does not decode, or when `cheap(request)` says its
work is small and bounded and nothing else is being answered (the queue idle, no other call
inline): one thread hand-off fewer per reply for a lone caller, while concurrent callers still
share the workers and keep the zenoh threads free. Any other request goes to the queue
already decoded (never decoded twice).
Puts (`Endpoint.on_put`) go the same way with no reply. With `remember=N`,
a request carrying a non-empty `request_id` that was seen among the last N is not handled
again: it gets the first outcome (`Outcome.repeat`, `Event.repeat`; quill.transport.recent).

`request(session, key, message, reply_type, timeout)` sends one query and decodes the first
good reply (replicas answer the same key: an error reply of one does not hide a good one of
another), raising `RequestError` (`.code`: the first server's code when none answered well;
`no_service` when no queryable matched the key within the timeout, so nothing was sent;
`no_reply` when the query went out and nothing came back). A query that reached a queryable
is never sent again (the server may have acted on it: a write, a demonstration); only
`resend=True` (reads) re-sends after an empty answer. `decode(payload)` replaces
`reply_type.from_json` for replies the request asked in another encoding. With
`queriers=Queriers(session)` the first query of a call goes through a querier kept for its
key expression and timeout (declared once, not per call: a client asking the same key again
and again skips the declaration and the route lookup of a fresh querier each time);
`Queriers.close()` undeclares them.
"""

from __future__ import annotations

import contextlib
import logging
import threading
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
from quill.transport.recent import TRANSIENT_CODES, RecentOutcomes
from quill.transport.work import WorkQueue

__all__ = [
    "Call",
    "Endpoint",
    "Outcome",
    "Queriers",
    "RequestError",
    "decoder",
    "error_reply",
    "request",
    "serve",
]

log = logging.getLogger("quill.transport")

M = TypeVar("M", bound=Message)
Handler = Callable[[Any, str], Message]
Encoder = Callable[[Any, Message], tuple[bytes, bytes]]
RETRY_UNMATCHED_S = 0.05  # pause between queries that found no queryable at all
INLINE_MAX_BYTES = 4096  # calls up to this size (payload + parameters) may be decoded inline


class RequestError(MessageError):
    """A request got an error reply (server's code), found no server (`no_service`: nothing
    was sent) or got no reply after it was sent (`no_reply`: it may have been acted on).
    `retry_in_s`: the server's estimate of when asking again should work (`loading`)."""

    code = "no_reply"

    def __init__(self, code: str, message: str, retry_in_s: float | None = None) -> None:
        super().__init__(code, message)
        self.retry_in_s = retry_in_s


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
    """What became of one call: the decoded request, the reply (its JSON for the event and
    its wire `payload`, the same bytes unless the reply is binary) or the error."""

    call: Call
    request: Message | None = None
    reply: Message | None = None
    reply_json: bytes | None = None
    error: ErrorReply | None = None
    duration_ms: float = 0.0
    repeat: bool = False  # the request id was seen before: this is the first outcome again
    payload: bytes | None = None  # what goes on the wire (None: reply_json)

    @property
    def ok(self) -> bool:
        return self.error is None


Decoder = Callable[[Call], Message]


def json_encoder(_request: Any, reply: Message) -> tuple[bytes, bytes]:
    """The default reply encoding: its JSON, on the wire and in the event."""
    raw = reply.to_json()
    return raw, raw


def error_reply(exc: BaseException) -> ErrorReply:
    """The `ErrorReply` of an exception: a QuillError's code and message, else `internal`."""
    if isinstance(exc, QuillError):
        retry = getattr(exc, "retry_in_s", None)
        return ErrorReply(code=exc.code, message=exc.message, retry_in_s=retry)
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
        remember: int | None = None,
        summarize: Callable[[Message], Message] | None = None,
        encode: Encoder | None = None,
        inline: Callable[[Any], bool] | None = None,
    ) -> None:
        if decode is None:
            if request_type is None:
                raise TypeError("an Endpoint needs a request_type or a decode function")
            decode = decoder(request_type)
        self.session, self.service, self.what = session, service, what
        self.handler, self.decode, self.work = handler, decode, work
        self.on_outcome = on_outcome
        self.busy_message = busy_message or f"{service} is busy; retry in a moment"
        self.recent: RecentOutcomes[Outcome] | None = (
            None if remember is None else RecentOutcomes(remember)
        )
        self.summarize = summarize
        self.encode = encode or json_encoder
        self.inline = inline  # (with `work`) which decoded requests are answered inline
        self._inline_lock = threading.Lock()  # held while a call is answered inline
        self.event_key = keys.event(service, what)
        self._events: Any = None  # the publisher of the events (`declare`), else session.put

    # -- the steps --

    def _guard(self, call: Call, outcome: Outcome, step: Callable[[], None]) -> None:
        try:
            step()
        except QuillError as exc:
            outcome.error = error_reply(exc)
        except Exception as exc:  # a bug must not take the service down
            log.exception("%s: %s on %s failed", self.service, self.what, call.key)
            outcome.error = error_reply(exc)
        if outcome.error is not None:
            outcome.reply = outcome.reply_json = outcome.payload = None

    def _answer(self, call: Call, request: Message) -> Outcome:
        outcome = Outcome(call, request)

        def step() -> None:
            outcome.reply = self.handler(request, call.key)
            outcome.payload, outcome.reply_json = self.encode(request, outcome.reply)

        self._guard(call, outcome, step)
        return outcome

    def handle(self, call: Call) -> Outcome:
        """Decode and handle one call (no reply sent); errors become the outcome's error."""
        started = time.perf_counter()
        return self.respond(self.decoded(call), started)

    def decoded(self, call: Call) -> Outcome:
        """The outcome of decoding `call`: its request, or the error saying why not."""
        outcome = Outcome(call)

        def decode() -> None:
            outcome.request = self.decode(call)

        self._guard(call, outcome, decode)
        return outcome

    def respond(self, outcome: Outcome, started: float) -> Outcome:
        """Handle the request of a decoded call (`decoded`; an error stays as it is), timed
        from `started` (perf_counter)."""
        call = outcome.call
        if outcome.request is not None and outcome.error is None:
            request = outcome.request
            rid = getattr(request, "request_id", "") if self.recent is not None else ""
            if rid and self.recent is not None:
                first, repeat = self.recent.run(
                    rid,
                    lambda: self._answer(call, request),
                    keep=lambda o: o.error is None or o.error.code not in TRANSIENT_CODES,
                )
                outcome = Outcome(
                    call,
                    request,
                    first.reply,
                    first.reply_json,
                    first.error,
                    repeat=repeat,
                    payload=first.payload,
                )
            else:
                outcome = self._answer(call, request)
        outcome.duration_ms = (time.perf_counter() - started) * 1e3
        return outcome

    def busy(self, call: Call) -> Outcome:
        """The outcome of a call refused because the work queue is full."""
        return Outcome(call, error=ErrorReply(code="busy", message=self.busy_message))

    def finish(self, outcome: Outcome) -> None:
        """Publish the event of `outcome` and hand it to `on_outcome`."""
        call, request = outcome.call, outcome.request
        if request is not None and self.summarize is not None:
            request = self.summarize(request)
        event = event_json(
            self.service,
            self.what,
            call.selector,
            None if request is None else request.to_json(),
            outcome.reply_json,
            outcome.error,
            outcome.duration_ms,
            repeat=outcome.repeat,
        )
        if self._events is None or not _put(self._events, event):
            publish(self.session, self.event_key, event)
        if self.on_outcome is not None:
            self.on_outcome(outcome)

    # -- zenoh callbacks --

    def _run(self, call: Call, answer: Callable[[Outcome], None]) -> None:
        started = time.perf_counter()
        decoded: Outcome | None = None
        if (
            self.work is not None
            and self.inline is not None
            and len(call.payload) + len(call.parameters) <= INLINE_MAX_BYTES
        ):
            decoded = self.decoded(call)  # small: bounded work on this thread
            if decoded.error is not None:
                self._reply(self.respond(decoded, started), answer)
                return
            if (
                self.work.idle
                and self._cheap(decoded.request)
                and self._inline_lock.acquire(blocking=False)  # else another is inline
            ):
                try:
                    self._reply(self.respond(decoded, started), answer)
                finally:
                    self._inline_lock.release()
                return
        decode_s = time.perf_counter() - started  # the duration counts it, not the queue wait

        def job() -> None:
            if decoded is None:
                outcome = self.handle(call)
            else:
                outcome = self.respond(decoded, time.perf_counter() - decode_s)
            self._reply(outcome, answer)

        if self.work is None:
            job()
        elif not self.work.submit(job):
            self._reply(self.busy(call), answer)

    def _cheap(self, request: Message | None) -> bool:
        """Whether `inline` lets `request` be answered on the zenoh thread (never if it fails)."""
        try:
            return request is not None and self.inline is not None and bool(self.inline(request))
        except Exception:
            log.exception("%s: %s: the inline check failed", self.service, self.what)
            return False

    def _reply(self, outcome: Outcome, answer: Callable[[Outcome], None]) -> None:
        answer(outcome)
        self.finish(outcome)

    def on_query(self, query: zenoh.Query) -> None:
        """Queryable callback: answer the query with the reply or an error reply."""
        payload = query.payload.to_bytes() if query.payload is not None else b""
        call = Call(str(query.key_expr), str(query.parameters), payload)

        def answer(outcome: Outcome) -> None:
            try:
                wire = outcome.payload if outcome.payload is not None else outcome.reply_json
                if wire is not None:
                    query.reply(query.key_expr, wire)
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
        """Queryables (and with `puts`, subscribers) on `key_exprs` answered here, and the
        publisher of the events (declared once, not resolved again for every event)."""
        if self._events is None:
            self._events = self.session.declare_publisher(self.event_key)
        entities: list[Any] = [self.session.declare_queryable(k, self.on_query) for k in key_exprs]
        if puts:
            entities += [self.session.declare_subscriber(k, self.on_put) for k in key_exprs]
        return [*entities, _Undeclared(self)]


def _put(publisher: Any, payload: bytes) -> bool:
    """Put `payload` with `publisher`; False if it is undeclared or the session closing."""
    try:
        publisher.put(payload)
        return True
    except zenoh.ZError:
        return False


class _Undeclared:
    """Among the entities `Endpoint.declare` returns: undeclaring it undeclares the events'
    publisher (events then go out with `session.put`, as before `declare`)."""

    def __init__(self, endpoint: Endpoint) -> None:
        self.endpoint = endpoint

    def undeclare(self) -> None:
        publisher, self.endpoint._events = self.endpoint._events, None
        if publisher is not None:
            with contextlib.suppress(zenoh.ZError):
                publisher.undeclare()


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


def _reply_error(reply: Any) -> RequestError:
    """The RequestError of an error reply (the server's code and message)."""
    raw = reply.err.payload.to_bytes()
    try:
        err = ErrorReply.from_json(raw)
    except MessageError:
        return RequestError("error", raw.decode(errors="replace"))
    return RequestError(err.code, err.message, err.retry_in_s)


def _first_reply(
    replies: Any, reply_type: type[M], decode: Callable[[bytes], M] | None = None
) -> M | None:
    """The first good reply decoded as `reply_type`; None if no reply came at all.

    Replicas answering the same key (two synthesizers) may disagree: one still loading says
    `no_model` while the other answers. So an error reply (or one that does not decode) does
    not end the wait: the first good reply wins, and only when the last reply is in without
    one is the first error raised."""
    first_error: RequestError | None = None
    for reply in replies:
        if reply.ok is not None:
            try:
                raw = reply.ok.payload.to_bytes()
                return decode(raw) if decode is not None else reply_type.from_json(raw)
            except MessageError as exc:
                error = RequestError(exc.code or "invalid", f"a reply did not decode: {exc}")
        else:
            error = _reply_error(reply)
        first_error = first_error or error
    if first_error is not None:
        raise first_error
    return None


class Queriers:
    """Queriers of one session kept by (key expression, timeout), at most `size` (the oldest
    is undeclared to make room), for `request(..., queriers=...)`; thread-safe."""

    def __init__(self, session: zenoh.Session, size: int = 64) -> None:
        self.session, self.size = session, size
        self._held: dict[tuple[str, float], Any] = {}
        self._lock = threading.Lock()

    def get(self, key_expr: str, timeout: float) -> Any:
        """The querier of `key_expr` whose queries wait at most `timeout` s for replies."""
        with self._lock:
            querier = self._held.get((key_expr, timeout))
            if querier is None:
                if len(self._held) >= self.size:
                    self._held.pop(next(iter(self._held))).undeclare()
                querier = self._held[(key_expr, timeout)] = self.session.declare_querier(
                    key_expr, timeout=timeout, consolidation=zenoh.ConsolidationMode.NONE
                )
            return querier

    def close(self) -> None:
        """Undeclare every querier held (the session may be closing: errors are ignored)."""
        with self._lock:
            held, self._held = list(self._held.values()), {}
        for querier in held:
            with contextlib.suppress(zenoh.ZError):
                querier.undeclare()


def _wait_matching(querier: Any, deadline: float) -> bool:
    """Wait until a queryable matches `querier` (True) or `deadline` passes (False)."""
    while True:
        if querier.matching_status.matching:
            return True
        left = deadline - time.monotonic()
        if left <= 0:
            return False
        time.sleep(min(RETRY_UNMATCHED_S, left))


def request(
    session: zenoh.Session,
    key: str,
    message: Message | None,
    reply_type: type[M],
    timeout: float = 5.0,
    *,
    resend: bool = False,
    decode: Callable[[bytes], M] | None = None,
    queriers: Queriers | None = None,
) -> M:
    """Query `key` (a key expression, optionally `?parameters`); return the first good reply
    decoded as `reply_type`, or raise RequestError (the first error reply, when every server
    that answered refused: replicas of one service answer the same key).

    While no queryable matches `key` (a service still starting, or its declaration not yet
    arrived) nothing is sent; once one matches, the query is sent once. If it then gets no
    reply (the server died with it, or the timeout passed) it is not sent again, code
    `no_reply`, unless `resend` (for reads, which are safe to repeat). Code `no_service`:
    no queryable matched within `timeout`. `queriers`: the first query goes through the
    querier they hold for `key` and `timeout` (see the module docstring).
    """
    payload = None if message is None else message.to_json()
    key_expr, _, parameters = key.partition("?")
    deadline = time.monotonic() + timeout
    sent = False
    while (left := deadline - time.monotonic()) > 0:
        # No consolidation: each replica's reply as it comes, so the first good one is taken
        # without waiting for the slowest (or a dying) replica.
        kept = queriers is not None and not sent
        if kept:
            querier = queriers.get(key_expr, timeout)  # type: ignore[union-attr]
        else:
            querier = session.declare_querier(
                key_expr, timeout=left, consolidation=zenoh.ConsolidationMode.NONE
            )
        try:
            if not _wait_matching(querier, deadline):
                break
            replies = querier.get(payload=payload, parameters=parameters or None)
            sent = True
            found = _first_reply(replies, reply_type, decode)
        finally:
            if not kept:
                querier.undeclare()
        if found is not None:
            return found
        if not resend:
            break
        time.sleep(min(RETRY_UNMATCHED_S, max(0.0, deadline - time.monotonic())))
    if sent:
        raise RequestError(
            "no_reply",
            f"{key} got the request but no reply within {timeout:g} s; not sent again, as the "
            "service may have acted on it (check its events before retrying)",
        )
    raise RequestError(
        "no_service",
        f"nothing serves {key} (waited {timeout:g} s); is the service up? "
        f"(liveliness: {keys.ALIVE_ALL})",
    )

"""The request/reply helper (quill.transport.rpc) on fake queries: no network needed.

Every service answers through `Endpoint`; these pin its error replies: the size cap, bad JSON,
a QuillError's own code, an unexpected exception as `internal` (no traceback), `busy` when the
work queue is full, and the `Event` each call publishes.
"""

from __future__ import annotations

import threading
from typing import ClassVar

import pytest
from quill import keys
from quill.errors import MAX_MESSAGE_CHARS, QuillError
from quill.messages.base import Message
from quill.messages.events import ErrorReply, Event
from quill.transport import Endpoint, WorkQueue, error_reply


class Ping(Message):
    SCHEMA = "quill.test.Ping"
    MAX_BYTES: ClassVar[int] = 256
    text: str = ""


class Pong(Message):
    SCHEMA = "quill.test.Pong"
    text: str


class Refused(QuillError):
    code = "refused_for_test"


class _Payload:
    def __init__(self, raw: bytes) -> None:
        self.raw = raw

    def to_bytes(self) -> bytes:
        return self.raw


class FakeQuery:
    """What Endpoint.on_query uses of a zenoh.Query; records the answer."""

    def __init__(self, payload: bytes, key: str = "quill/test/ping", parameters: str = ""):
        self.payload = _Payload(payload) if payload else None
        self.key_expr, self.parameters = key, parameters
        self.ok: bytes | None = None
        self.err: bytes | None = None
        self.dropped = threading.Event()

    def reply(self, _key: str, payload: bytes) -> None:
        self.ok = payload

    def reply_err(self, payload: bytes) -> None:
        self.err = payload

    def drop(self) -> None:
        self.dropped.set()

    def error(self) -> ErrorReply:
        assert self.dropped.is_set() and self.ok is None and self.err is not None
        return ErrorReply.from_json(self.err)


class FakeSession:
    """Records puts (the events)."""

    def __init__(self) -> None:
        self.puts: list[tuple[str, bytes]] = []

    def put(self, key: str, payload: bytes) -> None:
        self.puts.append((key, payload))

    def events(self) -> list[Event]:
        return [Event.from_json(p) for k, p in self.puts if k == keys.event("svc", "ping")]


def _handler(request: Ping, _key: str) -> Pong:
    if request.text == "refuse":
        raise Refused("refused, as asked: send something else")
    if request.text == "crash":
        raise KeyError("a bug\nover two lines")
    return Pong(text=request.text.upper())


@pytest.fixture
def session() -> FakeSession:
    return FakeSession()


@pytest.fixture
def endpoint(session) -> Endpoint:
    return Endpoint(session, "svc", "ping", _handler, request_type=Ping)


def test_a_good_request_is_answered_and_its_event_holds_both_bodies(endpoint, session):
    query = FakeQuery(Ping(text="hi").to_json())
    endpoint.on_query(query)
    assert Pong.from_json(query.ok).text == "HI" and query.err is None and query.dropped.is_set()
    (event,) = session.events()
    assert event.ok and event.request["text"] == "hi" and event.reply["text"] == "HI"


def test_an_oversized_payload_is_too_large(endpoint, session):
    query = FakeQuery(Ping(text="x" * 300).to_json())
    endpoint.on_query(query)
    assert query.error().code == "too_large"
    (event,) = session.events()
    assert not event.ok and event.error.code == "too_large" and event.request is None


def test_a_size_cap_of_the_endpoint_applies_before_decoding(session):
    from quill.transport import decoder

    small = Endpoint(session, "svc", "ping", _handler, decode=decoder(Ping, max_bytes=8))
    query = FakeQuery(b'{"text": "0123456789"}')
    small.on_query(query)
    assert query.error().code == "too_large" and "at most 8" in query.error().message


@pytest.mark.parametrize("payload", [b"{not json", b'{"text": "a"', b"\xff\xfe"])
def test_invalid_json_is_bad_json(endpoint, payload):
    query = FakeQuery(payload)
    endpoint.on_query(query)
    assert query.error().code == "bad_json"


def test_a_message_that_does_not_validate_is_invalid(endpoint):
    query = FakeQuery(b'{"text": 3, "extra": true}')
    endpoint.on_query(query)
    assert query.error().code == "invalid"


def test_a_quill_error_of_the_handler_keeps_its_code_and_message(endpoint):
    query = FakeQuery(Ping(text="refuse").to_json())
    endpoint.on_query(query)
    err = query.error()
    assert (err.code, err.message) == ("refused_for_test", "refused, as asked: send something else")


def test_an_unexpected_exception_is_internal_without_a_traceback(endpoint, session, caplog):
    query = FakeQuery(Ping(text="crash").to_json())
    with caplog.at_level("ERROR", logger="quill.transport"):
        endpoint.on_query(query)
    err = query.error()
    assert err.code == "internal" and err.message.startswith("KeyError:")
    assert "Traceback" not in err.message and "\n" not in err.message
    assert "Traceback" in caplog.text  # the traceback goes to the service's log instead
    assert session.events()[0].error == err


def test_error_text_is_cut_in_one_place():
    long = error_reply(Refused("why " * 5000))
    assert len(long.message) == MAX_MESSAGE_CHARS and long.code == "refused_for_test"
    assert len(error_reply(RuntimeError("x" * 10_000)).message) == MAX_MESSAGE_CHARS


def test_a_full_queue_answers_busy_at_once(session):
    gate, started = threading.Event(), threading.Event()

    def slow(request: Ping, _key: str) -> Pong:
        started.set()
        gate.wait(10)
        return Pong(text=request.text)

    work = WorkQueue("test-rpc", maxsize=1, workers=1)
    endpoint = Endpoint(session, "svc", "ping", slow, request_type=Ping, work=work)
    try:
        first, queued, refused = (FakeQuery(Ping(text=t).to_json()) for t in "abc")
        endpoint.on_query(first)
        assert started.wait(5)
        endpoint.on_query(queued)  # waits in the queue
        endpoint.on_query(refused)  # the queue is full: answered now, on this thread
        assert refused.error().code == "busy" and "busy" in refused.error().message
        assert not first.dropped.is_set() and not queued.dropped.is_set()
    finally:
        gate.set()
        work.close()
    assert Pong.from_json(first.ok).text == "a" and Pong.from_json(queued.ok).text == "b"
    assert sorted(e.ok for e in session.events()) == [False, True, True]


def test_puts_go_the_same_way_without_a_reply(session):
    seen = []
    endpoint = Endpoint(session, "svc", "ping", _handler, request_type=Ping, on_outcome=seen.append)

    class Sample:
        key_expr = "quill/test/ping"
        payload = _Payload(b"{bad")

    endpoint.on_put(Sample())
    (outcome,) = seen
    assert outcome.error.code == "bad_json" and outcome.call.key == "quill/test/ping"
    assert not session.events()[0].ok


def test_the_event_keeps_the_selector(endpoint, session):
    endpoint.on_query(FakeQuery(b"", key="quill/test/ping", parameters="x=1"))
    assert session.events()[0].key == "quill/test/ping?x=1"


class Order(Message):
    SCHEMA = "quill.test.Order"
    request_id: str = ""
    text: str = ""


def test_a_repeated_request_id_gets_the_first_outcome_and_runs_once(session):
    """Issue 14 (exactly-once): the server remembers recent ids and answers a repeat alike."""
    runs: list[str] = []

    def handler(request: Order, _key: str) -> Pong:
        runs.append(request.text)
        return Pong(text=f"{request.text}-{len(runs)}")

    endpoint = Endpoint(session, "svc", "ping", handler, request_type=Order, remember=2)
    first, again = (
        FakeQuery(Order(request_id="r1", text="a").to_json()),
        FakeQuery(Order(request_id="r1", text="changed").to_json()),
    )
    endpoint.on_query(first)
    endpoint.on_query(again)
    assert runs == ["a"] and again.ok == first.ok == Pong(text="a-1").to_json()
    assert [e.repeat for e in session.events()] == [False, True]
    endpoint.on_query(FakeQuery(Order(text="no id").to_json()))  # no id: no memory
    endpoint.on_query(FakeQuery(Order(text="no id").to_json()))
    assert runs == ["a", "no id", "no id"]
    for rid in ("r2", "r3"):  # the memory is bounded: r1 is forgotten
        endpoint.on_query(FakeQuery(Order(request_id=rid, text=rid).to_json()))
    endpoint.on_query(FakeQuery(Order(request_id="r1", text="a").to_json()))
    assert runs[-1] == "a" and len(runs) == 6


def test_a_transient_error_is_not_remembered(session):
    calls = []

    def handler(request: Order, _key: str) -> Pong:
        calls.append(request.request_id)
        if len(calls) == 1:
            raise QuillError("full, try later", code="rate_limited")
        return Pong(text="ok")

    endpoint = Endpoint(session, "svc", "ping", handler, request_type=Order, remember=8)
    q1, q2 = (FakeQuery(Order(request_id="r").to_json()) for _ in range(2))
    endpoint.on_query(q1)
    endpoint.on_query(q2)
    assert q1.error().code == "rate_limited" and q2.ok == Pong(text="ok").to_json()
    assert calls == ["r", "r"]


def test_the_event_holds_the_summary_of_the_request_when_asked(session):
    endpoint = Endpoint(
        session,
        "svc",
        "ping",
        _handler,
        request_type=Ping,
        summarize=lambda request: Pong(text=f"{len(request.text)} chars"),
    )
    endpoint.on_query(FakeQuery(Ping(text="secret").to_json()))
    (event,) = session.events()
    assert event.request == Pong(text="6 chars").to_dict() and "secret" not in str(event.request)


def test_cheap_requests_are_answered_inline_others_queued_decoded_once(session):
    """With `inline`, a small call is decoded on the zenoh thread: answered there when it does
    not decode, or when it is cheap and nothing else is being answered; anything else (not
    cheap, the workers busy, the check failing) goes to the queue already decoded (one decode
    per call), and a full queue still answers `busy`."""
    gate, started = threading.Event(), threading.Event()
    decodes: list[str] = []
    answered_on: dict[str, str] = {}

    def handler(request: Ping, _key: str) -> Pong:
        answered_on[request.text] = threading.current_thread().name
        if request.text.startswith("slow"):
            started.set()
            gate.wait(10)
        return Pong(text=request.text.upper())

    def decode(call) -> Ping:
        decodes.append(call.payload.decode())
        return Ping.from_json(call.payload)

    def cheap(request: Ping) -> bool:
        if request.text == "odd":
            raise RuntimeError("a bug in the check")
        return not request.text.startswith("slow")

    work = WorkQueue("test-rpc-inline", maxsize=1, workers=1)
    endpoint = Endpoint(session, "svc", "ping", handler, decode=decode, work=work, inline=cheap)
    here = threading.current_thread().name
    try:
        alone = FakeQuery(Ping(text="alone").to_json())
        endpoint.on_query(alone)  # the queue is idle: answered inline, at once
        assert Pong.from_json(alone.ok).text == "ALONE" and answered_on["alone"] == here
        slow, queued = (FakeQuery(Ping(text=t).to_json()) for t in ("slow1", "slow2"))
        endpoint.on_query(slow)
        assert started.wait(5)  # the only worker is held
        endpoint.on_query(queued)  # waits in the queue, already decoded
        bad = FakeQuery(b"{bad")
        endpoint.on_query(bad)  # does not decode: answered inline even now
        assert bad.error().code == "bad_json"
        cheap_busy, odd = (FakeQuery(Ping(text=t).to_json()) for t in ("hi", "odd"))
        endpoint.on_query(cheap_busy)  # cheap, but the workers are busy: queued (full: busy)
        endpoint.on_query(odd)  # the check fails: never inline
        assert cheap_busy.error().code == "busy" and odd.error().code == "busy"
        assert not queued.dropped.is_set()
    finally:
        gate.set()
        work.close()
    assert Pong.from_json(slow.ok).text == "SLOW1" and Pong.from_json(queued.ok).text == "SLOW2"
    assert answered_on["slow2"].startswith("test-rpc-inline")
    assert len(decodes) == len(set(decodes)) == 6  # each call decoded once, none twice
    assert work.idle


def test_large_calls_are_decoded_off_the_zenoh_thread(session):
    from quill.transport.rpc import INLINE_MAX_BYTES

    threads: list[str] = []

    def decode(call) -> Ping:
        threads.append(threading.current_thread().name)
        return Ping(text="x")

    work = WorkQueue("test-rpc-large", maxsize=4, workers=1)
    endpoint = Endpoint(session, "svc", "ping", _handler, decode=decode, work=work, inline=bool)
    try:
        small, large = FakeQuery(b"{}"), FakeQuery(b" " * (INLINE_MAX_BYTES + 1))
        endpoint.on_query(small)
        endpoint.on_query(large)
    finally:
        work.close()
    assert threads[0] == threading.current_thread().name
    assert threads[1].startswith("test-rpc-large")
    assert Pong.from_json(small.ok).text == "X" and Pong.from_json(large.ok).text == "X"

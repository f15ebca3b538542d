"""Replicas answering the same key: `request` takes the first GOOD reply (issue 14).

Two synthesizers serve `quill/synth/<c>`; one that has not loaded every model yet answers
`no_model`. On real zenoh sessions in this process (three embedded peers on this test's
loopback ports: two "replicas" and a client), an error reply of one replica no longer hides a
good reply of the other; only when every replica refused is the (first) error raised. Each
replica still gets the query exactly once (a request is never re-sent).
"""

from __future__ import annotations

import threading
import time

import pytest
from quill.config import load_settings
from quill.messages.events import ErrorReply
from quill.ports import free_port_range
from quill.transport import RequestError, open_session, request

KEY = "quill/test/replicas"
GOOD = ErrorReply(code="ok", message="the good reply")  # any Message will do as a reply


@pytest.fixture
def sessions():
    port = str(free_port_range(4))
    env = {"QUILL_MODE": "peer", "QUILL_PORT_BASE": port, "QUILL_PEER_SLOTS": "4"}
    opened = [open_session(load_settings(env)) for _ in range(3)]
    try:
        yield opened
    finally:
        for session in reversed(opened):
            session.close()


class Replica:
    """A queryable on KEY answering an error at once or, after `after` is set (and `delay`
    seconds), the good reply; counts the queries it got."""

    def __init__(self, session, *, error: str | None = None, after=None, delay: float = 0.0):
        self.error, self.after, self.delay = error, after, delay
        self.seen = 0
        self.answered = threading.Event()
        self.queryable = session.declare_queryable(KEY, self._on_query)

    def _on_query(self, query) -> None:
        self.seen += 1
        if self.error is not None:
            query.reply_err(ErrorReply(code=self.error, message="not loaded yet").to_json())
            query.drop()
            self.answered.set()
            return

        def later() -> None:  # not on zenoh's callback thread
            if self.after is not None:
                self.after.wait(10)
            time.sleep(self.delay)
            query.reply(KEY, GOOD.to_json())
            query.drop()
            self.answered.set()

        threading.Thread(target=later, daemon=True).start()

    def close(self) -> None:
        self.queryable.undeclare()


def _wait_both_match(client, timeout: float = 10.0) -> None:
    """Both replicas' queryables known to the client (else the query might reach only one)."""
    querier = client.declare_querier(KEY)
    try:
        deadline = time.monotonic() + timeout
        while not querier.matching_status.matching and time.monotonic() < deadline:
            time.sleep(0.02)
    finally:
        querier.undeclare()


def test_an_error_reply_of_one_replica_does_not_hide_the_good_reply_of_the_other(sessions):
    one, two, client = sessions
    failing = Replica(one, error="no_model")
    good = Replica(two, after=failing.answered)  # answers only after the error went out
    try:
        _wait_both_match(client)
        time.sleep(0.3)  # both declarations propagated (matching says "at least one")
        got = request(client, KEY, None, ErrorReply, 10.0)
        assert got == GOOD
        assert failing.answered.is_set()  # the error did come first
        assert (failing.seen, good.seen) == (1, 1)  # each replica got the query once
    finally:
        failing.close()
        good.close()


def test_when_every_replica_refuses_the_first_error_is_raised(sessions):
    one, two, client = sessions
    replicas = [Replica(one, error="no_model"), Replica(two, error="no_model")]
    try:
        _wait_both_match(client)
        time.sleep(0.3)
        with pytest.raises(RequestError) as info:
            request(client, KEY, None, ErrorReply, 5.0)
        assert info.value.code == "no_model"
        assert [r.seen for r in replicas] == [1, 1]
    finally:
        for r in replicas:
            r.close()


def test_the_first_good_reply_is_taken_without_waiting_for_a_slow_replica(sessions):
    one, two, client = sessions
    fast = Replica(one)
    slow = Replica(two, delay=4.0)
    try:
        _wait_both_match(client)
        time.sleep(0.3)
        started = time.monotonic()
        got = request(client, KEY, None, ErrorReply, 10.0)
        assert got == GOOD and time.monotonic() - started < 2.0
        assert slow.answered.wait(10)  # the slow one did get it too, and answered later
    finally:
        fast.close()
        slow.close()

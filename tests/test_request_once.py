"""`quill.transport.rpc.request` never re-sends a query that reached a queryable (issue 14).

On real zenoh sessions in this process (two embedded peers on this test's loopback ports): a
queryable that receives the query and answers nothing sees it exactly once (`no_reply`); with
no queryable at all nothing is sent (`no_service`); reads may ask for `resend`.
"""

from __future__ import annotations

import threading
import time

import pytest
from quill.config import load_settings
from quill.messages.events import ErrorReply
from quill.ports import free_port_range
from quill.transport import Queriers, RequestError, open_session, request

KEY = "quill/test/once"


@pytest.fixture
def sessions():
    port = str(free_port_range(4))
    env = {"QUILL_MODE": "peer", "QUILL_PORT_BASE": port, "QUILL_PEER_SLOTS": "4"}
    server, client = open_session(load_settings(env)), open_session(load_settings(env))
    try:
        yield server, client
    finally:
        client.close()
        server.close()


def _silent_queryable(session, seen: list[float]):
    """Receives every query, answers none (as a server dying after it got the request)."""

    def on_query(query) -> None:
        seen.append(time.monotonic())
        query.drop()

    return session.declare_queryable(KEY, on_query)


def test_a_query_that_reached_a_server_is_not_sent_again(sessions):
    server, client = sessions
    seen: list[float] = []
    queryable = _silent_queryable(server, seen)
    try:
        with pytest.raises(RequestError) as info:
            request(client, KEY, ErrorReply(code="x", message="write once"), ErrorReply, 3.0)
        assert info.value.code == "no_reply" and "not sent again" in info.value.message
        time.sleep(0.2)  # a re-sent query would arrive within this
        assert len(seen) == 1, f"the server got the request {len(seen)} times"
    finally:
        queryable.undeclare()


def test_with_no_server_nothing_is_sent_and_a_late_server_gets_it_once(sessions):
    server, client = sessions
    with pytest.raises(RequestError) as info:
        request(client, KEY, None, ErrorReply, 0.5)
    assert info.value.code == "no_service"
    seen: list[float] = []
    replies = []

    def on_query(query) -> None:
        seen.append(time.monotonic())
        query.reply(KEY, ErrorReply(code="ok", message="answered").to_json())
        query.drop()

    def declare_late() -> None:
        time.sleep(0.5)
        replies.append(server.declare_queryable(KEY, on_query))

    thread = threading.Thread(target=declare_late)
    thread.start()
    try:
        got = request(client, KEY, None, ErrorReply, 10.0)
        assert got.message == "answered" and len(seen) == 1
    finally:
        thread.join()
        for q in replies:
            q.undeclare()


def test_a_read_may_be_resent(sessions):
    server, client = sessions
    seen: list[float] = []
    queryable = _silent_queryable(server, seen)
    try:
        with pytest.raises(RequestError) as info:
            request(client, KEY, None, ErrorReply, 1.0, resend=True)
        assert info.value.code == "no_reply" and len(seen) > 1
    finally:
        queryable.undeclare()


def test_kept_queriers_are_declared_once_per_key_and_still_send_once(sessions):
    server, client = sessions
    seen: list[str] = []

    def on_query(query) -> None:
        seen.append(ErrorReply.from_json(query.payload.to_bytes()).message)
        query.reply(KEY, ErrorReply(code="ok", message=f"answer {len(seen)}").to_json())
        query.drop()

    queryable = server.declare_queryable(KEY, on_query)
    queriers = Queriers(client)
    try:
        ask = [ErrorReply(code="q", message=str(i)) for i in range(3)]
        got = [request(client, KEY, m, ErrorReply, 5.0, queriers=queriers) for m in ask]
        assert [g.message for g in got] == ["answer 1", "answer 2", "answer 3"]
        assert seen == ["0", "1", "2"]  # each sent once, in order
        kept = queriers.get(KEY, 5.0)
        assert list(queriers._held.values()) == [kept]  # one querier for the three calls
        queryable.undeclare()
        silent: list[float] = []
        queryable = _silent_queryable(server, silent)  # got it, answers nothing: not re-sent
        with pytest.raises(RequestError) as info:
            request(client, KEY, None, ErrorReply, 1.0, queriers=queriers)
        assert info.value.code == "no_reply" and len(silent) == 1
    finally:
        queriers.close()
        queryable.undeclare()
    assert not queriers._held

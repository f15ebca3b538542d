"""The controller service as a real process on loopback Zenoh: write, stream, result, errors."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
from quill import keys
from quill.config import load_settings
from quill.messages.controller import Placement, WriteRequest, WriteResult
from quill.messages.trajectory import StrokeMsg, Trajectory
from quill.ports import free_port_range

ROOT = Path(__file__).resolve().parents[2]
SLOTS = 4


class Inbox:
    """Collects decoded JSON samples per key."""

    def __init__(self) -> None:
        self.lock = threading.Lock()
        self.rows: dict[str, list[dict]] = {}

    def __call__(self, sample) -> None:
        with self.lock:
            self.rows.setdefault(str(sample.key_expr), []).append(
                json.loads(sample.payload.to_bytes())
            )

    def get(self, key: str) -> list[dict]:
        with self.lock:
            return list(self.rows.get(key, []))


def _wait(pred, timeout: float) -> bool:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if pred():
            return True
        time.sleep(0.05)
    return False


@pytest.fixture(scope="module")
def service():
    env = {
        **os.environ,
        "QUILL_PORT_BASE": str(free_port_range(SLOTS)),
        "QUILL_PEER_SLOTS": str(SLOTS),
        "QUILL_MODE": "peer",
    }
    env.pop("QUILL_LISTEN", None)
    proc = subprocess.Popen(
        [sys.executable, "-m", "quill_services.controller"],
        cwd=ROOT,
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    from quill.transport import alive_services, open_session

    session = open_session(load_settings(env=env))
    inbox = Inbox()
    subs = [
        session.declare_subscriber(k, inbox)
        for k in ("quill/controller/**", "quill/events/controller/**")
    ]
    try:
        assert _wait(lambda: "controller" in alive_services(session, 0.5), 120), (
            "the controller never came up: " + (proc.stderr.read() if proc.poll() else "")
        )
        yield proc, session, inbox
    finally:
        for s in subs:
            s.undeclare()
        session.close()
        if proc.poll() is None:
            proc.kill()
            proc.wait(10)


def _line(n: int = 41) -> Trajectory:
    t = [0.5 * i / (n - 1) for i in range(n)]
    x = [30.0 * (10 * s**3 - 15 * s**4 + 6 * s**5) for s in (i / (n - 1) for i in range(n))]
    return Trajectory(char="-", strokes=[StrokeMsg(t=t, x=x, y=[0.0] * n)])


def test_write_query_streams_state_and_returns_the_result(service):
    from quill.transport import request

    _, session, inbox = service
    req = WriteRequest(
        request_id="q-1",
        trajectory=_line(),
        stiffness="fixed",
        placement=Placement(x_mm=80, y_mm=60),
    )
    res = request(session, keys.controller("write"), req, WriteResult, timeout=120)
    assert res.ok and res.request_id == "q-1" and res.ink_rms_mm < 0.3
    assert res.torque_violations == 0 and res.ink
    assert _wait(
        lambda: any(r["request_id"] == "q-1" for r in inbox.get(keys.controller("result"))), 10
    )
    pen = [r for r in inbox.get(keys.controller("pen")) if r["request_id"] == "q-1"]
    state = [r for r in inbox.get(keys.controller("state")) if r["request_id"] == "q-1"]
    assert len(pen) >= 0.95 * res.duration_s * 100  # ≥ 100 Hz of simulated time
    assert len(state) == len(pen) and state[0]["names"][0] == "right_s0"
    dts = [b["t"] - a["t"] for a, b in zip(pen, pen[1:], strict=False)]
    assert max(dts) <= 0.0105
    assert any(r["inking"] for r in pen)
    ink = [r for r in inbox.get(keys.controller("ink")) if r["request_id"] == "q-1"]
    assert ink and sum(len(r["x"]) for r in ink) >= sum(len(s.x) for s in res.ink)
    assert _wait(lambda: any(e["ok"] for e in inbox.get(keys.event("controller", "write"))), 10)


def test_bad_requests_get_error_replies_and_faults_get_results(service):
    from quill.transport import RequestError, request

    _, session, _ = service
    flat = Trajectory(strokes=[StrokeMsg(t=[0.0, 0.0], x=[0.0, 1.0], y=[0.0, 0.0])])
    with pytest.raises(RequestError) as err:
        request(
            session,
            keys.controller("write"),
            WriteRequest(trajectory=flat),
            WriteResult,
            timeout=60,
        )
    assert err.value.code == "bad_request" and "time stamps" in str(err.value)
    replies = list(session.get(keys.controller("write"), payload=b"{not json", timeout=30))
    assert replies and replies[0].err is not None
    assert json.loads(replies[0].err.payload.to_bytes())["code"] == "bad_json"
    off = WriteRequest(request_id="off", trajectory=_line(), placement=Placement(x_mm=200))
    res = request(session, keys.controller("write"), off, WriteResult, timeout=60)
    assert not res.ok and res.fault == "unreachable" and res.duration_s == 0.0


def _two_points(duration: float) -> bytes:
    """A 2-point letter lasting `duration` s, as a raw WriteRequest (no client-side check)."""
    stroke = {"t": [0.0, duration], "x": [0.0, 10.0], "y": [0.0, 10.0]}
    doc = {"request_id": f"long-{duration:g}", "trajectory": {"char": "-", "strokes": [stroke]}}
    return json.dumps(doc).encode()


def test_unbounded_letters_are_refused_quickly_and_writing_goes_on(service):
    """Issue 14: a 200 s letter held the arm 19 s; a 1e6 s one tried to allocate 7.45 GiB."""
    from quill.transport import RequestError, request

    _, session, _ = service
    for duration in (200.0, 1e6, 1e300):
        started = time.perf_counter()
        replies = list(session.get(keys.controller("write"), payload=_two_points(duration)))
        took = time.perf_counter() - started
        assert replies and replies[0].err is not None, duration
        err = json.loads(replies[0].err.payload.to_bytes())
        assert err["code"] == "too_long" and "at most 60 s" in err["message"], err
        assert took < 5.0, took
    # Within the letter limit but over the plan limit once slowed down: refused too.
    slow = WriteRequest(
        request_id="slow",
        trajectory=Trajectory(strokes=[StrokeMsg(t=[0.0, 50.0], x=[0.0, 10.0], y=[0.0, 10.0])]),
        time_scale=5.0,
    )
    started = time.perf_counter()
    with pytest.raises(RequestError) as info:
        request(session, keys.controller("write"), slow, WriteResult, timeout=30)
    assert info.value.code == "too_long" and "at most 120 s" in str(info.value)
    assert time.perf_counter() - started < 5.0
    # The next write is not blocked.
    req = WriteRequest(
        request_id="after", trajectory=_line(), placement=Placement(x_mm=80, y_mm=60)
    )
    res = request(session, keys.controller("write"), req, WriteResult, timeout=120)
    assert res.ok and res.request_id == "after"


def test_a_second_write_waits_its_turn_and_a_flood_is_told_busy(service):
    """One arm: writes queue behind the one in progress (WRITE_QUEUE of them), then `busy`."""
    from quill.transport import RequestError, request
    from quill_services.controller.service import WRITE_QUEUE

    _, session, _ = service
    n = WRITE_QUEUE + 4
    results: dict[int, object] = {}

    def one(i: int) -> None:
        req = WriteRequest(
            request_id=f"flood-{i}", trajectory=_line(), placement=Placement(x_mm=80, y_mm=60)
        )
        try:
            results[i] = request(session, keys.controller("write"), req, WriteResult, timeout=180)
        except RequestError as exc:
            results[i] = exc.code

    threads = [threading.Thread(target=one, args=(i,)) for i in range(n)]
    for th in threads:
        th.start()
    for th in threads:
        th.join(200)
    done = [r for r in results.values() if isinstance(r, WriteResult)]
    busy = [r for r in results.values() if r == "busy"]
    assert len(results) == n and len(done) + len(busy) == n, results
    assert all(r.ok for r in done) and WRITE_QUEUE + 1 >= len(done) >= 2
    assert busy  # more than the queue holds


def test_a_write_can_be_cancelled_in_progress_or_before_its_turn(service):
    """A cancel stops the write in progress (pen lifted, fault `cancelled`, well before its
    end); a write cancelled by id while it waits never moves the arm."""
    from quill.messages.controller import CancelReply, CancelRequest
    from quill.transport import request

    _, session, inbox = service
    n = 401
    t = [20.0 * i / (n - 1) for i in range(n)]  # 20 s: seconds of wall time to cancel it in
    x = [40.0 * i / (n - 1) for i in range(n)]
    slow = Trajectory(char="-", strokes=[StrokeMsg(t=t, x=x, y=[0.0] * n)])
    results: dict[str, WriteResult] = {}

    def write(rid: str, traj: Trajectory) -> None:
        req = WriteRequest(request_id=rid, trajectory=traj, placement=Placement(x_mm=80, y_mm=60))
        results[rid] = request(session, keys.controller("write"), req, WriteResult, timeout=180)

    def cancel(rid: str = "") -> CancelReply:
        req = CancelRequest(request_id=rid)
        return request(session, keys.controller("cancel"), req, CancelReply, timeout=30)

    assert cancel().state == "idle"
    first = threading.Thread(target=write, args=("slow-1", slow))
    first.start()
    pen = keys.controller("pen")
    assert _wait(lambda: any(r["request_id"] == "slow-1" for r in inbox.get(pen)), 60)
    second = threading.Thread(target=write, args=("queued-1", _line()))
    second.start()
    assert cancel("queued-1").state == "pending"
    assert cancel().model_dump(include={"request_id", "state"}) == {
        "request_id": "slow-1",
        "state": "running",
    }
    first.join(120)
    second.join(120)
    stopped, skipped = results["slow-1"], results["queued-1"]
    assert stopped.fault == "cancelled" and not stopped.ok and stopped.duration_s < 15.0
    assert "pen lifted" in stopped.fault_detail
    assert skipped.fault == "cancelled" and skipped.duration_s == 0.0 and not skipped.ink
    assert not any(r["request_id"] == "queued-1" for r in inbox.get(pen))  # never moved
    write("after-1", _line())  # the arm writes on
    assert results["after-1"].ok


def test_put_writes_too_and_sigterm_stops_cleanly(service):
    proc, session, inbox = service
    req = WriteRequest(request_id="put-1", trajectory=_line(), stiffness="learned")
    session.put(keys.controller("write"), req.to_json())
    assert _wait(
        lambda: any(r["request_id"] == "put-1" for r in inbox.get(keys.controller("result"))), 120
    )
    proc.send_signal(signal.SIGTERM)
    assert proc.wait(30) == 0

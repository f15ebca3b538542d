"""Republish a recording over zenoh with its original relative timing (`quill replay`).

Messages go out in log-time order on `prefix + topic`, spaced by their recorded receive times
divided by `speed` (`speed <= 0`: as fast as possible). `topics` are key expressions; a
message is replayed when its topic is included by one of them. The recorder's own derived
channels (Foxglove views, metadata `quill.derived`) are not republished: a recorder listening to
the replay derives them again from the JSON channels.

Faithful in time: the controller writes in real time while a recorder records (see
quill_services.controller.service), so the receive times the schedule follows are the robot's;
`letter_spans` gives, per write, the robot's own duration and the recorded one, to check that.
"""

from __future__ import annotations

import contextlib
import json
import queue
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path

import zenoh
from quill.transport import wait_matching

from quill_services.recorder.catalog import messages

MATCH_WAIT_S = 3.0


@dataclass
class ReplayReport:
    messages: int = 0
    skipped: int = 0
    duration_s: float = 0.0
    max_lag_s: float = 0.0  # worst lateness against the schedule
    truncated: str = ""


def _selected(topics: list[str] | None) -> Callable[[str], bool]:
    if not topics:
        return lambda _topic: True
    exprs = [zenoh.KeyExpr(t) for t in topics]
    cache: dict[str, bool] = {}

    def wanted(topic: str) -> bool:
        if topic not in cache:
            cache[topic] = any(e.includes(topic) for e in exprs)
        return cache[topic]

    return wanted


def _pause_until(target: float, stop: threading.Event) -> None:
    while (left := target - time.monotonic()) > 0:
        if left > 0.002 and stop.wait(min(left - 0.001, 0.1)):
            return  # the last millisecond is spun, for accuracy


_END = object()
PREFETCH = 8192  # messages read ahead of the schedule


def _prefetched(
    path: Path, wanted: Callable[[str], bool], report: ReplayReport, stop: threading.Event
) -> Iterator[tuple]:
    """The wanted messages of `path`, read (and decompressed) ahead on a thread of their own,
    so reading a chunk never makes the schedule late; a read error is raised here in turn."""
    ahead: queue.Queue = queue.Queue(PREFETCH)
    done = threading.Event()  # the consumer has left

    def read() -> None:
        try:
            for channel, message in messages(path):
                if stop.is_set() or done.is_set():
                    break
                if channel.metadata.get("quill.derived") == "true" or not wanted(channel.topic):
                    report.skipped += 1
                    continue
                ahead.put((channel, message))
        except Exception as exc:
            ahead.put(exc)
        finally:
            ahead.put(_END)

    reader = threading.Thread(target=read, name="replay-reader", daemon=True)
    reader.start()
    try:
        while (item := ahead.get()) is not _END:
            if isinstance(item, Exception):
                raise item
            if stop.is_set():
                break
            yield item
    finally:
        done.set()
        while reader.is_alive():  # unblock a reader waiting to put
            with contextlib.suppress(queue.Empty):
                ahead.get(timeout=0.05)


def replay(
    session: zenoh.Session,
    path: Path,
    speed: float = 1.0,
    topics: list[str] | None = None,
    prefix: str = "",
    stop: threading.Event | None = None,
) -> ReplayReport:
    """Publish the messages of `path` on `session`; returns what was sent and how late."""
    stop = stop or threading.Event()
    wanted = _selected(topics)
    publishers: dict[str, zenoh.Publisher] = {}
    report = ReplayReport()
    t0_wall: float | None = None
    t0_log = 0
    try:
        for channel, message in _prefetched(Path(path), wanted, report, stop):
            pub = publishers.get(channel.topic)
            if pub is None:
                pub = publishers[channel.topic] = session.declare_publisher(
                    prefix + channel.topic, congestion_control=zenoh.CongestionControl.BLOCK
                )
                if len(publishers) == 1:
                    wait_matching(pub, MATCH_WAIT_S)  # let subscribers' declarations arrive
            if t0_wall is not None and speed > 0:
                target = t0_wall + (message.log_time - t0_log) / 1e9 / speed
                _pause_until(target, stop)
                report.max_lag_s = max(report.max_lag_s, time.monotonic() - target)
            pub.put(message.data)
            if t0_wall is None:  # the schedule starts once the first message is out
                t0_wall, t0_log = time.monotonic(), message.log_time
            report.messages += 1
    except Exception as exc:  # damage the index did not show: stop there
        report.truncated = f"{type(exc).__name__}: {exc} (try `quill recordings repair`)"
    finally:
        for pub in publishers.values():
            pub.undeclare()
    report.duration_s = 0.0 if t0_wall is None else time.monotonic() - t0_wall
    return report


@dataclass
class LetterSpan:
    """One write in a recording: the robot's duration (first to last pen state, in its own
    time `t`) and the recorded one (the same two messages' log times)."""

    request_id: str
    robot_s: float
    recorded_s: float

    @property
    def error_share(self) -> float:
        return abs(self.recorded_s - self.robot_s) / self.robot_s if self.robot_s > 0 else 0.0


def letter_spans(path: Path, topic: str = "quill/controller/pen") -> list[LetterSpan]:
    """Per request id on `topic` (PenState), robot vs recorded duration, in recording order."""
    first: dict[str, tuple[float, int]] = {}
    last: dict[str, tuple[float, int]] = {}
    for channel, message in messages(Path(path)):
        if channel.topic != topic:
            continue
        doc = json.loads(message.data)
        rid, t = doc.get("request_id", ""), float(doc["t"])
        first.setdefault(rid, (t, message.log_time))
        last[rid] = (t, message.log_time)
    return [
        LetterSpan(rid, last[rid][0] - t0, (last[rid][1] - ns0) / 1e9)
        for rid, (t0, ns0) in first.items()
    ]

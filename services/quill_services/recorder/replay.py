"""Republish a recording over zenoh with its original relative timing (`quill replay`).

Messages go out in log-time order on `prefix + topic`, spaced by their recorded receive times
divided by `speed` (`speed <= 0`: as fast as possible). `topics` are key expressions; a
message is replayed when its topic is included by one of them.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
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
        for channel, message in messages(Path(path)):
            if stop.is_set():
                break
            if not wanted(channel.topic):
                report.skipped += 1
                continue
            pub = publishers.get(channel.topic)
            if pub is None:
                pub = publishers[channel.topic] = session.declare_publisher(
                    prefix + channel.topic, congestion_control=zenoh.CongestionControl.BLOCK
                )
                if len(publishers) == 1:
                    wait_matching(pub, MATCH_WAIT_S)  # let subscribers' declarations arrive
            if t0_wall is None:
                t0_wall, t0_log = time.monotonic(), message.log_time
            if speed > 0:
                target = t0_wall + (message.log_time - t0_log) / 1e9 / speed
                _pause_until(target, stop)
                report.max_lag_s = max(report.max_lag_s, time.monotonic() - target)
            pub.put(message.data)
            report.messages += 1
    except Exception as exc:  # damage the index did not show: stop there
        report.truncated = f"{type(exc).__name__}: {exc} (try `quill recordings repair`)"
    finally:
        for pub in publishers.values():
            pub.undeclare()
    report.duration_s = 0.0 if t0_wall is None else time.monotonic() - t0_wall
    return report

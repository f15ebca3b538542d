"""Condition waits with a timeout (never sleep-and-hope)."""

from __future__ import annotations

import time
from collections.abc import Callable

import zenoh

__all__ = ["wait_matching", "wait_until"]


def wait_until(predicate: Callable[[], bool], timeout: float, interval: float = 0.01) -> bool:
    """Poll `predicate` until it is true (True) or `timeout` seconds pass (False)."""
    deadline = time.monotonic() + timeout
    while True:
        if predicate():
            return True
        if time.monotonic() >= deadline:
            return False
        time.sleep(interval)


def wait_matching(publisher: zenoh.Publisher, timeout: float) -> bool:
    """Wait until at least one subscriber matches `publisher`."""
    return wait_until(lambda: _matching(publisher), timeout)


def _matching(publisher: zenoh.Publisher) -> bool:
    status = publisher.matching_status  # a MatchingStatus (always truthy), despite the stub
    return bool(getattr(status, "matching", status))

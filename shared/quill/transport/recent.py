"""`RecentOutcomes`: the first outcome of each recent request id, so a repeat is answered alike.

A server that must act at most once per request (a controller write, a stored demonstration)
keeps the outcome of the last `capacity` request ids (least recently used dropped first). A
request whose id is being handled right now waits for that first outcome instead of running
again. Outcomes with a transient error code (`busy`, `rate_limited`, `storage_error`) are not
kept: a retry of those should be tried again. Nor is `unauthorized`: a forged request that
reuses someone's id must not claim it (the genuine request, sent after, is still handled).
The memory is per process (a restarted server forgets); the client's part of exactly-once
is never to re-send a request that reached a server (quill.transport.rpc.request).
"""

from __future__ import annotations

import threading
from collections import OrderedDict
from collections.abc import Callable
from typing import Generic, TypeVar

__all__ = ["DEFAULT_CAPACITY", "TRANSIENT_CODES", "RecentOutcomes"]

DEFAULT_CAPACITY = 1024
TRANSIENT_CODES = frozenset({"busy", "rate_limited", "storage_error", "unauthorized"})

T = TypeVar("T")


class _Pending:
    def __init__(self) -> None:
        self.done = threading.Event()
        self.value: object = None
        self.keep = False


class RecentOutcomes(Generic[T]):
    """Bounded LRU map request id -> first outcome (module docstring)."""

    def __init__(self, capacity: int = DEFAULT_CAPACITY) -> None:
        if capacity < 1:
            raise ValueError(f"capacity must be at least 1, got {capacity}")
        self.capacity = capacity
        self._items: OrderedDict[str, _Pending] = OrderedDict()
        self._lock = threading.Lock()

    def __len__(self) -> int:
        with self._lock:
            return len(self._items)

    def run(
        self, request_id: str, compute: Callable[[], T], keep: Callable[[T], bool]
    ) -> tuple[T, bool]:
        """(outcome, repeat): the first outcome of `request_id`, computing it if new.

        `keep(outcome)` says whether to remember it (False: a later repeat runs again).
        """
        while True:
            with self._lock:
                entry = self._items.get(request_id)
                first = entry is None
                if first:
                    entry = self._items[request_id] = _Pending()
                    while len(self._items) > self.capacity:
                        self._items.popitem(last=False)
                else:
                    self._items.move_to_end(request_id)
            if first:
                break
            entry.done.wait()
            if entry.keep:
                return entry.value, True  # type: ignore[return-value]
            # the first try was not kept (a transient error): this one runs again
        try:
            value = compute()
        except BaseException:
            self._forget(request_id, entry)
            entry.done.set()
            raise
        entry.value, entry.keep = value, bool(keep(value))
        if not entry.keep:
            self._forget(request_id, entry)
        entry.done.set()
        return value, False

    def _forget(self, request_id: str, entry: _Pending) -> None:
        with self._lock:
            if self._items.get(request_id) is entry:
                del self._items[request_id]

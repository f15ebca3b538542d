"""Background retraining: a bounded, coalescing queue of characters and one worker thread.

`request(char)` queues a character unless it is already waiting (repeated demonstrations of
one letter coalesce into one retrain); a request for the character being trained right now
queues one more run, so the newest demonstrations are always included.
"""

from __future__ import annotations

import logging
import threading
from collections.abc import Callable

log = logging.getLogger("quill.learner")


class Retrainer:
    """Run `train(char)` on a worker thread for each requested character, in request order."""

    def __init__(self, train: Callable[[str], None], max_pending: int = 64) -> None:
        self._train = train
        self.max_pending = max_pending
        self._pending: dict[str, None] = {}  # insertion-ordered set
        self._running: str | None = None
        self._closed = False
        self._cond = threading.Condition()
        self._thread = threading.Thread(target=self._work, name="learner-retrain", daemon=True)
        self._thread.start()

    def request(self, char: str) -> bool:
        """Queue `char` (True), or refuse because the queue is full or closed (False)."""
        with self._cond:
            if self._closed:
                return False
            if char in self._pending:
                return True
            if len(self._pending) >= self.max_pending:
                return False
            self._pending[char] = None
            self._cond.notify()
            return True

    def pending(self) -> list[str]:
        """Characters waiting or being trained now."""
        with self._cond:
            running = [self._running] if self._running else []
            return running + [c for c in self._pending if c != self._running]

    def idle(self) -> bool:
        with self._cond:
            return not self._pending and self._running is None

    def _next(self) -> str | None:
        with self._cond:
            while not self._pending and not self._closed:
                self._cond.wait()
            if self._closed:
                return None
            char = next(iter(self._pending))
            del self._pending[char]
            self._running = char
            return char

    def _work(self) -> None:
        while (char := self._next()) is not None:
            try:
                self._train(char)
            except Exception:
                log.exception("retraining %r failed", char)
            finally:
                with self._cond:
                    self._running = None
                    self._cond.notify_all()

    def close(self, timeout: float = 0.0) -> None:
        """Stop taking work; wait up to `timeout` s for a running retrain (a daemon thread)."""
        with self._cond:
            self._closed = True
            self._pending.clear()
            self._cond.notify_all()
        self._thread.join(timeout)

"""Background retraining: a bounded, coalescing queue of characters and one worker thread.

`request(char)` queues a character unless it is already waiting (repeated demonstrations of
one letter coalesce into one retrain); a request for the character being trained right now
queues one more run, so the newest demonstrations are always included.

A retrain that raises `RetryLater` (a storage fault: read-only folder, full disk) is tried
again after a back-off (`backoff_s`, doubling, at most `max_backoff_s`), at most `retries`
times; `on_retry(char, attempt, delay, reason)` and `on_give_up(char, attempts, reason)` say
so (the learner turns them into failure events). A success resets the count.
"""

from __future__ import annotations

import logging
import threading
from collections.abc import Callable

from quill.errors import QuillError

log = logging.getLogger("quill.learner")

__all__ = ["RetryLater", "Retrainer"]


class RetryLater(QuillError, RuntimeError):
    """A retrain could not store its result; worth trying again later."""

    code = "storage_error"


def _ignore(*_args: object) -> None:
    return None


class Retrainer:
    """Run `train(char)` on a worker thread for each requested character, in request order."""

    def __init__(
        self,
        train: Callable[[str], None],
        max_pending: int = 64,
        *,
        retries: int = 6,
        backoff_s: float = 0.5,
        max_backoff_s: float = 30.0,
        on_retry: Callable[[str, int, float, str], None] = _ignore,
        on_give_up: Callable[[str, int, str], None] = _ignore,
    ) -> None:
        self._train = train
        self.max_pending = max_pending
        self.retries, self.backoff_s, self.max_backoff_s = retries, backoff_s, max_backoff_s
        self.on_retry, self.on_give_up = on_retry, on_give_up
        self._pending: dict[str, None] = {}  # insertion-ordered set
        self._waiting: dict[str, threading.Timer] = {}  # retries scheduled
        self._attempts: dict[str, int] = {}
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
            timer = self._waiting.pop(char, None)
            if timer is not None:
                timer.cancel()
            self._pending[char] = None
            self._cond.notify()
            return True

    def pending(self) -> list[str]:
        """Characters waiting, being trained now, or waiting for a retry."""
        with self._cond:
            running = [self._running] if self._running else []
            rest = [c for c in [*self._pending, *self._waiting] if c != self._running]
            return running + list(dict.fromkeys(rest))

    def idle(self) -> bool:
        with self._cond:
            return not self._pending and not self._waiting and self._running is None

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

    def _retry(self, char: str, reason: str) -> None:
        with self._cond:
            attempt = self._attempts.get(char, 0) + 1
            if self._closed:
                return
            if attempt > self.retries:
                self._attempts.pop(char, None)
                give_up = True
            else:
                self._attempts[char] = attempt
                delay = min(self.backoff_s * 2 ** (attempt - 1), self.max_backoff_s)
                if char not in self._pending and char not in self._waiting:
                    timer = threading.Timer(delay, self._fire, args=(char,))
                    timer.daemon = True
                    self._waiting[char] = timer
                    timer.start()
                give_up = False
        if give_up:
            self.on_give_up(char, attempt, reason)
        else:
            self.on_retry(char, attempt, delay, reason)

    def _fire(self, char: str) -> None:
        with self._cond:
            if self._waiting.pop(char, None) is None or self._closed:
                return
            if char not in self._pending:
                self._pending[char] = None
                self._cond.notify()

    def _work(self) -> None:
        while (char := self._next()) is not None:
            try:
                self._train(char)
            except RetryLater as exc:
                self._retry(char, exc.message)
            except Exception:
                log.exception("retraining %r failed", char)
            else:
                with self._cond:
                    self._attempts.pop(char, None)
            finally:
                with self._cond:
                    self._running = None
                    self._cond.notify_all()

    def close(self, timeout: float = 0.0) -> None:
        """Stop taking work; wait up to `timeout` s for a running retrain (a daemon thread)."""
        with self._cond:
            self._closed = True
            self._pending.clear()
            for timer in self._waiting.values():
                timer.cancel()
            self._waiting.clear()
            self._cond.notify_all()
        self._thread.join(timeout)

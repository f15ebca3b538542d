"""`WorkQueue`: a bounded FIFO of jobs run off the zenoh threads by a few workers."""

from __future__ import annotations

import logging
import queue
import threading
import time
from collections.abc import Callable

__all__ = ["WorkQueue"]

log = logging.getLogger("quill.transport")


class WorkQueue:
    """Bounded FIFO of jobs run by a few worker threads; `submit` refuses (False) when full."""

    def __init__(self, name: str, maxsize: int = 64, workers: int = 1) -> None:
        self.name = name
        self.rejected = 0
        self._active = 0  # jobs queued or running
        self._lock = threading.Lock()
        self._jobs: queue.Queue[Callable[[], None] | None] = queue.Queue(maxsize)
        self._threads = [
            threading.Thread(target=self._work, name=f"{name}-{i}", daemon=True)
            for i in range(workers)
        ]
        for thread in self._threads:
            thread.start()

    def submit(self, job: Callable[[], None]) -> bool:
        """Queue `job`; False (and `rejected` counted) when the queue is full."""
        with self._lock:
            self._active += 1
        try:
            self._jobs.put_nowait(job)
            return True
        except queue.Full:
            with self._lock:
                self._active -= 1
            self.rejected += 1
            return False

    @property
    def idle(self) -> bool:
        """No job is queued or running."""
        return self._active == 0

    def _work(self) -> None:
        while (job := self._jobs.get()) is not None:
            try:
                job()
            except Exception:
                log.exception("job in work queue %s failed", self.name)
            finally:
                with self._lock:
                    self._active -= 1

    def close(self, timeout: float = 5.0) -> None:
        """Let queued jobs finish, then stop the workers (waits at most `timeout`)."""
        for _ in self._threads:
            self._jobs.put(None)
        deadline = time.monotonic() + timeout
        for thread in self._threads:
            thread.join(max(0.0, deadline - time.monotonic()))

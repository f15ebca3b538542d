"""`ServiceRunner`: the lifetime of one service process.

A context manager that opens the session (`.session`), turns SIGINT/SIGTERM into `.stopping`
(a threading.Event; the same signal again > 2 s later exits at once), runs `.add_closer(fn)`
cleanups LIFO before the session closes, and announces readiness with the liveliness token
`quill/alive/<service>`: on entry (`ready=True`, for processes that serve at once), or when
the service calls `.ready()` once its queryables are declared (`ready=False`; `.wait()`
announces it at the latest). With it comes the readiness token `quill/ready/<service>`
(quill.transport.liveliness), unless `serving_later=True`: then the service declares it
itself with `.serving()` once it can do its job (`.serving(char)`: it can serve `char`).
"""

from __future__ import annotations

import atexit
import logging
import os
import signal
import threading
import time
from collections.abc import Callable
from typing import Any

import zenoh

from quill import keys
from quill.config import Settings, load_settings
from quill.transport.liveliness import declare_alive, declare_ready
from quill.transport.session import open_session

__all__ = ["ServiceRunner"]

log = logging.getLogger("quill.transport")

FORCE_EXIT_AFTER_S = 2.0  # a repeated signal sooner than this is a duplicate (uv, a shell)


class ServiceRunner:
    """Run a service process: session, readiness token, signals, cleanup (module doc)."""

    def __init__(
        self,
        service: str,
        settings: Settings | None = None,
        *,
        signals: bool = True,
        ready: bool = True,
        serving_later: bool = False,
    ) -> None:
        keys.alive(service)  # validates the name early
        self.service = service
        self.settings = settings or load_settings()
        self.stopping = threading.Event()
        self.session: zenoh.Session | None = None
        self._signals = signals
        self._ready_on_enter = ready
        self._token: zenoh.LivelinessToken | None = None
        self._serving_later = serving_later
        self._ready_tokens: dict[str | None, zenoh.LivelinessToken] = {}
        self._tokens_lock = threading.Lock()
        self._closers: list[Callable[[], None]] = []
        self._previous: dict[int, Any] = {}
        self._closed = False
        self._signalled_at: float | None = None

    def __enter__(self) -> ServiceRunner:
        if self._signals and threading.current_thread() is threading.main_thread():
            for signum in (signal.SIGINT, signal.SIGTERM):
                self._previous[signum] = signal.signal(signum, self._on_signal)
        self.session = open_session(self.settings)
        atexit.register(self.close)
        if self._ready_on_enter:
            self.ready()
        return self

    def __exit__(self, *_exc: object) -> None:
        self.close()

    def ready(self) -> None:
        """Declare the liveliness token: the service answers now (idempotent)."""
        if self._token is None and self.session is not None and not self._closed:
            self._token = declare_alive(self.session, self.service)
            if not self._serving_later:
                self.serving()

    def serving(self, char: str | None = None) -> bool:
        """Declare `quill/ready/<service>` (with `char`: `.../<char>`), idempotent; False if
        the runner is closed (nothing declared)."""
        with self._tokens_lock:
            if self._closed or self.session is None:
                return False
            if char not in self._ready_tokens:
                self._ready_tokens[char] = declare_ready(self.session, self.service, char)
            return True

    def is_serving(self, char: str | None = None) -> bool:
        return char in self._ready_tokens

    def _on_signal(self, signum: int, _frame: object) -> None:
        now = time.monotonic()
        if self._signalled_at is not None and now - self._signalled_at > FORCE_EXIT_AFTER_S:
            os._exit(128 + signum)  # asked again, well after the first: the user insists
        if self._signalled_at is None:
            self._signalled_at = now
            log.info("%s: signal %d, stopping", self.service, signum)
        self.stopping.set()

    def stop(self) -> None:
        self.stopping.set()

    def wait(self, timeout: float | None = None) -> bool:
        """Announce readiness if not done yet, then block until a stop is requested (True)
        or `timeout` passes (False)."""
        self.ready()
        deadline = None if timeout is None else time.monotonic() + timeout
        while not self.stopping.wait(0.2):
            if deadline is not None and time.monotonic() >= deadline:
                return False
        return True

    def add_closer(self, closer: Callable[[], None]) -> None:
        """Run `closer()` on exit, before the session closes (last added runs first)."""
        self._closers.append(closer)

    def close(self) -> None:
        """Run closers, undeclare the token, close the session; idempotent."""
        if self._closed:
            return
        self._closed = True
        self.stopping.set()
        for closer in reversed(self._closers):
            try:
                closer()
            except Exception:
                log.exception("%s: closer failed", self.service)
        with self._tokens_lock:
            tokens, self._ready_tokens = list(self._ready_tokens.values()), {}
        for token in tokens:
            token.undeclare()
        if self._token is not None:
            self._token.undeclare()
        if self.session is not None and not self.session.is_closed():
            self.session.close()
        for signum, handler in self._previous.items():
            signal.signal(signum, handler)
        atexit.unregister(self.close)

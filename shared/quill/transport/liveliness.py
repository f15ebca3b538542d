"""Liveliness: a service is *ready* while its token `quill/alive/<service>` is visible.

A service declares the token once it answers (see `ServiceRunner.ready`); zenoh withdraws it
when the session closes or the process dies. Readiness is awaited through these tokens, never
through a process's output: `wait_alive(session, service, timeout)`.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable

import zenoh

from quill import keys

__all__ = ["alive_services", "declare_alive", "wait_alive", "watch_alive"]


def declare_alive(session: zenoh.Session, service: str) -> zenoh.LivelinessToken:
    """Declare `quill/alive/<service>`; it disappears when the session closes or dies."""
    return session.liveliness().declare_token(keys.alive(service))


def alive_services(session: zenoh.Session, timeout: float = 1.0) -> set[str]:
    """Names of the services whose liveliness token is visible now."""
    found = set()
    for reply in session.liveliness().get(keys.ALIVE_ALL, timeout=timeout):
        if reply.ok is not None:
            found.add(keys.service_of_alive(str(reply.ok.key_expr)))
    return found


def watch_alive(session: zenoh.Session, on_change: Callable[[str, bool], None]) -> zenoh.Subscriber:
    """Call `on_change(service, alive)` for present tokens and every later change."""

    def _on_sample(sample: zenoh.Sample) -> None:
        service = keys.service_of_alive(str(sample.key_expr))
        on_change(service, sample.kind == zenoh.SampleKind.PUT)

    return session.liveliness().declare_subscriber(keys.ALIVE_ALL, _on_sample, history=True)


def wait_alive(
    session: zenoh.Session,
    services: str | set[str] | list[str] | tuple[str, ...],
    timeout: float,
    *,
    cancel: Callable[[], bool] | None = None,
) -> bool:
    """Wait until every one of `services` has a visible token (True), or `timeout` (False).

    `cancel()` (polled) ends the wait early with False, e.g. when the awaited process exited.
    """
    wanted = {services} if isinstance(services, str) else set(services)
    for name in wanted:
        keys.alive(name)  # a bad name fails now, not after the timeout
    seen: set[str] = set()
    lock, done = threading.Lock(), threading.Event()

    def on_change(service: str, alive: bool) -> None:
        with lock:
            (seen.add if alive else seen.discard)(service)
            if wanted <= seen:
                done.set()

    subscriber = watch_alive(session, on_change)
    try:
        deadline = time.monotonic() + timeout
        while not done.wait(min(0.1, max(0.0, deadline - time.monotonic()))):
            if time.monotonic() >= deadline or (cancel is not None and cancel()):
                break
        return done.is_set()
    finally:
        subscriber.undeclare()

"""Liveliness: a service is *alive* while its token `quill/alive/<service>` is visible, and
*ready* (able to serve what it is for) while `quill/ready/<service>` is.

A service declares `alive` once its keys answer (see `ServiceRunner.ready`) and `ready` once
it can do its job: the controller and recorder at the same moment, the learner once every
character it will train is trained, the synthesizer once it holds every model the learner has
published (and at least one), plus `quill/ready/synthesizer/<char>` per character it can
serve. zenoh withdraws the tokens when the session closes or the process dies. They are
awaited through these tokens, never through a process's output: `wait_alive`, `wait_ready`.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable

import zenoh

from quill import keys

__all__ = [
    "alive_services",
    "declare_alive",
    "declare_ready",
    "wait_alive",
    "wait_ready",
    "watch_alive",
    "watch_ready",
]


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
        return _wait(done, timeout, cancel)
    finally:
        subscriber.undeclare()


def declare_ready(
    session: zenoh.Session, service: str, char: str | None = None
) -> zenoh.LivelinessToken:
    """Declare `quill/ready/<service>` (or `.../<char>`): it serves now."""
    return session.liveliness().declare_token(keys.ready(service, char))


def watch_ready(
    session: zenoh.Session, on_change: Callable[[str, str | None, bool], None]
) -> zenoh.Subscriber:
    """Call `on_change(service, char or None, ready)` for present readiness tokens and every
    later change."""

    def _on_sample(sample: zenoh.Sample) -> None:
        try:
            service, char = keys.ready_of(str(sample.key_expr))
        except keys.KeyExprError:
            return
        on_change(service, char, sample.kind == zenoh.SampleKind.PUT)

    return session.liveliness().declare_subscriber(keys.READY_ALL, _on_sample, history=True)


def wait_ready(
    session: zenoh.Session,
    services: str | set[str] | list[str] | tuple[str, ...],
    timeout: float,
    *,
    chars: str = "",
    cancel: Callable[[], bool] | None = None,
) -> bool:
    """Wait until every one of `services` is ready and, with `chars`, every service among them
    that serves characters can serve each of them (True), or `timeout` (False)."""
    wanted = {services} if isinstance(services, str) else set(services)
    for name in wanted:
        keys.ready(name)
    seen: set[tuple[str, str | None]] = set()
    lock, done = threading.Lock(), threading.Event()
    per_char = {"synthesizer"} & wanted

    def on_change(service: str, char: str | None, ready: bool) -> None:
        with lock:
            (seen.add if ready else seen.discard)((service, char))
            if all((s, None) in seen for s in wanted) and all(
                (s, c) in seen for s in per_char for c in chars
            ):
                done.set()

    subscriber = watch_ready(session, on_change)
    try:
        return _wait(done, timeout, cancel)
    finally:
        subscriber.undeclare()


def _wait(done: threading.Event, timeout: float, cancel: Callable[[], bool] | None) -> bool:
    """Wait for `done` at most `timeout` s, giving up early once `cancel()` says so."""
    deadline = time.monotonic() + timeout
    while not done.wait(min(0.1, max(0.0, deadline - time.monotonic()))):
        if time.monotonic() >= deadline or (cancel is not None and cancel()):
            break
    return done.is_set()

"""Zenoh for quill: sessions, liveliness, request/reply with events, service lifetime, router.

Everything takes a `quill.config.Settings` (`None` means `load_settings()`). By concern:

- `config`: `zenoh_config(settings)`, `embedded_endpoints`, TLS and user/password entries.
- `session`: `open_session(settings)` (embedded peer slots, client, router modes),
  `sample_time_ns(sample)`.
- `liveliness`: `declare_alive`, `alive_services`, `watch_alive`, `wait_alive` (a service is
  alive while its token `quill/alive/<service>` is visible) and `declare_ready`,
  `watch_ready`, `wait_ready` (ready, able to serve: `quill/ready/<service>[/<char>]`).
- `rpc`: `Endpoint` / `serve` (decode, validate, handle, reply or `ErrorReply`, `busy` when
  the queue is full, an `Event` per call), `error_reply(exc)`, `request(...)` and
  `RequestError`; `Queriers` (queriers kept per key for `request`).
- `events`: `publish_event`, `event_json`; `work`: `WorkQueue`; `waiting`: `wait_until`,
  `wait_matching`.
- `runner`: `ServiceRunner(service, settings)`; `router`: `run_router(settings)`, also
  `python -m quill.transport.router`.
"""

from __future__ import annotations

from quill.transport.config import DEFAULT_ROUTER_ENDPOINT, embedded_endpoints, zenoh_config
from quill.transport.events import MAX_EVENT_BODY_BYTES, MAX_EVENT_KEY, event_json, publish_event
from quill.transport.liveliness import (
    alive_services,
    declare_alive,
    declare_ready,
    wait_alive,
    wait_ready,
    watch_alive,
    watch_ready,
)
from quill.transport.rpc import (
    Call,
    Endpoint,
    Outcome,
    Queriers,
    RequestError,
    decoder,
    error_reply,
    request,
    serve,
)
from quill.transport.runner import ServiceRunner
from quill.transport.session import open_session, sample_time_ns
from quill.transport.waiting import wait_matching, wait_until
from quill.transport.work import WorkQueue

__all__ = [
    "DEFAULT_ROUTER_ENDPOINT",
    "MAX_EVENT_BODY_BYTES",
    "MAX_EVENT_KEY",
    "Call",
    "Endpoint",
    "Outcome",
    "Queriers",
    "RequestError",
    "ServiceRunner",
    "WorkQueue",
    "alive_services",
    "declare_alive",
    "declare_ready",
    "decoder",
    "embedded_endpoints",
    "error_reply",
    "event_json",
    "open_session",
    "publish_event",
    "request",
    "run_router",
    "sample_time_ns",
    "serve",
    "wait_alive",
    "wait_matching",
    "wait_ready",
    "wait_until",
    "watch_alive",
    "watch_ready",
    "zenoh_config",
]


def __getattr__(name: str):
    # `run_router` is loaded on first use, so that `python -m quill.transport.router` runs a
    # module not yet imported by this package (runpy warns otherwise).
    if name == "run_router":
        from quill.transport.router import run_router

        return run_router
    raise AttributeError(f"module 'quill.transport' has no attribute {name!r}")

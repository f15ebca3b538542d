"""Zenoh sessions for quill: one factory, liveliness, request/reply with events, clean shutdown.

API summary (everything takes a `quill.config.Settings`; `None` means `load_settings()`):

- `open_session(settings) -> zenoh.Session`, by `settings.mode`:
  * "peer" (default, "embedded"): multicast scouting off. Without `QUILL_LISTEN`, the process
    claims the first free *peer slot*: it listens on `tcp/127.0.0.1:<port_base + i>` for the
    lowest free `i < peer_slots` and connects to every lower slot (zenoh retries those in the
    background; higher slots dial it), so up to `peer_slots` processes on one machine form a
    full mesh without multicast or a router, one link per pair, healing when one restarts;
    past the last slot a process listens on an ephemeral port and dials every slot.
    With `QUILL_LISTEN` set, listen/connect are used exactly as configured.
  * "client": connects to `QUILL_CONNECT` (default `tcp/127.0.0.1:7447`), retrying for
    `connect_timeout_s`. * "router": listens on `QUILL_LISTEN` (default `tcp/127.0.0.1:7447`).
  TLS (`tls_root_ca`, `tls_cert`, `tls_key`, `tls_mtls`), user/password (`user`, `password`,
  router side `auth_dictionary`) and raw `zenoh:` overrides come from the settings.
  Publications carry a zenoh HLC timestamp (`sample_time_ns(sample)`) unless timestamping=false.
- `ServiceRunner(service, settings)`: context manager for a service process; opens the session
  (`.session`), declares the liveliness token `quill/alive/<service>`, turns SIGINT/SIGTERM
  into `.stopping` (a threading.Event; the same signal again > 2 s later exits at once),
  `.wait()` blocks until then, `.add_closer(fn)` registers cleanup run LIFO before the session
  closes on exit.
- `declare_alive(session, service)`, `alive_services(session) -> set[str]`,
  `watch_alive(session, on_change(service, alive))`.
- `serve(session, service, what, key, request_type, handler, work=None)`: queryable; decodes
  the payload (empty payload = `{}`) with `request_type.from_json`, calls
  `handler(request, key) -> Message`, replies; `MessageError(code, msg)` from decoding or the
  handler becomes an `ErrorReply` (reply_err); every query publishes an `Event` on
  `quill/events/<service>/<what>` with request and reply. With `work=WorkQueue(...)` handlers
  run off the zenoh thread and a full queue answers `busy`.
- `request(session, key, message, reply_type, timeout) -> reply` raising `RequestError`
  (`.code`: the server's code, or `no_reply`); retries while no queryable matches yet.
- `WorkQueue(name, maxsize, workers)`: bounded job queue; `submit(fn) -> bool`, `close()`.
- `wait_until(predicate, timeout)`, `wait_matching(publisher, timeout)`: condition waits.
- `run_router(settings)` / `quill router` / `python -m quill.transport router`: a Python
  zenoh router for hosts without zenohd.
"""

from __future__ import annotations

import argparse
import atexit
import contextlib
import json
import logging
import os
import queue
import signal
import sys
import threading
import time
from collections.abc import Callable
from typing import Any, TypeVar

import zenoh

from quill import keys
from quill.config import ConfigError, Settings, load_settings
from quill.messages.base import Message, MessageError
from quill.messages.events import ErrorReply, Event

log = logging.getLogger("quill.transport")

M = TypeVar("M", bound=Message)
Handler = Callable[[Any, str], Message]

DEFAULT_ROUTER_ENDPOINT = "tcp/127.0.0.1:7447"
MAX_EVENT_BODY_BYTES = 1024 * 1024
RETRY_UNMATCHED_S = 0.05  # pause between queries that found no queryable at all
FORCE_EXIT_AFTER_S = 2.0  # a repeated signal sooner than this is a duplicate (uv, a shell)
_BIND_ERRORS = ("Address already in use", "Can not create a new TCP listener")
_QUIET = "zenoh::net::runtime::orchestrator=error"  # slot probing warns on every taken port
_log_started = False


class RequestError(MessageError):
    """A request got an error reply (server's code) or no reply at all (`no_reply`)."""


# --- configuration -----------------------------------------------------------------------


def embedded_endpoints(settings: Settings) -> list[str]:
    """The loopback endpoints of every embedded peer slot."""
    return [f"tcp/127.0.0.1:{settings.port_base + i}" for i in range(settings.peer_slots)]


def _put(config: zenoh.Config, path: str, value: Any) -> None:
    config.insert_json5(path, json.dumps(value))


def _security(settings: Settings) -> dict[str, Any]:
    """Zenoh config entries for TLS and user/password authentication."""
    out: dict[str, Any] = {}
    tls = "transport/link/tls"
    if settings.tls_root_ca:
        out[f"{tls}/root_ca_certificate"] = str(settings.tls_root_ca)
    if settings.tls_cert and settings.tls_key:
        out[f"{tls}/listen_certificate"] = str(settings.tls_cert)
        out[f"{tls}/listen_private_key"] = str(settings.tls_key)
        if settings.tls_mtls:
            out[f"{tls}/connect_certificate"] = str(settings.tls_cert)
            out[f"{tls}/connect_private_key"] = str(settings.tls_key)
    if settings.tls_mtls:
        out[f"{tls}/enable_mtls"] = True
    if settings.user or settings.password:
        if not (settings.user and settings.password):
            raise ConfigError("QUILL_USER and QUILL_PASSWORD must be set together")
        out["transport/auth/usrpwd/user"] = settings.user
        out["transport/auth/usrpwd/password"] = settings.password
    if settings.auth_dictionary:
        out["transport/auth/usrpwd/dictionary_file"] = str(settings.auth_dictionary)
    return out


def zenoh_config(
    settings: Settings, *, listen: list[str] | None = None, connect: list[str] | None = None
) -> zenoh.Config:
    """The zenoh.Config for `settings`; `listen`/`connect` replace the configured endpoints."""
    config = zenoh.Config()
    _put(config, "mode", settings.mode)
    _put(config, "scouting/multicast/enabled", False)
    _put(config, "timestamping/enabled", settings.timestamping)
    _put(
        config,
        "connect/retry",
        {"period_init_ms": 250, "period_max_ms": 1000, "period_increase_factor": 2},
    )
    connect = settings.connect if connect is None else connect
    listen = settings.listen if listen is None else listen
    if settings.mode == "client" and not connect:
        connect = [DEFAULT_ROUTER_ENDPOINT]
    if settings.mode == "router" and not listen:
        listen = [DEFAULT_ROUTER_ENDPOINT]
    _put(config, "connect/endpoints", list(connect))
    _put(config, "listen/endpoints", list(listen) if settings.mode != "client" else [])
    for path, value in {**_security(settings), **settings.zenoh}.items():
        _put(config, path, value)
    return config


# --- sessions ----------------------------------------------------------------------------


def _start_log(settings: Settings) -> None:
    global _log_started
    if not _log_started:
        _log_started = True
        with contextlib.suppress(Exception):  # a logger is already installed: keep it
            zenoh.init_log_from_env_or(f"{settings.log},{_QUIET}")


def _is_bind_error(exc: Exception) -> bool:
    return any(text in str(exc) for text in _BIND_ERRORS)


def _open_embedded(settings: Settings) -> zenoh.Session:
    """Claim the first free peer slot; connect to every lower slot (retried in the background).

    Each pair of processes is linked exactly once (the higher slot dials the lower): two
    processes dialling each other at once make a second link, and zenoh can lose samples in
    flight while it settles on one.
    """
    slots = embedded_endpoints(settings)
    for index, endpoint in enumerate(slots):
        lower = slots[:index] + list(settings.connect)  # higher slots connect to us: one link
        try:
            return zenoh.open(zenoh_config(settings, listen=[endpoint], connect=lower))
        except zenoh.ZError as exc:
            if not _is_bind_error(exc):
                raise
    log.warning("all %d peer slots are taken; listening on an ephemeral port", len(slots))
    overflow = zenoh_config(settings, listen=["tcp/127.0.0.1:0"], connect=slots)
    return zenoh.open(overflow)


def _open_client(settings: Settings) -> zenoh.Session:
    """Connect to the router, retrying until `connect_timeout_s` has passed."""
    deadline = time.monotonic() + settings.connect_timeout_s
    delay = 0.1
    while True:
        try:
            return zenoh.open(zenoh_config(settings))
        except zenoh.ZError as exc:
            if time.monotonic() + delay > deadline:
                endpoints = ", ".join(settings.connect or [DEFAULT_ROUTER_ENDPOINT])
                raise ConnectionError(
                    f"could not connect to a zenoh router at {endpoints} within "
                    f"{settings.connect_timeout_s:g} s ({exc}). Is it running (`quill router` "
                    "or zenohd)? Do QUILL_CONNECT, the TLS files and QUILL_USER/QUILL_PASSWORD "
                    "match the router's?"
                ) from None
            time.sleep(delay)
            delay = min(delay * 2, 1.0)


def open_session(settings: Settings | None = None) -> zenoh.Session:
    """Open a zenoh session as configured (see the module docstring for the modes)."""
    settings = settings or load_settings()
    _start_log(settings)
    if settings.mode == "peer" and not settings.listen:
        return _open_embedded(settings)
    if settings.mode == "client":
        return _open_client(settings)
    return zenoh.open(zenoh_config(settings))


def sample_time_ns(sample: zenoh.Sample) -> int | None:
    """The sender's zenoh timestamp in ns since the UNIX epoch, if the sample carries one."""
    stamp = sample.timestamp
    return None if stamp is None else stamp.get_time_as_ntp64().as_nanos()


# --- liveliness --------------------------------------------------------------------------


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


# --- waiting -----------------------------------------------------------------------------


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


# --- bounded work ------------------------------------------------------------------------


class WorkQueue:
    """Bounded FIFO of jobs run by a few worker threads; `submit` refuses (False) when full."""

    def __init__(self, name: str, maxsize: int = 64, workers: int = 1) -> None:
        self.name = name
        self.rejected = 0
        self._jobs: queue.Queue[Callable[[], None] | None] = queue.Queue(maxsize)
        self._threads = [
            threading.Thread(target=self._work, name=f"{name}-{i}", daemon=True)
            for i in range(workers)
        ]
        for thread in self._threads:
            thread.start()

    def submit(self, job: Callable[[], None]) -> bool:
        try:
            self._jobs.put_nowait(job)
            return True
        except queue.Full:
            self.rejected += 1
            return False

    def _work(self) -> None:
        while (job := self._jobs.get()) is not None:
            try:
                job()
            except Exception:
                log.exception("job in work queue %s failed", self.name)

    def close(self, timeout: float = 5.0) -> None:
        """Let queued jobs finish, then stop the workers (waits at most `timeout`)."""
        for _ in self._threads:
            self._jobs.put(None)
        deadline = time.monotonic() + timeout
        for thread in self._threads:
            thread.join(max(0.0, deadline - time.monotonic()))


# --- request / reply ---------------------------------------------------------------------


def _body(message: Message | None, field: str, omitted: list[str]) -> dict[str, Any] | None:
    if message is None:
        return None
    body = message.to_dict()
    if len(json.dumps(body)) > MAX_EVENT_BODY_BYTES:
        omitted.append(field)
        return None
    return body


def publish_event(
    session: zenoh.Session,
    service: str,
    what: str,
    key: str,
    request: Message | None,
    reply: Message | None,
    error: ErrorReply | None = None,
    duration_ms: float = 0.0,
) -> None:
    """Publish the `Event` of one request-reply on `quill/events/<service>/<what>`."""
    omitted: list[str] = []
    event = Event(
        service=service,
        what=what,
        key=key,
        ok=error is None,
        request=_body(request, "request", omitted),
        reply=_body(reply, "reply", omitted),
        error=error,
        duration_ms=duration_ms,
        time_ns=time.time_ns(),
        omitted=omitted,
    )
    try:
        session.put(keys.event(service, what), event.to_json())
    except zenoh.ZError as exc:  # the session is closing; the reply already went out
        log.debug("event %s/%s not published: %s", service, what, exc)


def _answer(
    session: zenoh.Session,
    service: str,
    what: str,
    query: zenoh.Query,
    request_type: type[Message],
    handler: Handler,
) -> None:
    """Decode, handle, reply (ok or error), then publish the event."""
    started = time.perf_counter()
    key = str(query.key_expr)
    request: Message | None = None
    reply: Message | None = None
    error: ErrorReply | None = None
    try:
        payload = query.payload.to_bytes() if query.payload is not None else b""
        request = request_type.from_json(payload or b"{}")
        reply = handler(request, key)
    except MessageError as exc:
        error = ErrorReply(code=exc.code, message=str(exc)[:4096])
    except Exception as exc:
        log.exception("%s: handler for %s failed", service, key)
        error = ErrorReply(code="internal", message=f"{type(exc).__name__}: {exc}"[:4096])
    try:
        if error is None and reply is not None:
            query.reply(query.key_expr, reply.to_json())
        else:
            query.reply_err((error or ErrorReply(code="internal", message="no reply")).to_json())
    finally:
        query.drop()
    elapsed = (time.perf_counter() - started) * 1000.0
    publish_event(session, service, what, key, request, reply, error, elapsed)


def serve(
    session: zenoh.Session,
    service: str,
    what: str,
    key: str,
    request_type: type[Message],
    handler: Handler,
    work: WorkQueue | None = None,
) -> zenoh.Queryable:
    """Declare a queryable on `key` answering with `handler(request, key)`; see module doc."""

    def _on_query(query: zenoh.Query) -> None:
        job = lambda: _answer(session, service, what, query, request_type, handler)  # noqa: E731
        if work is None:
            job()
        elif not work.submit(job):
            busy = ErrorReply(code="busy", message=f"{service} is busy; retry in a moment")
            query.reply_err(busy.to_json())
            query.drop()
            publish_event(session, service, what, str(query.key_expr), None, None, busy)

    return session.declare_queryable(key, _on_query)


def _first_reply(replies: Any, reply_type: type[M]) -> M | None:
    for reply in replies:
        if reply.ok is not None:
            return reply_type.from_json(reply.ok.payload.to_bytes())
        raw = reply.err.payload.to_bytes()
        try:
            err = ErrorReply.from_json(raw)
        except MessageError:
            raise RequestError("error", raw.decode(errors="replace")[:4096]) from None
        raise RequestError(err.code, err.message)
    return None


def request(
    session: zenoh.Session,
    key: str,
    message: Message | None,
    reply_type: type[M],
    timeout: float = 5.0,
) -> M:
    """Query `key`; return the first reply decoded as `reply_type`, or raise RequestError.

    While no queryable is known for `key` (a service still starting, or its declaration not
    yet arrived), the query is retried until `timeout`; a query that reached a queryable is
    never sent twice.
    """
    payload = None if message is None else message.to_json()
    deadline = time.monotonic() + timeout
    while (left := deadline - time.monotonic()) > 0:
        found = _first_reply(session.get(key, payload=payload, timeout=left), reply_type)
        if found is not None:
            return found
        time.sleep(min(RETRY_UNMATCHED_S, max(0.0, deadline - time.monotonic())))
    raise RequestError(
        "no_reply",
        f"nothing answered {key} within {timeout:g} s; is the service up? "
        f"(liveliness: {keys.ALIVE_ALL})",
    )


# --- service lifetime --------------------------------------------------------------------


class ServiceRunner:
    """Run a service process: session, liveliness token, signals, cleanup (see module doc)."""

    def __init__(self, service: str, settings: Settings | None = None, *, signals: bool = True):
        keys.alive(service)  # validates the name early
        self.service = service
        self.settings = settings or load_settings()
        self.stopping = threading.Event()
        self.session: zenoh.Session | None = None
        self._signals = signals
        self._token: zenoh.LivelinessToken | None = None
        self._closers: list[Callable[[], None]] = []
        self._previous: dict[int, Any] = {}
        self._closed = False
        self._signalled_at: float | None = None

    def __enter__(self) -> ServiceRunner:
        if self._signals and threading.current_thread() is threading.main_thread():
            for signum in (signal.SIGINT, signal.SIGTERM):
                self._previous[signum] = signal.signal(signum, self._on_signal)
        self.session = open_session(self.settings)
        self._token = declare_alive(self.session, self.service)
        atexit.register(self.close)
        return self

    def __exit__(self, *_exc: object) -> None:
        self.close()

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
        """Block until a stop is requested (True) or `timeout` passes (False)."""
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
        if self._token is not None:
            self._token.undeclare()
        if self.session is not None and not self.session.is_closed():
            self.session.close()
        for signum, handler in self._previous.items():
            signal.signal(signum, handler)
        atexit.unregister(self.close)


# --- router ------------------------------------------------------------------------------


def run_router(settings: Settings | None = None) -> int:
    """Run a zenoh router in this process until SIGINT/SIGTERM."""
    settings = (settings or load_settings()).model_copy(update={"mode": "router"})
    listen = settings.listen or [DEFAULT_ROUTER_ENDPOINT]
    with ServiceRunner("router", settings) as runner:
        print(f"quill router {runner.session.zid()} listening on {', '.join(listen)}", flush=True)
        runner.wait()
    return 0


def _router_command(args: argparse.Namespace) -> int:
    overrides = {"listen": args.listen} if args.listen else {}
    return run_router(load_settings(**overrides))


def register(sub: argparse._SubParsersAction) -> None:
    """Add `quill router` to the CLI."""
    parser = sub.add_parser("router", help="run a zenoh router (where no zenohd exists)")
    parser.add_argument(
        "--listen",
        nargs="+",
        default=None,
        help=f"endpoints (default QUILL_LISTEN or {DEFAULT_ROUTER_ENDPOINT})",
    )
    parser.set_defaults(func=_router_command)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m quill.transport")
    register(parser.add_subparsers(dest="command", required=True))
    args = parser.parse_args(argv)
    return int(args.func(args) or 0)


if __name__ == "__main__":
    sys.exit(main())

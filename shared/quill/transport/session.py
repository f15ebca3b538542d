"""`open_session(settings)`: one zenoh session factory for every quill process.

By `settings.mode`:
- "peer" (default, "embedded"): multicast scouting off. Without `QUILL_LISTEN`, the process
  claims the first free *peer slot*: it listens on `tcp/127.0.0.1:<port_base + i>` for the
  lowest free `i < peer_slots` and connects to every lower slot (zenoh retries those in the
  background; higher slots dial it), so up to `peer_slots` processes on one machine form a
  full mesh without multicast or a router, one link per pair, healing when one restarts;
  past the last slot a process listens on an ephemeral port and dials every slot.
  With `QUILL_LISTEN` set, listen/connect are used exactly as configured.
- "client": connects to `QUILL_CONNECT` (default `tcp/127.0.0.1:7447`), retrying for
  `connect_timeout_s`.
- "router": listens on `QUILL_LISTEN` (default `tcp/127.0.0.1:7447`).

Publications carry a zenoh HLC timestamp (`sample_time_ns(sample)`) unless timestamping=false.
"""

from __future__ import annotations

import contextlib
import logging
import time

import zenoh

from quill.config import Settings, load_settings
from quill.transport.config import DEFAULT_ROUTER_ENDPOINT, embedded_endpoints, zenoh_config

__all__ = ["open_session", "sample_time_ns"]

log = logging.getLogger("quill.transport")

# zenoh reports a taken port only as text (a ZError has no kind); these are its two wordings.
_BIND_ERRORS = ("Address already in use", "Can not create a new TCP listener")
# slot probing warns on every taken port; a query left once its first good reply came (rpc:
# replicas) warns when the others' final answers arrive
_QUIET = "zenoh::net::runtime::orchestrator=error,zenoh::api::session=error"
_log_started = False


def _start_log(settings: Settings) -> None:
    global _log_started
    if not _log_started:
        _log_started = True
        with contextlib.suppress(Exception):  # a logger is already installed: keep it
            zenoh.init_log_from_env_or(f"{settings.log},{_QUIET}")


def _is_bind_error(exc: zenoh.ZError) -> bool:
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

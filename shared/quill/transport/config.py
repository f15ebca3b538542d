"""The zenoh configuration of a quill process: mode, endpoints, TLS and user/password.

Everything comes from `quill.config.Settings`: `mode` ("peer", "client" or "router"),
`listen`/`connect` endpoints, the embedded peer slots (`port_base`, `peer_slots`), the TLS
files (`tls_root_ca`, `tls_cert`, `tls_key`, `tls_mtls`), `user`/`password` (router side
`auth_dictionary`), the router's role access control (`acl`, `acl_roles`: `quill.access`)
and raw `zenoh:` overrides, applied last.

A listen endpoint other hosts can reach must use TLS and authentication, or the process
refuses to start (`check_listen`; `QUILL_ALLOW_INSECURE=1` overrides). Loopback needs nothing.
"""

from __future__ import annotations

import ipaddress
import json
from typing import Any

import zenoh

from quill.access import access_control, load_roles
from quill.config import ConfigError, Settings

__all__ = [
    "DEFAULT_ROUTER_ENDPOINT",
    "check_listen",
    "embedded_endpoints",
    "entries",
    "is_loopback",
    "router_entries",
    "zenoh_config",
]

DEFAULT_ROUTER_ENDPOINT = "tcp/127.0.0.1:7447"


def embedded_endpoints(settings: Settings) -> list[str]:
    """The loopback endpoints of every embedded peer slot."""
    return [f"tcp/127.0.0.1:{settings.port_base + i}" for i in range(settings.peer_slots)]


def _put(config: zenoh.Config, path: str, value: Any) -> None:
    config.insert_json5(path, json.dumps(value))


def security(settings: Settings) -> dict[str, Any]:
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


LOOPBACK_HOSTS = ("localhost", "::1")
_LOCAL_PROTOCOLS = ("unixsock-stream", "unixpipe", "vsock")
_TLS_PROTOCOLS = ("tls", "quic")


def _host(endpoint: str) -> tuple[str, str]:
    """(protocol, host) of a zenoh endpoint like `tcp/10.0.0.1:7447#iface=eth0`."""
    locator = endpoint.split("#", 1)[0].split("?", 1)[0]
    protocol, _, address = locator.partition("/")
    host = address.rsplit(":", 1)[0] if ":" in address else address
    return protocol.lower(), host.strip("[]").lower()


def is_loopback(endpoint: str) -> bool:
    """True if `endpoint` is reachable only from this host (loopback or a local socket)."""
    protocol, host = _host(endpoint)
    if protocol in _LOCAL_PROTOCOLS:
        return True
    if host in LOOPBACK_HOSTS:
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False  # a host name (other than localhost) or a wildcard: other hosts can reach


def check_listen(settings: Settings, listen: list[str]) -> None:
    """Refuse (ConfigError) to listen beyond loopback without TLS and authentication.

    An endpoint other hosts can reach needs a `tls/` (or `quic/`) locator with
    QUILL_TLS_CERT/QUILL_TLS_KEY, and authentication: user/password (QUILL_AUTH_DICTIONARY on
    a router, QUILL_USER/QUILL_PASSWORD on a peer) or mutual TLS (QUILL_TLS_MTLS) — unless
    QUILL_ALLOW_INSECURE is set.
    """
    if settings.allow_insecure:
        return
    authenticated = bool(settings.auth_dictionary or settings.tls_mtls)
    has_cert = bool(settings.tls_cert and settings.tls_key)
    for endpoint in listen:
        if is_loopback(endpoint):
            continue
        protocol, _host_name = _host(endpoint)
        missing = []
        if protocol not in _TLS_PROTOCOLS or not has_cert:
            missing.append("a tls/ endpoint with QUILL_TLS_CERT and QUILL_TLS_KEY")
        if not authenticated:
            missing.append("QUILL_AUTH_DICTIONARY (or QUILL_TLS_MTLS=true)")
        if missing:
            raise ConfigError(
                f"refusing to listen on {endpoint} (reachable from other hosts) without TLS and "
                f"authentication: set {'; and '.join(missing)}; or QUILL_ALLOW_INSECURE=1"
            )


def entries(
    settings: Settings, *, listen: list[str] | None = None, connect: list[str] | None = None
) -> dict[str, Any]:
    """Every zenoh config entry (`path: value`) of `settings`, raw `zenoh:` overrides last;
    with `settings.acl` on a router, its `access_control` (quill.access). Refuses an insecure
    non-loopback listen (`check_listen`)."""
    out: dict[str, Any] = {
        "mode": settings.mode,
        "scouting/multicast/enabled": False,
        "timestamping/enabled": settings.timestamping,
        "connect/retry": {
            "period_init_ms": 250,
            "period_max_ms": 1000,
            "period_increase_factor": 2,
        },
    }
    connect = settings.connect if connect is None else connect
    listen = settings.listen if listen is None else listen
    if settings.mode == "client" and not connect:
        connect = [DEFAULT_ROUTER_ENDPOINT]
    if settings.mode == "router" and not listen:
        listen = [DEFAULT_ROUTER_ENDPOINT]
    out["connect/endpoints"] = list(connect)
    out["listen/endpoints"] = list(listen) if settings.mode != "client" else []
    out.update(security(settings))
    if settings.acl and settings.mode == "router":
        out["access_control"] = access_control(load_roles(settings.acl_roles))
    out.update(settings.zenoh)
    check_listen(settings, _endpoint_list(out.get("listen/endpoints")))
    return out


def _endpoint_list(value: Any) -> list[str]:
    """Endpoints of a `listen/endpoints` value: a list, one string, or per mode (a dict)."""
    if isinstance(value, str):
        return [value]
    if isinstance(value, dict):
        return [e for v in value.values() for e in _endpoint_list(v)]
    return [str(e) for e in value or []]


def router_entries(settings: Settings) -> dict[str, Any]:
    """The entries of a router for `settings` (`quill.access.router_config` nests them)."""
    return entries(settings.model_copy(update={"mode": "router"}))


def zenoh_config(
    settings: Settings, *, listen: list[str] | None = None, connect: list[str] | None = None
) -> zenoh.Config:
    """The zenoh.Config for `settings`; `listen`/`connect` replace the configured endpoints."""
    config = zenoh.Config()
    for path, value in entries(settings, listen=listen, connect=connect).items():
        _put(config, path, value)
    return config

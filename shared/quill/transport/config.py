"""The zenoh configuration of a quill process: mode, endpoints, TLS and user/password.

Everything comes from `quill.config.Settings`: `mode` ("peer", "client" or "router"),
`listen`/`connect` endpoints, the embedded peer slots (`port_base`, `peer_slots`), the TLS
files (`tls_root_ca`, `tls_cert`, `tls_key`, `tls_mtls`), `user`/`password` (router side
`auth_dictionary`) and raw `zenoh:` overrides, applied last.
"""

from __future__ import annotations

import json
from typing import Any

import zenoh

from quill.config import ConfigError, Settings

__all__ = ["DEFAULT_ROUTER_ENDPOINT", "embedded_endpoints", "zenoh_config"]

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
    for path, value in {**security(settings), **settings.zenoh}.items():
        _put(config, path, value)
    return config

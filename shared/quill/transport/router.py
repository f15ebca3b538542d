"""A Python zenoh router for hosts without zenohd: `run_router(settings)`.

`python -m quill.transport.router` runs one with the process's settings (listening on
`QUILL_LISTEN`, default `tcp/127.0.0.1:7447`); it is ready when its liveliness token
`quill/alive/router` is visible, and stops on SIGINT/SIGTERM. With `QUILL_ACL=true` it
enforces the roles of `quill.access` (identities from `QUILL_ACL_ROLES`); a non-loopback
listen needs TLS and `QUILL_AUTH_DICTIONARY` (see `quill.transport.config.check_listen`).
"""

from __future__ import annotations

import sys

from quill.config import ConfigError, Settings, load_settings
from quill.transport.config import DEFAULT_ROUTER_ENDPOINT
from quill.transport.runner import ServiceRunner

__all__ = ["run_router"]


def run_router(settings: Settings | None = None) -> int:
    """Run a zenoh router in this process until SIGINT/SIGTERM; the exit code (0)."""
    settings = (settings or load_settings()).model_copy(update={"mode": "router"})
    listen = settings.listen or [DEFAULT_ROUTER_ENDPOINT]
    with ServiceRunner("router", settings) as runner:
        print(f"quill router {runner.session.zid()} listening on {', '.join(listen)}", flush=True)
        runner.wait()
    return 0


def main() -> int:
    """`python -m quill.transport.router`: a configuration problem is one line, exit 2."""
    try:
        return run_router()
    except ConfigError as exc:
        print(f"router: {exc.message}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())

"""A Python zenoh router for hosts without zenohd: `run_router(settings)`.

`python -m quill.transport.router` runs one with the process's settings (listening on
`QUILL_LISTEN`, default `tcp/127.0.0.1:7447`); it is ready when its liveliness token
`quill/alive/router` is visible, and stops on SIGINT/SIGTERM.
"""

from __future__ import annotations

import sys

from quill.config import Settings, load_settings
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


if __name__ == "__main__":
    sys.exit(run_router())

"""The tablet gateway process: uvicorn serving the app, the Zenoh bridge, `quill/alive/tablet`.

Ready (liveliness token) once uvicorn listens. SIGINT/SIGTERM stop uvicorn gracefully, then
the bridge closes its session. HTTPS when a certificate is given (required beyond loopback).
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import signal
import threading
from collections.abc import Iterator
from concurrent.futures import ThreadPoolExecutor

import uvicorn
from quill.config import Settings, load_settings

from quill_services.tablet.app import MAX_FRAME_BYTES, build_app
from quill_services.tablet.bridge import Bridge
from quill_services.tablet.options import TabletOptions, resolve

log = logging.getLogger("quill.tablet")
WORKERS = 32  # blocking Zenoh calls in flight (writes wait for the one arm)


class _Server(uvicorn.Server):
    """uvicorn, stopped by SIGINT/SIGTERM with exit status 0 like the other services (uvicorn
    itself re-raises the signal once it has shut down, so the process would die by it)."""

    @contextlib.contextmanager
    def capture_signals(self) -> Iterator[None]:
        if threading.current_thread() is not threading.main_thread():
            yield
            return
        stops = (signal.SIGINT, signal.SIGTERM)
        previous = {s: signal.signal(s, self.handle_exit) for s in stops}
        try:
            yield
        finally:
            for sig, handler in previous.items():
                signal.signal(sig, handler)


def run(options: TabletOptions, settings: Settings | None = None) -> int:
    """Serve until SIGINT/SIGTERM; raises ConfigError (BindRefused) before binding anything."""
    settings = settings or load_settings()
    options = resolve(options, settings)
    bridge = Bridge(settings, height_mm=options.height_mm).open()

    @contextlib.asynccontextmanager
    async def lifespan(_app):
        asyncio.get_running_loop().set_default_executor(
            ThreadPoolExecutor(WORKERS, thread_name_prefix="tablet")
        )
        yield

    app = build_app(bridge, options)
    app.router.lifespan_context = lifespan
    config = uvicorn.Config(
        app,
        host=options.host,
        port=options.port,
        ssl_certfile=str(options.cert) if options.cert else None,
        ssl_keyfile=str(options.key) if options.key else None,
        ws_max_size=MAX_FRAME_BYTES,
        log_level="warning",
        lifespan="on",
    )
    server = _Server(config)
    scheme = "https" if options.cert else "http"

    def announce() -> None:
        while not server.started and not server.should_exit:
            threading.Event().wait(0.02)
        if server.started:
            bridge.ready()
            print(f"tablet: serving {scheme}://{options.host}:{options.port}/", flush=True)

    threading.Thread(target=announce, daemon=True).start()
    try:
        server.run()
    finally:
        bridge.close()
    return 0 if server.started else 1

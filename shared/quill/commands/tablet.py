"""`quill tablet`: the tablet gateway in the foreground (quill_services.tablet).

Loopback by default; any other `--host` needs `--cert`/`--key` (HTTPS) and a `--token`
(or QUILL_TABLET_CERT, QUILL_TABLET_KEY, QUILL_TABLET_TOKEN), else it refuses to start.
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer
from quill_services.tablet.options import DEFAULT_HOST, DEFAULT_PORT, TabletOptions
from quill_services.tablet.service import run

from quill.commands.lazy import command_app
from quill.commands.output import fail, service_logging
from quill.config import ConfigError

app = command_app()


@app.command()
def tablet(
    host: Annotated[
        str, typer.Option("--host", help="address to listen on (beyond loopback: TLS + token)")
    ] = DEFAULT_HOST,
    port: Annotated[int, typer.Option("--port", min=1, max=65535, help="TCP port")] = DEFAULT_PORT,
    cert: Annotated[
        Path | None, typer.Option("--cert", show_default=False, help="PEM certificate (HTTPS)")
    ] = None,
    key: Annotated[
        Path | None, typer.Option("--key", show_default=False, help="PEM private key of --cert")
    ] = None,
    token: Annotated[
        str | None,
        typer.Option(
            "--token", show_default=False, help="token every page and client must present"
        ),
    ] = None,
    recordings: Annotated[
        Path | None,
        typer.Option(
            "--recordings", show_default=False, help="MCAP folder (default QUILL_RECORDINGS_DIR)"
        ),
    ] = None,
    study_dir: Annotated[
        Path | None,
        typer.Option("--study-dir", show_default=False, help="study folder served at /study"),
    ] = None,
) -> int:
    """Serve the tutor page (/), the replay page (/replay) and the WebSocket (/ws) that
    bridges browsers to the running services."""
    service_logging()
    options = TabletOptions(
        host=host,
        port=port,
        cert=cert,
        key=key,
        token=token,
        recordings=recordings,
        study_dir=study_dir,
    )
    try:
        return run(options)
    except (ConfigError, ConnectionError) as exc:
        fail(str(exc))

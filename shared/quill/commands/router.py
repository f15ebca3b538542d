"""`quill router`: a Python zenoh router, for where no zenohd exists."""

from __future__ import annotations

from typing import Annotated

import typer

from quill.commands.lazy import command_app
from quill.config import load_settings
from quill.transport import run_router

app = command_app()


@app.command()
def router(
    listen: Annotated[
        list[str] | None,
        typer.Option(
            "--listen",
            metavar="ENDPOINT",
            show_default=False,
            help="endpoints to listen on, e.g. tcp/0.0.0.0:7447 (default QUILL_LISTEN, else "
            "tcp/127.0.0.1:7447)",
        ),
    ] = None,
) -> int:
    """Run a zenoh router in this process until Ctrl-C / SIGTERM."""
    overrides = {"listen": list(listen)} if listen else {}
    return run_router(load_settings(**overrides))

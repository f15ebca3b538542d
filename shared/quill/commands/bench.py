"""`quill bench NAME`: measure figures; one JSON object per line with --json.

A benchmark module has `run(options: quill.benchmark.BenchOptions) -> Iterable[dict]`; each
row gets `"bench": NAME` in front. The modules are imported only when their benchmark runs.
"""

from __future__ import annotations

import contextlib
import importlib
import json
from typing import Annotated

import typer

from quill.benchmark import BenchOptions
from quill.commands.lazy import command_app
from quill.commands.options import DataOption, JsonOption, QuickOption
from quill.commands.output import emit

BENCHES = {
    "learn": "quill.bench.learn",
    "lognormal": "quill.bench.lognormal",
    "synth": "quill.bench.synth",
    "eval": "quill.bench.eval",
    "services": "quill.bench.services",
    "trust": "quill.bench.trust",
    "words": "quill.bench.words",
    "tablet": "quill.bench.tablet",
    "style": "quill.bench.style",
    "controller": "quill_services.controller.bench",
    "recorder": "quill_services.recorder.bench",
}

app = command_app()


def _name(value: str) -> str:
    if value not in BENCHES:
        raise typer.BadParameter(f"unknown benchmark {value!r}; choose one of {', '.join(BENCHES)}")
    return value


def _quiet_zenoh_log() -> None:
    """zenoh's own log (Rust) goes to stdout: with --json it would break the JSON lines, so
    this process's zenoh sessions log nothing unless RUST_LOG asks for it (service children
    keep their logs: their stdout is not ours)."""
    import zenoh

    with contextlib.suppress(Exception):  # a logger is already installed: keep it
        zenoh.init_log_from_env_or("off")


@app.command()
def bench(
    name: Annotated[
        str,
        typer.Argument(
            metavar="NAME",
            callback=_name,
            autocompletion=lambda: list(BENCHES),
            help=f"which benchmark: {', '.join(BENCHES)}",
        ),
    ],
    as_json: JsonOption = False,
    data: DataOption = None,
    quick: QuickOption = False,
) -> None:
    """Measure figures (speed, accuracy, losses) and print one row per figure."""
    if as_json:
        _quiet_zenoh_log()
    module = importlib.import_module(BENCHES[name])
    options = BenchOptions(
        name=name, data=[str(p) for p in data] if data else None, json=as_json, quick=quick
    )
    for row in module.run(options):
        row = {"bench": name, **row}
        if as_json:
            emit(json.dumps(row))
        else:
            extra = {k: v for k, v in row.items() if k not in ("bench", "metric", "value", "unit")}
            emit(f"{row['metric']:<32} {row['value']!s:>14} {row.get('unit', ''):<6} {extra}")

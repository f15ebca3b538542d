"""`quill synth` and `quill teach`: clients of the running synthesizer and learner."""

from __future__ import annotations

import json
import time
from pathlib import Path
from typing import Annotated, Any, Literal

import typer

from quill.client import QuillClient, RequestError, strokes_of
from quill.commands.lazy import command_app
from quill.commands.options import (
    CountOption,
    DeformOption,
    ForceOption,
    HeightOption,
    OutFileOption,
    SeedOption,
    TimeoutOption,
    deform_text,
    refuse_overwrite,
)
from quill.commands.output import emit, fail, say, warn
from quill.config import load_settings
from quill.errors import QuillError
from quill.messages.demo import Demonstration
from quill.plotting import grid, trajectory_xy

app = command_app()


@app.command()
def synth(
    char: Annotated[
        str, typer.Argument(metavar="CHAR", help="the character to synthesize, e.g. a")
    ],
    count: CountOption = 1,
    seed: SeedOption = None,
    deform: DeformOption = None,
    height_mm: HeightOption = None,
    speed: Annotated[float, typer.Option("--speed", min=0.0, help="> 1 writes faster")] = 1.0,
    fmt: Annotated[
        Literal["json", "png"],
        typer.Option("--format", help="json (to stdout unless --out) or a png picture"),
    ] = "json",
    out: OutFileOption = None,
    timeout: TimeoutOption = 15.0,
    force: ForceOption = False,
    writer: Annotated[
        str | None,
        typer.Option("--writer", metavar="ID", help="in this writer's style (their adapted model)"),
    ] = None,
) -> None:
    """Ask the running synthesizer for letters (JSON strokes, or a picture, default CHAR.png)."""
    target = (out or Path(f"{char}.png")).with_suffix(".png") if fmt == "png" else out
    if target is not None:
        refuse_overwrite(target, force=force)
    try:
        with QuillClient(timeout=timeout) as quill:
            reply = quill.synth(char, deform or [], count, seed, height_mm, speed, writer=writer)
    except (RequestError, ConnectionError) as exc:
        fail(f"{getattr(exc, 'code', 'no_connection')}: {exc}")
    _writer_note(reply)
    if fmt == "json":
        doc = {
            "char": reply.char,
            "model": {"version": reply.model_version, "hash": reply.model_hash},
            "seed": reply.seed,
            **({"writer": reply.writer, "writer_model": reply.writer_model} if writer else {}),
            "deform": [d.model_dump() for d in reply.deform],
            "samples": [
                {"strokes": [{"t": s.t, "x": s.x, "y": s.y} for s in tr.strokes]}
                for tr in reply.trajectories
            ],
        }
        text = json.dumps(doc)
        if target is not None:
            target.write_text(text)
        else:
            emit(text)
        return
    label = f"{char!r} v{reply.model_version}" + (f", {deform_text(deform)}" if deform else "")
    grid([(char, [trajectory_xy(t) for t in reply.trajectories])], target, title=label)
    say(f"wrote {target}")


def load_demonstration(path: Path, char: str, sample: int, writer: str, source: str):
    """A Demonstration from any of the file shapes `quill teach --file` takes."""
    doc: Any = json.loads(path.read_bytes())
    if isinstance(doc, dict) and doc.get("schema") == Demonstration.SCHEMA:
        demo = Demonstration.model_validate(doc)
        if demo.char != char:
            raise ValueError(f"{path} is a demonstration of {demo.char!r}, not {char!r}")
        return demo
    if isinstance(doc, dict) and "samples" in doc:
        samples = doc["samples"]
        if not 0 <= sample < len(samples):
            raise ValueError(f"{path} has {len(samples)} samples; no sample {sample}")
        doc = samples[sample]
    strokes = doc.get("strokes") if isinstance(doc, dict) else doc
    if not isinstance(strokes, list) or not strokes:
        raise ValueError(f"{path}: no strokes found (a list of {{x, y, t}} objects)")
    return Demonstration(
        char=char,
        strokes=strokes_of(strokes),
        writer=writer,
        source=source,
        time_ns=time.time_ns(),
    )


@app.command()
def teach(
    char: Annotated[
        str, typer.Argument(metavar="CHAR", help="the character the demonstration shows")
    ],
    file: Annotated[
        Path,
        typer.Option(
            "--file",
            help="a Demonstration, a Trajectory, `quill sample/synth --format json` output, "
            "or a list of strokes ({x, y[, t]} in mm)",
        ),
    ],
    sample: Annotated[
        int, typer.Option("--sample", min=0, help="which sample of a samples file")
    ] = 0,
    writer: Annotated[str, typer.Option("--writer", help="writer id to file it under")] = (
        "unknown"
    ),
    source: Annotated[str, typer.Option("--source", help="where it came from")] = "file",
    key: Annotated[
        Path | None,
        typer.Option(
            "--key",
            metavar="FILE",
            help="the source's private key to sign it with (default QUILL_DEMO_KEY; "
            "`quill keys --name SOURCE` makes one)",
        ),
    ] = None,
    timeout: TimeoutOption = 15.0,
    adapt: Annotated[
        bool,
        typer.Option(
            "--adapt",
            help="one of --writer's own letters: kept for their style only (not the general "
            "model); from 3 the learner adapts every model to them (`quill synth --writer`)",
        ),
    ] = False,
) -> None:
    """Send a demonstration to the running learner (it retrains that character)."""
    try:
        demo = load_demonstration(file, char, sample, writer, source)
        if adapt:
            demo = Demonstration.model_validate({**demo.model_dump(), "adapt": True})
    except (OSError, ValueError, TypeError) as exc:
        fail(f"cannot read {file}: {exc}")
    try:
        settings = load_settings()
        if key is not None:
            settings = settings.model_copy(update={"demo_key": key})
        with QuillClient(settings, timeout=timeout) as quill:
            ack = quill.send_demo(demo)
    except QuillError as exc:
        fail(f"{exc.code}: {exc.message}")
    except ConnectionError as exc:
        fail(f"no_connection: {exc}")
    emit(json.dumps(ack.to_dict()))


def _writer_note(reply) -> None:
    if reply.writer and not reply.writer_model:
        warn(f"note: {reply.note}")

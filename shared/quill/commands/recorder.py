"""`quill recorder`, `quill recordings list|info|repair`, `quill replay`, `quill export`."""

from __future__ import annotations

import contextlib
import json
from collections.abc import Iterator
from datetime import UTC, datetime
from pathlib import Path
from typing import Annotated, Literal

import typer
from quill_services.recorder.catalog import list_recordings, recording_info
from quill_services.recorder.export import export as export_recording
from quill_services.recorder.repair import RepairError, default_output
from quill_services.recorder.repair import repair as repair_file
from quill_services.recorder.replay import replay as replay_recording
from quill_services.recorder.service import run as run_recorder

from quill import keys
from quill.commands.lazy import command_app
from quill.commands.options import ForceOption, JsonOption, OutFileOption, refuse_overwrite
from quill.commands.output import emit, fail, say, service_logging, warn
from quill.config import load_settings
from quill.messages.recorder import RecorderControl, RecorderStatus
from quill.transport import RequestError, ServiceRunner, request

app = command_app()
recordings = command_app(help="List, inspect and repair MCAP recordings.")
app.add_typer(recordings, name="recordings")

RecordingArg = Annotated[Path, typer.Argument(metavar="FILE", help="an MCAP recording")]


@contextlib.contextmanager
def _file_errors() -> Iterator[None]:
    """A missing, unreadable or damaged recording: one line naming the file."""
    try:
        yield
    except FileNotFoundError as exc:
        fail(f"{exc.filename}: no such file")
    except RepairError as exc:  # not a recording, or damaged: the message names the file
        fail(str(exc), exit_code=1)
    except OSError as exc:
        fail(f"{exc.filename or ''}: {exc.strerror or exc}", exit_code=1)


def _when(ns: int) -> str:
    return datetime.fromtimestamp(ns / 1e9, UTC).strftime("%Y-%m-%d %H:%M:%S") if ns else "-"


@app.command()
def recorder(
    control: Annotated[
        Literal["start", "stop", "rotate", "flush", "status"] | None,
        typer.Option(
            "--control",
            show_default=False,
            help="send this to a running recorder instead of running one",
        ),
    ] = None,
    label: Annotated[
        str, typer.Option("--label", help="session label (with --control start)")
    ] = "",
    timeout: Annotated[
        float, typer.Option("--timeout", min=0.0, help="seconds to wait for a reply")
    ] = 10.0,
) -> int:
    """Run the recorder service in the foreground, or --control a running one."""
    if control is None:
        service_logging()
        return run_recorder()
    with ServiceRunner("recorder-cli", signals=False) as runner:
        try:
            status = request(
                runner.session,
                keys.RECORDER_CONTROL,
                RecorderControl(action=control, label=label),
                RecorderStatus,
                timeout=timeout,
            )
        except RequestError as exc:
            fail(f"{exc.code}: {exc}", exit_code=1)
    emit(json.dumps(status.to_dict(), indent=2))
    return 0


@recordings.command("list")
def list_command(
    folder: Annotated[
        Path | None,
        typer.Argument(
            metavar="DIR", show_default=False, help="folder (default QUILL_RECORDINGS_DIR)"
        ),
    ] = None,
    as_json: JsonOption = False,
) -> None:
    """Recordings in a folder: start, duration, messages, size, and whether each is complete."""
    folder = folder if folder is not None else Path(load_settings().recordings_dir)
    with _file_errors():
        infos, problems = list_recordings(folder)
    for problem in problems:
        warn(f"quill recordings list: {problem}")
    if as_json:
        for info in infos:
            emit(json.dumps(info.to_dict()))
    else:
        if not infos and not problems:
            say(f"no recordings in {folder}")
        for info in infos:
            state = "ok" if info.complete else "INCOMPLETE (repair it)"
            say(
                f"{info.path.name}  {_when(info.start_ns)}  {info.duration_s:9.2f} s  "
                f"{info.messages:9d} msgs  {info.size / 1e6:8.2f} MB  {state}"
            )
    if problems:
        raise typer.Exit(1)


@recordings.command()
def info(file: RecordingArg, as_json: JsonOption = False) -> None:
    """Channels, message counts, duration and schemas of one recording."""
    with _file_errors():
        rec = recording_info(file)
    if as_json:
        emit(json.dumps(rec.to_dict(), indent=2))
        return
    say(f"{rec.path}  ({rec.size} bytes, {'complete' if rec.complete else 'INCOMPLETE'})")
    if rec.problem:
        say(f"  {rec.problem}")
    say(
        f"  session {rec.session_id or '?'}: {rec.messages} messages, "
        f"{rec.duration_s:.3f} s from {_when(rec.start_ns)}"
    )
    for ch in sorted(rec.channels, key=lambda c: c.topic):
        schema = ch.schema or "(no schema)"
        say(f"  {ch.topic:<40} {ch.messages:>8}  {schema}  [{ch.message_encoding}]")
    for name, values in rec.metadata.items():
        say(f"  metadata {name}: {', '.join(sorted(values))}")


@recordings.command()
def repair(
    file: RecordingArg,
    out: Annotated[
        Path | None,
        typer.Option(
            "--out",
            "-o",
            metavar="FILE",
            show_default=False,
            help="output (default FILE.repaired.mcap; refused if it exists, unless --force)",
        ),
    ] = None,
    force: ForceOption = False,
) -> None:
    """Salvage every complete chunk of a truncated recording into a new file."""
    target = out if out is not None else default_output(file)
    if target.resolve() == file.resolve():
        fail(f"--out {target} is the recording itself; give another file")
    refuse_overwrite(target, force=force)
    if force and target.exists():
        target.unlink()
    with _file_errors():
        report = repair_file(file, target)
    say(report.summary())


@app.command()
def replay(
    file: RecordingArg,
    speed: Annotated[
        float, typer.Option("--speed", min=0.0, help="2 = twice as fast; 0 = no waits")
    ] = 1.0,
    topics: Annotated[
        list[str] | None,
        typer.Option(
            "--topics",
            metavar="KEYEXPR",
            show_default=False,
            help="key expressions to replay (default all)",
        ),
    ] = None,
    prefix: Annotated[
        str, typer.Option("--prefix", help="prepended to every key, e.g. replay/")
    ] = "",
) -> None:
    """Republish a recording on the network with its original timing."""
    with _file_errors(), ServiceRunner("replay") as runner:
        report = replay_recording(
            runner.session, file, speed, list(topics) if topics else None, prefix, runner.stopping
        )
    say(
        f"replayed {report.messages} messages in {report.duration_s:.2f} s "
        f"(skipped {report.skipped}, worst lateness {report.max_lag_s * 1000:.1f} ms)"
    )
    if report.truncated:
        fail(f"stopped early: {report.truncated}", exit_code=1)


@app.command()
def export(
    file: RecordingArg,
    fmt: Annotated[Literal["png", "svg"], typer.Option("--format", help="picture format")] = "png",
    out: OutFileOption = None,
    force: ForceOption = False,
) -> None:
    """Draw the letters and the ink of a recording (default FILE.<format>)."""
    target = out if out is not None else file.with_suffix(f".{fmt}")
    refuse_overwrite(target, force=force)
    with _file_errors():
        try:
            written, panels = export_recording(file, fmt, target)
        except ValueError as exc:
            fail(str(exc), exit_code=1)
    say(f"wrote {written} ({panels} panels)")

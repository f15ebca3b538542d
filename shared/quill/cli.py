"""`quill` command line: one entry point; each command lives in a module of `quill.commands`.

The commands are listed in `COMMANDS` with the module that defines them (an `app`, a
`typer.Typer`) and a one-line summary; a module is imported only when its command runs or
shows its help (`quill.commands.lazy`), so `quill --help` stays fast while command modules
import what they need at top level. This app layer (`quill.cli`, `quill.commands.*`,
`quill.bench.*`) is the only code that imports `quill_services`.

Errors: a bad option is one line on stderr and exit 2; a `QuillError` (and a configuration
error) one line and its exit code; anything unexpected one line and exit 70
(`QUILL_TRACEBACK=1` shows the traceback instead). Never a traceback by default.
"""

from __future__ import annotations

import sys
from importlib import metadata
from typing import Annotated

import typer

from quill.commands.lazy import LazyCommand, LazyGroup
from quill.commands.output import CommandError, emit, error, setup_logging
from quill.errors import QuillError

__all__ = ["COMMANDS", "DISTRIBUTION", "app", "main", "version"]

DISTRIBUTION = "quill-handwriting"

_C = "quill.commands."
COMMANDS: dict[str, LazyCommand] = {
    "demo": LazyCommand(
        _C + "demo",
        "the main job: train/load, services up, synthesize, the arm writes, a recording "
        "and a picture",
    ),
    "data": LazyCommand(_C + "data", "inspect or fetch handwriting data"),
    "train": LazyCommand(_C + "learn", "learn one model per character and save snapshots"),
    "sample": LazyCommand(_C + "learn", "synthesize letters or words from a model folder"),
    "layout": LazyCommand(
        _C + "learn", "learn the word layout (baseline, sizes, spacing, joins) from real words"
    ),
    "check": LazyCommand(_C + "style", "judge a letter's stroke count, order and direction"),
    "adapt": LazyCommand(_C + "style", "adapt the models to one writer's style (3+ letters)"),
    "eval": LazyCommand(
        _C + "eval",
        "measure human-likeness: 5-choice judge, C2ST, legibility, diversity, kinematics",
    ),
    "up": LazyCommand(
        _C + "services", "every service as its own process, embedded; Ctrl-C stops all"
    ),
    "learner": LazyCommand(_C + "services", "run the learner service in the foreground"),
    "synthesizer": LazyCommand(_C + "services", "run the synthesizer service in the foreground"),
    "controller": LazyCommand(
        _C + "controller", "run the controller service (simulated Baxter arm)"
    ),
    "recorder": LazyCommand(_C + "recorder", "run the recorder service (or --control it)"),
    "synth": LazyCommand(_C + "clients", "ask the running synthesizer for letters"),
    "teach": LazyCommand(_C + "clients", "send a demonstration to the running learner"),
    "write": LazyCommand(
        _C + "controller",
        "synthesize a letter or word (optionally deformed) and have the arm write it",
    ),
    "write-file": LazyCommand(
        _C + "controller",
        "write a Trajectory JSON with the simulated arm; save the result JSON and pictures",
    ),
    "recordings": LazyCommand(_C + "recorder", "list, inspect and repair MCAP recordings"),
    "replay": LazyCommand(_C + "recorder", "republish a recording with its original timing"),
    "export": LazyCommand(_C + "recorder", "draw the letters and ink of a recording"),
    "router": LazyCommand(_C + "router", "run a zenoh router (where no zenohd exists)"),
    "bench": LazyCommand(_C + "bench", "measure figures; prints JSON lines with --json"),
    "keys": LazyCommand(_C + "keys", "create the learner's snapshot signing key pair"),
    "study": LazyCommand(
        _C + "study", "the paper's Turing-like study: build a questionnaire, analyze the answers"
    ),
    "schema": LazyCommand(
        _C + "schema", "JSON Schemas of every message, the Zenoh keys and an AsyncAPI document"
    ),
    "tablet": LazyCommand(
        _C + "tablet", "run the tablet gateway: tutor and replay pages in the browser"
    ),
    "access": LazyCommand(
        _C + "access", "roles and the router's access control: config, certificates, passwords"
    ),
}


class QuillGroup(LazyGroup):
    """The root group: the commands of `COMMANDS`, imported on first use."""

    lazy = COMMANDS


def version() -> str:
    """The installed version of the `quill-handwriting` distribution."""
    try:
        return metadata.version(DISTRIBUTION)
    except metadata.PackageNotFoundError:
        return "unknown (not installed)"


def _print_version(value: bool) -> None:
    if value:
        emit(f"quill {version()}")
        raise typer.Exit(0)


app = typer.Typer(
    cls=QuillGroup,
    name="quill",
    help="quill: learn handwriting from pen recordings, synthesize letters (optionally "
    "deformed), and have a simulated Baxter arm write them.",
    rich_markup_mode="rich",
    context_settings={"help_option_names": ["-h", "--help"]},
    add_completion=True,
)


@app.callback()
def _root(
    verbose: Annotated[
        int,
        typer.Option(
            "--verbose", "-v", count=True, help="more log output: -v info, -vv debug (on stderr)"
        ),
    ] = 0,
    _version: Annotated[
        bool,
        typer.Option(
            "--version",
            callback=_print_version,
            is_eager=True,
            help=f"print the version of {DISTRIBUTION} and exit",
        ),
    ] = False,
) -> None:
    setup_logging(verbose)


def _command_name(state: dict) -> str:
    return state.get("command") or "quill"


def _is_config_error(exc: Exception) -> bool:
    """A `quill.config.ConfigError` (if quill.config was imported, it can have raised one;
    not importing it here keeps `quill --help` from loading pydantic and yaml)."""
    config = sys.modules.get("quill.config")
    return config is not None and isinstance(exc, config.ConfigError)


def main(argv: list[str] | None = None) -> int:
    """Run one command; its exit status. Errors are one line on stderr (see module doc)."""
    args = list(sys.argv[1:] if argv is None else argv)
    if not args:
        args = ["--help"]
    state: dict = {}
    command = typer.main.get_command(app)
    try:
        rv = command.main(args=args, prog_name="quill", obj=state, standalone_mode=False)
    except typer.Exit as exc:
        return exc.exit_code
    except typer.Abort:
        return 130
    except KeyboardInterrupt:
        return 130
    except CommandError as exc:
        error(_command_name(state), exc.message)
        return exc.exit_code
    except typer.TyperException as exc:  # click's usage errors: a bad option, a missing value
        ctx = getattr(exc, "ctx", None)
        where = ctx.command_path if ctx is not None else _command_name(state)
        hint = f" (see {where} --help)" if ctx is not None else ""
        error(where, f"{exc.format_message()}{hint}")
        return int(getattr(exc, "exit_code", 2) or 2)
    except QuillError as exc:
        error(_command_name(state), str(exc))
        return int(getattr(exc, "exit_code", 1))
    except Exception as exc:
        if _is_config_error(exc):
            error(_command_name(state), str(exc))
            return 2
        from quill.config import env_value  # only here: `quill --help` loads no pydantic

        if env_value("QUILL_TRACEBACK"):
            raise
        error(_command_name(state), f"{type(exc).__name__}: {exc}", kind="internal error")
        return 70
    return int(rv or 0) if isinstance(rv, int | bool | None) else 0


if __name__ == "__main__":
    sys.exit(main())

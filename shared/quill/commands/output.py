"""The one output channel of the `quill` command line.

- `say(text)`: a line for a person, on stdout (rich console: no markup, no highlighting, no
  wrapping, so the words are exactly what was passed);
- `show(renderable)`: a rich table or other renderable, on stdout;
- `emit(text)`: machine-readable output (JSON), written to stdout byte for byte;
- `warn(text)`: a note about something skipped or late, on stderr;
- `working(text)`: a block that says `text ...` on stderr if it still runs after a second
  (imports, data loading), and how long it took, so no command is silent for long at a
  terminal (with stderr not a terminal it says nothing: a failed command's stderr stays one
  line);
- `fail(message)` raises `CommandError`; `quill.cli.main` turns it (and every other
  `QuillError`) into one line on stderr (`error`) and a non-zero exit, never a traceback.

Logging is set up once per run by `setup_logging`: quiet (warnings) by default, `-v` for info,
`-vv` for debug; a service run in the foreground (`quill learner`, ...) logs info by default,
since its log is what it is watched through.
"""

from __future__ import annotations

import contextlib
import logging
import sys
import threading
import time
from collections.abc import Iterator
from functools import cache
from typing import TYPE_CHECKING, Any, NoReturn

from quill.errors import QuillError

if TYPE_CHECKING:
    from rich.console import Console

__all__ = [
    "CommandError",
    "emit",
    "error",
    "fail",
    "say",
    "service_logging",
    "setup_logging",
    "show",
    "warn",
    "working",
]

WORKING_AFTER_S = 1.0

COMMAND_FORMAT = "%(levelname)s %(name)s: %(message)s"
SERVICE_FORMAT = "%(asctime)s %(name)s %(levelname)s %(message)s"


class CommandError(QuillError):
    """A command cannot do what was asked: bad input, missing file, refused overwrite.

    `exit_code` is the process exit status (2: bad input, as argparse and click use;
    1: the work itself failed)."""

    code = "command"

    def __init__(self, message: str, *, exit_code: int = 2, code: str | None = None) -> None:
        super().__init__(message, code=code)
        self.exit_code = exit_code


def fail(message: str, *, exit_code: int = 2) -> NoReturn:
    """Stop the command with one line on stderr (see `CommandError`)."""
    raise CommandError(message, exit_code=exit_code)


@cache
def _console(stderr: bool) -> Console:
    # imported on first output, not with quill.cli: `quill --version` needs no rich
    from rich.console import Console

    # file=None: rich writes to the sys.stdout/sys.stderr of the moment (tests redirect them).
    return Console(stderr=stderr, highlight=False, markup=False, emoji=False, soft_wrap=True)


def say(text: str) -> None:
    """One line (or a few) for a person, on stdout."""
    _console(False).print(text)
    sys.stdout.flush()


def show(renderable: Any) -> None:
    """A rich renderable (a table) on stdout."""
    _console(False).print(renderable, soft_wrap=False)


def emit(text: str) -> None:
    """Machine-readable output on stdout, exactly `text` and a newline."""
    sys.stdout.write(text + "\n")
    sys.stdout.flush()


def error(where: str, message: str, *, kind: str = "error") -> None:
    """The one line a failed command leaves on stderr: `WHERE: error: MESSAGE` (whitespace,
    newlines included, folded to single spaces; at most 500 characters of message)."""
    text = " ".join(str(message).split())[:500]
    sys.stderr.write(f"{where}: {kind}: {text}\n")
    sys.stderr.flush()


def warn(text: str) -> None:
    """A note for a person on stderr (something skipped, a service that exited)."""
    _console(True).print(text)


@contextlib.contextmanager
def working(text: str, after: float = WORKING_AFTER_S) -> Iterator[None]:
    """Run the block; if it is still running after `after` s and stderr is a terminal, say
    `text ...` on stderr, and at its end how long it took (plain lines: no rich import, safe
    in any thread)."""
    if not sys.stderr.isatty():
        yield
        return
    started = time.monotonic()
    said = threading.Event()

    def note() -> None:
        said.set()
        sys.stderr.write(f"{text} ...\n")
        sys.stderr.flush()

    timer = threading.Timer(after, note)
    timer.daemon = True
    timer.start()
    try:
        yield
    finally:
        timer.cancel()
        if said.is_set():
            sys.stderr.write(f"{text}: done in {time.monotonic() - started:.1f} s\n")
            sys.stderr.flush()


_state: dict[str, Any] = {"verbosity": 0, "handler": None}


def setup_logging(verbosity: int = 0, *, service: bool = False) -> None:
    """The root logger's one handler, on stderr: warnings, or info (-v / a service), or
    debug (-vv). Called again, it replaces the handler it installed before."""
    _state["verbosity"] = verbosity
    level = (
        logging.DEBUG
        if verbosity >= 2
        else logging.INFO
        if verbosity == 1 or service
        else logging.WARNING
    )
    root = logging.getLogger()
    if _state["handler"] is not None:
        root.removeHandler(_state["handler"])
    handler = logging.StreamHandler(sys.stderr)
    handler.setFormatter(logging.Formatter(SERVICE_FORMAT if service else COMMAND_FORMAT))
    root.addHandler(handler)
    root.setLevel(level)
    _state["handler"] = handler


def service_logging() -> None:
    """Logging for a service run in the foreground: info unless -vv asked for debug."""
    setup_logging(_state["verbosity"], service=True)

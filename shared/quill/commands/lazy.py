"""The click group behind `quill`: commands imported only when they run or show their help.

`LazyGroup.lazy` maps a command name to the module that defines it and a one-line summary.
`quill --help` lists the summaries without importing any command module; `quill NAME ...`
imports that one module (which may import whatever it needs at top level) and takes the
command `NAME` from the module's `app` (a `typer.Typer`). The summary in the table is the
command's short help everywhere, so the listing and the command cannot drift apart.

List options (`--data A B`) take every value up to the next option, as `nargs="+"` did, as
well as the repeated form (`--data A --data B`); see `spread`.
"""

from __future__ import annotations

import contextlib
import importlib
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from typing import Any, ClassVar

import typer
import typer.main
from typer.core import TyperCommand, TyperGroup

__all__ = ["GREEDY_OPTIONS", "LazyCommand", "LazyGroup", "command_app", "spread"]

# List options that take several values after one flag (`--data A B`), like argparse's "+".
GREEDY_OPTIONS = frozenset(
    {"--data", "--recognizer-data", "--writers", "--services", "--topics", "--listen"}
)


@dataclass(frozen=True)
class LazyCommand:
    """Where command `name` is defined (module with an `app`) and its one-line summary."""

    module: str
    summary: str


def spread(args: Sequence[str], greedy: frozenset[str]) -> list[str]:
    """`--data A B --x` -> `--data A --data B --x` for the options in `greedy`.

    A greedy option keeps taking the words that follow it until the next word that starts
    with "-" (or "--", after which everything is left as it is).
    """
    out: list[str] = []
    want: str | None = None  # greedy option still waiting for its first value
    taking: str | None = None  # greedy option that has a value and takes more
    for i, word in enumerate(args):
        if word == "--":
            out.extend(args[i:])
            break
        if word.startswith("-") and len(word) > 1:
            name = word.split("=", 1)[0]
            want = name if name in greedy and "=" not in word else None
            taking = name if name in greedy and "=" in word else None
            out.append(word)
        elif want is not None:
            out.append(word)
            want, taking = None, want
        elif taking is not None:
            out.extend((taking, word))
        else:
            out.append(word)
    return out


def _greedy_of(command: Any) -> frozenset[str]:
    names: set[str] = set()
    for param in getattr(command, "params", ()):
        if getattr(param, "multiple", False):
            names.update(o for o in getattr(param, "opts", ()) if o in GREEDY_OPTIONS)
    return frozenset(names)


class LazyGroup(TyperGroup):
    """A `TyperGroup` whose commands in `lazy` are imported on first use (see module doc)."""

    lazy: ClassVar[dict[str, LazyCommand]] = {}

    def __init__(self, **kwargs: Any) -> None:
        super().__init__(**kwargs)
        self._summaries_only = False

    @contextlib.contextmanager
    def _listing(self) -> Iterator[None]:
        """While listing commands (help, completion of names): summaries, no imports."""
        before, self._summaries_only = self._summaries_only, True
        try:
            yield
        finally:
            self._summaries_only = before

    def list_commands(self, ctx: typer.Context) -> list[str]:
        return [*self.commands, *(n for n in self.lazy if n not in self.commands)]

    def get_command(self, ctx: typer.Context, cmd_name: str):
        if cmd_name in self.commands:
            return self.commands[cmd_name]
        spec = self.lazy.get(cmd_name)
        if spec is None:
            return None
        if self._summaries_only:
            return TyperCommand(cmd_name, help=spec.summary, short_help=spec.summary)
        from quill.commands.output import working

        with working(f"quill {cmd_name}: loading its libraries (numpy, scipy, scikit-learn)"):
            module = importlib.import_module(spec.module)
        command = typer.main.get_group(module.app).commands[cmd_name]
        command.short_help = spec.summary
        self.commands[cmd_name] = command
        return command

    def resolve_command(self, ctx: typer.Context, args: list[str]):
        name, command, rest = super().resolve_command(ctx, args)
        if command is not None:
            if isinstance(ctx.obj, dict):
                ctx.obj["command"] = f"{ctx.command_path} {name}"
            rest = spread(rest, _greedy_of(command))
        return name, command, rest

    def format_help(self, ctx: typer.Context, formatter: Any) -> None:
        with self._listing():
            super().format_help(ctx, formatter)

    def shell_complete(self, ctx: typer.Context, incomplete: str):
        with self._listing():
            return super().shell_complete(ctx, incomplete)


def command_app(help: str | None = None) -> typer.Typer:
    """The `typer.Typer` a command module (or a command group such as `quill data`) defines
    its commands on: list options spread (`spread`), no completion options of its own."""
    return typer.Typer(
        cls=LazyGroup,
        help=help,
        add_completion=False,
        rich_markup_mode="rich",
        context_settings={"help_option_names": ["-h", "--help"]},
    )

"""Options shared by the `quill` commands, each defined once, with its help text.

A command takes one with a type hint, e.g. `data: DataOption = None`; its default is the
command's own. `--deform KIND=AMOUNT[@TARGET]` is parsed by `parse_deform` everywhere.
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from quill.commands.output import fail
from quill.config import load_settings
from quill.deformities import KINDS, Deformity, LetterDeformity, parse

__all__ = [
    "CharsOption",
    "CountOption",
    "DataOption",
    "DeformOption",
    "ForceOption",
    "HeightOption",
    "JsonOption",
    "ModelOption",
    "JobsOption",
    "NEstimatorsOption",
    "NoKinematicsOption",
    "OutDirOption",
    "OutFileOption",
    "QuickOption",
    "SeedOption",
    "TimeoutOption",
    "WordOption",
    "JoinOption",
    "XHeightOption",
    "LetterDeformOption",
    "parse_letter_deform",
    "model_dir",
    "parse_deform",
    "refuse_overwrite",
]


def parse_deform(text: str) -> Deformity:
    """`slant=0.6` or `proportion=0.5@1` (component 1) -> Deformity; a bad one is a usage error."""
    if isinstance(text, Deformity):
        return text
    try:
        return parse(text)
    except ValueError as exc:
        raise typer.BadParameter(f"{exc} (kinds: {', '.join(KINDS)})") from None


def parse_letter_deform(text: str) -> LetterDeformity:
    """`2:slant=0.6` (letter 2 of the word, from 0) -> LetterDeformity; bad: a usage error."""
    if isinstance(text, LetterDeformity):
        return text
    index, sep, rest = text.partition(":")
    if not sep or not index.strip().isdigit():
        raise typer.BadParameter(f"{text!r}: write INDEX:KIND=AMOUNT, e.g. 2:slant=0.6")
    return LetterDeformity(parse_deform(rest), int(index))


def deform_text(deform: list[Deformity]) -> str:
    """`slant=0.6, proportion=0.5@1`: the deformities as they are written on the command line."""
    return ", ".join(
        f"{d.kind}={d.amount:g}" + (f"@{d.target}" if d.target is not None else "") for d in deform
    )


def model_dir(model: Path | None) -> Path:
    """`--model`, else QUILL_MODEL_DIR (through Settings), else `models`."""
    if model is not None:
        return model
    return Path(load_settings().model_dir)


def refuse_overwrite(*paths: Path, force: bool) -> None:
    """Stop with one line unless `force` or none of `paths` exists (no silent overwrite)."""
    if force:
        return
    for path in paths:
        if Path(path).exists():
            fail(f"{path} exists; pass --force to overwrite it")


DataOption = Annotated[
    list[Path] | None,
    typer.Option(
        "--data",
        metavar="PATH",
        show_default=False,
        help="dataset files or folders (UJI v1/v2, UNIPEN), several after one --data or "
        "--data repeated; default QUILL_DATA",
    ),
]
DeformOption = Annotated[
    list[Deformity] | None,
    typer.Option(
        "--deform",
        metavar="KIND=AMOUNT[@TARGET]",
        parser=parse_deform,
        show_default=False,
        help=f"a named deformity, e.g. slant=0.6 or proportion=0.5@1 (component 1); "
        f"repeatable; kinds: {', '.join(KINDS)}",
    ),
]
ModelOption = Annotated[
    Path | None,
    typer.Option(
        "--model",
        "--models",
        metavar="DIR",
        show_default=False,
        help="model folder written by `quill train` (default QUILL_MODEL_DIR, else models)",
    ),
]
OutFileOption = Annotated[
    Path | None,
    typer.Option(
        "--out",
        "-o",
        metavar="FILE",
        show_default=False,
        help="file to write (refused if it exists, unless --force)",
    ),
]
OutDirOption = Annotated[
    Path,
    typer.Option("--out", "-o", metavar="DIR", help="folder to write into (created if missing)"),
]
ForceOption = Annotated[
    bool, typer.Option("--force", help="overwrite output files that already exist")
]
JsonOption = Annotated[
    bool, typer.Option("--json", help="machine-readable JSON (one object per line for lists)")
]
SeedOption = Annotated[
    int | None, typer.Option("--seed", help="random seed: the same seed gives the same output")
]
CharsOption = Annotated[
    str | None, typer.Option("--chars", show_default=False, help="characters, e.g. abcAB")
]
CountOption = Annotated[
    int, typer.Option("--count", min=1, max=1000, help="how many letters (1 to 1000)")
]
HeightOption = Annotated[
    float | None,
    typer.Option("--height-mm", min=0.0, show_default=False, help="letter height in mm"),
]
JobsOption = Annotated[
    int | None,
    typer.Option(
        "--jobs",
        min=1,
        show_default=False,
        help="training processes, one character each (default: every core; with "
        "--no-kinematics, or 1: this process)",
    ),
]
NEstimatorsOption = Annotated[
    int | None, typer.Option("--n-estimators", min=1, help="trees M of the ensemble")
]
NoKinematicsOption = Annotated[
    bool,
    typer.Option("--no-kinematics", help="skip the sigma-lognormal stage (faster; no deformities)"),
]
QuickOption = Annotated[bool, typer.Option("--quick", help="smaller sizes, for smoke tests")]
WordOption = Annotated[
    str | None,
    typer.Option("--word", show_default=False, help="a word to write instead of one letter"),
]
JoinOption = Annotated[
    bool, typer.Option("--join", help="word: join letters where people do (lognormal strokes)")
]
XHeightOption = Annotated[
    float | None,
    typer.Option("--x-height-mm", min=0.0, show_default=False, help="word: the x-height in mm"),
]
LetterDeformOption = Annotated[
    list[LetterDeformity] | None,
    typer.Option(
        "--deform-letter",
        metavar="INDEX:KIND=AMOUNT",
        parser=parse_letter_deform,
        show_default=False,
        help="word: deform one letter (INDEX from 0), e.g. 2:slant=0.6; repeatable",
    ),
]
TimeoutOption = Annotated[
    float, typer.Option("--timeout", min=0.0, help="seconds to wait for a reply")
]

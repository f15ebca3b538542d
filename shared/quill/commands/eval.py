"""`quill eval`: the human-likeness report (automatic Turing-like test, legibility, diversity)."""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Annotated

import typer

from quill.commands.lazy import command_app
from quill.commands.options import (
    DataOption,
    ForceOption,
    OutDirOption,
    QuickOption,
    SeedOption,
    refuse_overwrite,
)
from quill.commands.output import fail, say, working
from quill.datasets import NoDataError, load_paths, resolve_paths
from quill.evaluation.judge import PANEL
from quill.evaluation.runner import EvalConfig, run
from quill.samples import DataFormatError

app = command_app()


def _load(paths):
    """`load_paths`, saying what it reads when that takes more than a second."""
    where = ", ".join(str(p) for p in paths) if paths else "the configured data"
    with working(f"eval: reading {where}"):
        return load_paths(paths)


def eval_config(
    *,
    seed: int = 0,
    chars: str | None = None,
    quick: bool = False,
    folds: int | None = None,
    jobs: int | None = None,
    judges: str | None = None,
    no_kinematics: bool = False,
    max_per_char: int | None = None,
) -> EvalConfig:
    """An EvalConfig from the command-line options (quick preset first, then overrides)."""
    over: dict = {"seed": seed}
    if chars:
        over["chars"], over["n_chars"] = (None, 0) if chars == "all" else (chars, 0)
    for key, value in (("n_folds", folds), ("n_jobs", jobs)):
        if value is not None:
            over[key] = value
    if judges:
        names = tuple(j.strip() for j in judges.split(",") if j.strip())
        unknown = [j for j in names if j not in PANEL]
        if unknown or not names:
            raise typer.BadParameter(
                f"unknown judge {unknown}; the panel is {', '.join(PANEL)}", param_hint="--judges"
            )
        over["judges"] = names
    if no_kinematics:
        over["kinematics"] = False
    if max_per_char:
        over["max_per_char"] = max_per_char
    return EvalConfig.quick(**over) if quick else EvalConfig(**over)


@app.command("eval")
def eval_command(
    data: DataOption = None,
    chars: Annotated[
        str | None,
        typer.Option(
            "--chars",
            show_default=False,
            help="characters to evaluate, e.g. abcAB, or 'all' letters (default: 20 letters "
            "drawn with --seed, as the paper's test showed 20)",
        ),
    ] = None,
    out: OutDirOption = Path("out/eval"),
    seed: SeedOption = 0,
    quick: QuickOption = False,
    folds: Annotated[
        int | None,
        typer.Option("--folds", min=2, show_default=False, help="writer folds (default 3)"),
    ] = None,
    judges: Annotated[
        str | None,
        typer.Option(
            "--judges",
            show_default=False,
            help="comma-separated judges of the panel (default: boosting,knn,logistic,density; "
            "the headline is the best of them)",
        ),
    ] = None,
    recognizer_data: Annotated[
        list[Path] | None,
        typer.Option(
            "--recognizer-data",
            metavar="PATH",
            show_default=False,
            help="letters of writers the models never see, for the legibility recognizer "
            "(default: the other corpora of QUILL_DATA, e.g. UNIPEN when evaluating UJI)",
        ),
    ] = None,
    jobs: Annotated[
        int | None,
        typer.Option(
            "--jobs",
            min=1,
            show_default=False,
            help="processes for training and judging (default 2)",
        ),
    ] = None,
    no_kinematics: Annotated[
        bool, typer.Option("--no-kinematics", help="evaluate the position-space model only")
    ] = False,
    max_per_char: Annotated[
        int | None,
        typer.Option(
            "--max-per-char", min=1, show_default=False, help="cap instances per character (UNIPEN)"
        ),
    ] = None,
    force: ForceOption = False,
) -> None:
    """Measure human-likeness: the 5-choice judge, C2ST, legibility, diversity and kinematics;
    writes OUT/report.json and OUT/report.html."""
    config = eval_config(
        seed=0 if seed is None else seed,
        chars=chars,
        quick=quick,
        folds=folds,
        jobs=jobs,
        judges=judges,
        no_kinematics=no_kinematics,
        max_per_char=max_per_char,
    )
    refuse_overwrite(out / "report.json", out / "report.html", force=force)
    try:
        paths = resolve_paths(data)
        rec = resolve_paths(recognizer_data) if recognizer_data else None
        ev = run(paths, out, config, progress=sys.stderr.isatty(), load=_load, recognizer_paths=rec)
    except (NoDataError, FileNotFoundError, DataFormatError, ValueError) as exc:
        fail(str(exc))
    h, t = ev.report.headline, ev.report.targets
    for name, value in h.items():
        target = t.get(name)
        mark = ""
        if target and target.met is not None:
            mark = f"  (target {target.target}: {'met' if target.met else 'not met'})"
        say(f"{name:<30} {value:8.3f}{mark}" if value is not None else f"{name:<30} n/a")
    for note in ev.report.notes:
        say(f"note: {note}")
    secs = ev.report.timings_s["total"]
    say(f"wrote {out / 'report.json'} and {out / 'report.html'} in {secs:.0f} s")

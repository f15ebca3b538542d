"""`quill study make` and `quill study analyze`: the paper's Turing-like study (quill.study)."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from quill import model_store
from quill.commands.lazy import command_app
from quill.commands.options import (
    CharsOption,
    DataOption,
    ForceOption,
    JsonOption,
    ModelOption,
    SeedOption,
    model_dir,
    refuse_overwrite,
)
from quill.commands.output import emit, fail, say, warn
from quill.datasets import NoDataError, load_paths
from quill.samples import DataFormatError
from quill.study import KEY_FILE, N_ITEMS, N_REAL, QUESTIONNAIRE_FILE, StudyError, make, save
from quill.study.analysis import analyze
from quill.study.report import write

app = command_app()
study = command_app(help="The paper's Turing-like study: build a questionnaire, analyze answers.")
app.add_typer(study, name="study")


@study.command("make")
def make_command(
    out: Annotated[
        Path,
        typer.Option(
            "--out", "-o", metavar="STUDY_DIR", help="study folder to write (created if missing)"
        ),
    ],
    model: ModelOption = None,
    data: DataOption = None,
    items: Annotated[
        int, typer.Option("--items", min=1, max=200, help="characters in the questionnaire")
    ] = N_ITEMS,
    chars: CharsOption = None,
    held_out: Annotated[
        list[str] | None,
        typer.Option(
            "--held-out",
            metavar="WRITER",
            show_default=False,
            help="writers whose letters may be shown (default: every loaded writer the "
            "model's data fingerprint shows it never trained on)",
        ),
    ] = None,
    seed: SeedOption = 0,
    force: ForceOption = False,
) -> None:
    """Build a questionnaire: per character one synthesized and four unseen writers' letters."""
    folder = model_dir(model)
    if not folder.is_dir():
        fail(f"--model {folder}: no such folder; train one with `quill train`")
    if out.exists() and not out.is_dir():
        fail(f"--out {out}: is a file; give a folder for the study")
    refuse_overwrite(out / QUESTIONNAIRE_FILE, out / KEY_FILE, force=force)
    models, errors = model_store.load_dir(folder)
    for path, why in errors.items():
        warn(f"skipped {path}: {why}")
    if not models:
        fail(f"--model {folder}: no valid model snapshots; train some with `quill train`")
    try:
        res = load_paths(data)
    except (NoDataError, OSError, DataFormatError) as exc:
        fail(str(exc))
    try:
        built = make(
            models,
            res.samples,
            n_items=len(set(chars)) if chars else items,
            n_real=N_REAL,
            chars=chars,
            held_out=held_out,
            seed=0 if seed is None else seed,
            model_dir=str(folder),
        )
    except StudyError as exc:
        fail(str(exc))
    for note in built.notes:
        warn(note)
    try:
        q, k = save(built, out)
    except OSError as exc:
        fail(f"--out {out}: cannot write the study ({exc.strerror or exc})")
    key = built.key
    say(
        f"study {key.study_id}: {len(key.items)} characters "
        f"({''.join(it.char for it in key.items)}), {N_REAL + 1} samples each; real letters "
        f"of {', '.join(key.held_out_writers)} (held out: {key.held_out_check}) -> {q}"
    )
    say(f"answer key (never served to the page): {k}")


@study.command("analyze")
def analyze_command(
    study_dir: Annotated[
        Path, typer.Argument(metavar="STUDY_DIR", help="study folder of `quill study make`")
    ],
    out: Annotated[
        Path | None,
        typer.Option(
            "--out",
            "-o",
            metavar="FILE",
            show_default=False,
            help="HTML report to write (default STUDY_DIR/report.html; its .json beside it)",
        ),
    ] = None,
    json_out: JsonOption = False,
    force: ForceOption = False,
) -> None:
    """The paper's analysis of the answers: accuracy, H1 (TOST), H2, Pearson's r, per character."""
    if not study_dir.is_dir():
        fail(f"{study_dir}: no such study folder; build one with `quill study make`")
    target = out or study_dir / "report.html"
    refuse_overwrite(target, target.with_suffix(".json"), force=force)
    try:
        result = analyze(study_dir)
    except StudyError as exc:
        fail(str(exc))
    try:
        path = write(result, target)
    except OSError as exc:
        fail(f"--out {target}: cannot write the report ({exc.strerror or exc})")
    if json_out:
        emit(result.model_dump_json())
        return
    a, t, c = result.accuracy, result.tost, result.confidence

    def f(v: float | None, d: int = 3) -> str:
        return "–" if v is None else f"{v:.{d}f}"

    say(
        f"{result.n_participants} participants answered all {result.n_items} characters "
        f"({result.n_incomplete} incomplete)"
    )
    ci = f"[{a.ci95.low:.3f}, {a.ci95.high:.3f}]" if a.ci95 else "–"
    say(f"accuracy {f(a.mean)} ± {f(a.sd)} (95 % CI {ci}); chance {t.chance:g}")
    say(
        f"H1 equivalence (delta {t.delta:g}): t1 {f(t.stat_upper, 2)}, t2 {f(t.stat_lower, 2)}, "
        f"equivalent: {t.equivalent}"
    )
    say(f"H2 confidence {f(c.mean, 2)} ± {f(c.sd, 2)}: t {f(c.t, 2)}, p {f(c.p, 4)}")
    r = result.correlation
    say(f"Pearson r(accuracy, confidence) {f(r.r)} (p {f(r.p)})")
    for note in result.notes:
        warn(note)
    say(f"report: {path}")

"""`quill train`, `quill layout` (the word layout) and `quill sample` (letters or words)."""

from __future__ import annotations

import json
import time
from pathlib import Path
from typing import Annotated, Literal

import numpy as np
import typer

from quill import model_store, train_store
from quill.commands.lazy import command_app
from quill.commands.options import (
    CharsOption,
    CountOption,
    DataOption,
    DeformOption,
    ForceOption,
    HeightOption,
    JobsOption,
    JoinOption,
    LetterDeformOption,
    ModelOption,
    NEstimatorsOption,
    NoKinematicsOption,
    OutFileOption,
    SeedOption,
    WordOption,
    XHeightOption,
    deform_text,
    model_dir,
    refuse_overwrite,
)
from quill.commands.output import emit, fail, say, warn, working
from quill.deformities import KINDS, Deformity, LetterDeformity, normalize
from quill.samples import DataFormatError
from quill.synthesis import draw, synthesize
from quill.word_layout import LayoutError, WordLayout, load_layout
from quill.word_synthesis import MAX_WORD_LETTERS, WordError, WordResult, synthesize_word

# `quill sample` loads a snapshot and draws: the training stack (scikit-learn, the datasets)
# and matplotlib are imported by the code that needs them, not by every command of this module.

app = command_app()


def _where(data: list[Path] | None) -> str:
    return ", ".join(str(p) for p in data) if data else "the configured data (QUILL_DATA)"


@app.command("train")
def train_command(
    out: Annotated[
        Path,
        typer.Option("--out", "-o", metavar="DIR", help="model folder to write the snapshots into"),
    ],
    data: DataOption = None,
    chars: CharsOption = None,
    writers: Annotated[
        list[str] | None,
        typer.Option(
            "--writers",
            metavar="ID",
            show_default=False,
            help="writer ids to train on (default all)",
        ),
    ] = None,
    estimator: Annotated[
        Literal["ensemble", "single", "gmm", "maxent"],
        typer.Option(
            "--estimator",
            help="leaf density: ensemble IOC, one tree, a GMM, or one MaxEnt quadratic cost",
        ),
    ] = "ensemble",
    splitter: Annotated[
        Literal["random", "entropy"],
        typer.Option("--splitter", help="how the trees split the demonstrations"),
    ] = "random",
    n_estimators: NEstimatorsOption = 30,
    max_depth: Annotated[int, typer.Option("--max-depth", min=1, help="depth of each tree")] = 3,
    seed: SeedOption = 0,
    no_kinematics: NoKinematicsOption = False,
    jobs: JobsOption = None,
    force: ForceOption = False,
) -> None:
    """Learn one model per character (all in the data unless --chars) and save snapshots."""
    from quill.datasets import NoDataError, load_paths
    from quill.training import select, start_workers, train

    if out.exists() and not out.is_dir():
        fail(f"--out {out}: is a file; give a folder for the model snapshots")
    # position-space fits take milliseconds: shipping them to workers costs more than they do
    n_jobs = jobs or (None if not no_kinematics else 1)
    if n_jobs != 1:
        start_workers(n_jobs)  # they start while the data is read
    try:
        with working(f"train: reading {_where(data)}"):
            res = load_paths(data)
    except (NoDataError, OSError, DataFormatError) as exc:
        fail(str(exc))
    samples = select(res.samples, chars, writers)
    if not samples:
        fail("no samples match --chars/--writers; see `quill data stats`")
    refuse_overwrite(
        *(out / model_store.snapshot_name(c) for c in sorted({s.char for s in samples})),
        force=force,
    )
    params = {
        "estimator": estimator,
        "splitter": splitter,
        "n_estimators": n_estimators,
        "max_depth": max_depth,
        "random_state": seed,
        "kinematics": not no_kinematics,
    }
    t0 = time.perf_counter()
    # every loaded letter of these writers teaches the legibility guard (quill.guard)
    result = train(
        samples, params, reader_samples=select(res.samples, None, writers), n_jobs=n_jobs
    )
    try:
        for char, payload in result.snapshots.items():
            train_store.save(out, char, result.training[char])  # the letters stay here
            model_store.save(out, payload, char)
    except OSError as exc:
        fail(f"--out {out}: cannot write the snapshots ({exc.strerror or exc})")
    dt = time.perf_counter() - t0
    say(
        f"trained {len(result.snapshots)} characters from {len(samples)} samples in {dt:.1f} s "
        f"-> {out}"
    )
    for char, why in result.failed.items():
        warn(f"  skipped {char!r}: {why}")
    if result.guard:
        say(f"legibility guard: {result.guard.summary()}")
    if not result.snapshots:
        raise typer.Exit(1)


@app.command("layout")
def layout_command(
    out: Annotated[
        Path,
        typer.Option("--out", "-o", metavar="DIR", help="model folder to write the layout into"),
    ],
    words: Annotated[
        Path | None,
        typer.Option(
            "--words",
            metavar="DIR",
            show_default=False,
            help="UNIPEN words tree (data/, include/); default: words/unipen beside QUILL_DATA",
        ),
    ] = None,
    max_words: Annotated[
        int, typer.Option("--max-words", min=50, help="words to learn from (a seeded choice)")
    ] = 8000,
    force: ForceOption = False,
) -> None:
    """Learn the word layout (baseline, x-height, letter sizes, spacing, joins) from real
    words and save it beside the snapshots (words-layout.json)."""
    from quill.datasets.unipen_words import default_words_root, load_unipen_words
    from quill.word_layout import fit_layout, layout_path, save_layout

    root = words or default_words_root()
    refuse_overwrite(layout_path(out), force=force)
    t0 = time.perf_counter()
    try:
        res = load_unipen_words(root)
        say(f"loaded {len(res.samples)} words from {root}; learning the layout ...")
        layout = fit_layout(res.samples, max_words=max_words)
        path = save_layout(layout, out)
    except (OSError, LayoutError) as exc:
        fail(str(exc))
    say(
        f"word layout from {layout.n_words} words in {time.perf_counter() - t0:.1f} s -> "
        f"{path} (gap {layout.gap:.2f} x-heights, {len(layout.letters)} letters measured)"
    )


def load_word(folder: Path, word: str) -> tuple[dict, WordLayout]:
    """The models of a word's letters and the folder's word layout; one line saying how to
    get whatever is missing."""
    if not 1 <= len(word) <= MAX_WORD_LETTERS or not word.isalpha():
        fail(f"--word {word!r}: give 1 to {MAX_WORD_LETTERS} letters")
    if not folder.is_dir():
        fail(f"--model {folder}: no such folder; train one with `quill train`")
    missing = sorted({c for c in word if not (folder / model_store.snapshot_name(c)).exists()})
    if missing:
        m = "".join(missing)
        fail(
            f"no model of {', '.join(map(repr, missing))} in {folder} for {word!r}; train "
            f"them with `quill train --chars {m} --out {folder}`"
        )
    try:
        layout = load_layout(folder)
        models = {c: load_model(folder, c).model for c in set(word)}
    except LayoutError as exc:
        fail(str(exc))
    return models, layout


def word_or_fail(
    models: dict, layout: WordLayout, word: str, seed, deform, x_height_mm, join: bool
) -> WordResult:
    """synthesize_word, with a bad request as one line."""
    try:
        return synthesize_word(models, layout, word, seed, deform, x_height_mm, join=join)
    except (WordError, ValueError) as exc:
        fail(str(exc))


def load_model(folder: Path, char: str) -> model_store.LoadedModel:
    """The snapshot of `char` in `folder`; a CommandError saying how to get it if missing."""
    try:
        path = folder / model_store.snapshot_name(char)
    except ValueError as exc:  # not one character
        fail(str(exc))
    if not folder.is_dir():
        fail(f"--model {folder}: no such folder; train one with `quill train`")
    old = folder / model_store.old_snapshot_name(char)
    if not path.exists() and old.exists():
        path = old  # refused with the message that says how to retrain it
    if not path.exists():
        have, _ = model_store.load_dir(folder)
        fail(
            f"no model for {char!r} in {folder} (has: {''.join(sorted(have)) or 'none'}); "
            f"train it with `quill train --chars {char} --out {folder}`"
        )
    try:
        return model_store.load_file(path)
    except (OSError, ValueError) as exc:  # SnapshotError is a ValueError
        fail(str(exc))


@app.command()
def sample(
    char: Annotated[
        str | None,
        typer.Option("--char", show_default=False, help="the character to synthesize, e.g. a"),
    ] = None,
    word: WordOption = None,
    join: JoinOption = False,
    x_height_mm: XHeightOption = None,
    deform_letter: LetterDeformOption = None,
    model: ModelOption = None,
    count: CountOption = 1,
    seed: SeedOption = None,
    deform: DeformOption = None,
    height_mm: HeightOption = None,
    overlay: Annotated[
        bool,
        typer.Option(
            "--overlay", help="png/svg: add the speed profile and the fitted lognormal components"
        ),
    ] = False,
    sweep: Annotated[
        bool,
        typer.Option(
            "--sweep", help="png/svg: one row per deformity kind, from natural to strongly deformed"
        ),
    ] = False,
    fmt: Annotated[
        Literal["json", "png", "svg"],
        typer.Option("--format", help="json (to stdout unless --out) or a picture"),
    ] = "json",
    out: OutFileOption = None,
    force: ForceOption = False,
    writer: Annotated[
        str | None,
        typer.Option(
            "--writer",
            metavar="ID",
            help="in this writer's style: their adapted models in MODEL/writers/ID (the "
            "learner's, or `quill adapt --out MODEL/writers/ID`); general ones where none",
        ),
    ] = None,
) -> None:
    """Synthesize letters (--char) or words (--word) from a model folder: JSON strokes or a
    picture (default CHAR.FORMAT or WORD.FORMAT)."""
    try:
        deformities = normalize(deform or [])
    except ValueError as exc:
        fail(str(exc))
    if (char is None) == (word is None):
        fail("give --char CHAR or --word WORD (one of them)")
    if word is not None:
        every = [LetterDeformity(d) for d in deformities] + list(deform_letter or [])
        models, layout = load_word(model_dir(model), word)
        if writer is not None:
            mine = {c: _writer_model(model_dir(model), writer, c) for c in models}
            models.update({c: lm.model for c, lm in mine.items() if lm is not None})
        _sample_words(models, layout, word, count, seed, every, x_height_mm, join, fmt, out, force)
        return
    if deform_letter:
        fail("--deform-letter goes with --word")
    lm = load_model(model_dir(model), char)
    if writer is not None:
        lm = _writer_model(model_dir(model), writer, char) or lm
    if fmt == "json":
        _sample_json(lm, char, count, seed, deformities, height_mm, out, force)
    else:
        target = (out or Path(f"{char}.{fmt}")).with_suffix(f".{fmt}")
        refuse_overwrite(target, force=force)
        _sample_picture(lm, char, count, seed, deformities, height_mm, sweep, overlay, target)
        say(f"wrote {target}")


def _writer_model(folder: Path, writer: str, char: str) -> model_store.LoadedModel | None:
    """`writer`'s adapted model of `char` in `folder/writers/<id>` (write in my style), or
    None with a note that the general model draws it."""
    from quill import keys

    try:
        mine = folder / "writers" / keys.writer_segment(writer)
    except keys.KeyExprError as exc:
        fail(f"--writer: {exc.message}")
    if not (mine / model_store.snapshot_name(char)).exists():
        warn(f"note: no adapted model of {char!r} for writer {writer!r} in {mine}: general model")
        return None
    return load_model(mine, char)


def _sample_words(models, layout, word, count, seed, deform, x_height_mm, join, fmt, out, force):
    """`count` words as JSON (the word's strokes, and each letter alone) or a picture."""
    rng = np.random.default_rng(seed)
    seeds = [seed] if count == 1 else rng.integers(0, 2**62, size=count).tolist()
    results = [word_or_fail(models, layout, word, s, deform, x_height_mm, join) for s in seeds]
    if fmt != "json":
        from quill.plotting import grid, trajectory_xy

        target = (out or Path(f"{word}.{fmt}")).with_suffix(f".{fmt}")
        refuse_overwrite(target, force=force)
        grid([(word, [trajectory_xy(r.word) for r in results])], target, title=f"{word!r}")
        say(f"wrote {target}")
        return
    if out is not None:
        refuse_overwrite(out, force=force)

    def strokes(tr):
        return [{"t": s.t, "x": s.x, "y": s.y} for s in tr.strokes]

    doc = {
        "word": word,
        "char": word,
        "deform": [
            {"index": d.index, "kind": d.deformity.kind, "amount": d.deformity.amount}
            for d in deform
        ],
        "samples": [
            {
                "strokes": strokes(r.word),
                "joined": r.joined,
                "baseline_mm": r.baseline_mm,
                "x_height_mm": r.x_height_mm,
                "letters": [{"char": t.char, "strokes": strokes(t)} for t in r.letters()],
            }
            for r in results
        ],
    }
    text = json.dumps(doc)
    if out is not None:
        out.write_text(text)
    else:
        emit(text)


def _sample_json(lm, char, count, seed, deform, height_mm, out, force) -> None:
    if out is not None:
        refuse_overwrite(out, force=force)
    try:
        trajs = synthesize(lm.model, count, seed, deform, height_mm)
    except ValueError as exc:
        fail(str(exc))
    doc = {
        "char": char,
        "model": {
            "version": lm.snapshot.version,
            "hash": lm.snapshot.hash,
            "n_train": lm.snapshot.n_train,
            "params": lm.snapshot.params,
        },
        "deform": [{"kind": d.kind, "amount": d.amount, "target": d.target} for d in deform],
        "samples": [
            {"strokes": [{"t": s.t, "x": s.x, "y": s.y} for s in tr.strokes]} for tr in trajs
        ],
    }
    text = json.dumps(doc)
    if out is not None:
        out.write_text(text)
    else:
        emit(text)


def _sample_picture(lm, char, count, seed, deform, height_mm, sweep, overlay, out: Path) -> None:
    from quill.plotting import grid, speed_overlay, trajectory_xy

    model, label = lm.model, f"{char!r} v{lm.snapshot.version}"
    try:
        if sweep:
            amounts = (0.0, 0.25, 0.5, 0.75, 1.0)
            rows = [
                (
                    k,
                    [
                        trajectory_xy(synthesize(model, 1, seed or 0, [Deformity(k, a)])[0])
                        for a in amounts
                    ],
                )
                for k in KINDS
            ]
            grid(rows, out, title=f"{label}: deformity amounts 0 to 1, left to right")
        elif overlay:
            draws = draw(model, count, seed, deform)
            speed_overlay([(d.strokes, d.params, d.durations) for d in draws], out, title=label)
        else:
            trajs = synthesize(model, count, seed, deform, height_mm)
            grid(
                [(char, [trajectory_xy(t) for t in trajs])],
                out,
                title=f"{count} samples of {label}"
                + (f", {deform_text(deform)}" if deform else ""),
            )
    except ValueError as exc:
        fail(str(exc))

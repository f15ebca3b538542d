"""`quill train` and `quill sample`."""

from __future__ import annotations

import json
import time
from pathlib import Path
from typing import Annotated, Literal

import typer

from quill import model_store
from quill.commands.lazy import command_app
from quill.commands.options import (
    CharsOption,
    CountOption,
    DataOption,
    DeformOption,
    ForceOption,
    HeightOption,
    JobsOption,
    ModelOption,
    NEstimatorsOption,
    NoKinematicsOption,
    OutFileOption,
    SeedOption,
    deform_text,
    model_dir,
    refuse_overwrite,
)
from quill.commands.output import emit, fail, say, warn
from quill.datasets import NoDataError, load_paths
from quill.deformities import KINDS, Deformity, normalize
from quill.plotting import grid, speed_overlay, trajectory_xy
from quill.samples import DataFormatError
from quill.synthesis import draw, synthesize
from quill.training import select, train

app = command_app()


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
    if out.exists() and not out.is_dir():
        fail(f"--out {out}: is a file; give a folder for the model snapshots")
    try:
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
    # position-space fits take milliseconds: shipping them to workers costs more than they do
    n_jobs = jobs or (None if params["kinematics"] else 1)
    result = train(
        samples, params, reader_samples=select(res.samples, None, writers), n_jobs=n_jobs
    )
    try:
        for char, payload in result.snapshots.items():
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


def load_model(folder: Path, char: str) -> model_store.LoadedModel:
    """The snapshot of `char` in `folder`; a CommandError saying how to get it if missing."""
    try:
        path = folder / model_store.snapshot_name(char)
    except ValueError as exc:  # not one character
        fail(str(exc))
    if not folder.is_dir():
        fail(f"--model {folder}: no such folder; train one with `quill train`")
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
    char: Annotated[str, typer.Option("--char", help="the character to synthesize, e.g. a")],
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
) -> None:
    """Synthesize letters from a model folder: JSON strokes or a picture (default CHAR.FORMAT)."""
    try:
        deformities = normalize(deform or [])
    except ValueError as exc:
        fail(str(exc))
    lm = load_model(model_dir(model), char)
    if fmt == "json":
        _sample_json(lm, char, count, seed, deformities, height_mm, out, force)
    else:
        target = (out or Path(f"{char}.{fmt}")).with_suffix(f".{fmt}")
        refuse_overwrite(target, force=force)
        _sample_picture(lm, char, count, seed, deformities, height_mm, sweep, overlay, target)
        say(f"wrote {target}")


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

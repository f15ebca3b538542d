"""`quill check CHAR --file strokes.json` and `quill adapt --writer ID`: order, a writer's style."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Annotated

import typer

from quill.commands.lazy import command_app
from quill.commands.options import (
    CharsOption,
    DataOption,
    ForceOption,
    JsonOption,
    ModelOption,
    model_dir,
    refuse_overwrite,
)
from quill.commands.output import emit, fail, say, warn

app = command_app()


def _letters(path: Path, char: str) -> list:
    """The letters of a strokes file: a Trajectory JSON, or the `quill sample` JSON."""
    from pydantic import ValidationError

    from quill.messages.trajectory import Trajectory

    try:
        doc = json.loads(path.read_text())
    except OSError as exc:
        fail(f"--file {path}: cannot read it ({exc.strerror or exc})")
    except json.JSONDecodeError as exc:
        fail(f"--file {path}: not JSON ({exc.msg} at line {exc.lineno})")
    items = doc.get("samples", [doc]) if isinstance(doc, dict) else None
    if not items:
        fail(f"--file {path}: expected {{'strokes': [{{'x','y','t'}}]}} or `quill sample` JSON")
    try:
        return [Trajectory.model_validate({**it, "char": char}) for it in items]
    except (ValidationError, TypeError) as exc:
        fail(f"--file {path}: not a letter's strokes ({str(exc).splitlines()[0]})")


@app.command()
def check(
    char: Annotated[str, typer.Argument(help="the letter the strokes are meant to be, e.g. a")],
    file: Annotated[
        Path,
        typer.Option(
            "--file",
            "-f",
            metavar="FILE",
            help="the letter's strokes in writing order: {'strokes': [{'x','y','t'}]} in mm, "
            "y up (or `quill sample` JSON)",
        ),
    ],
    model: ModelOption = None,
    as_json: JsonOption = False,
) -> None:
    """Judge stroke count, order and direction against how people write CHAR; say where the
    letter started and the most likely intended way, with a score."""
    from quill.commands.learn import load_model
    from quill.preprocessing import prepare
    from quill.stroke_order import check_orders
    from quill.wire import order_check_reply, sample_of

    letters = _letters(file, char)
    lm = load_model(model_dir(model), char)
    prepared = [prepare(sample_of(tr)) for tr in letters]
    if any(p is None for p in prepared):
        fail(f"--file {file}: a stroke has fewer than 8 points; give every stroke its points")
    for check_ in check_orders(lm.model, prepared):
        reply = order_check_reply(check_, lm.snapshot.version)
        if as_json:
            emit(reply.model_dump_json())
        else:
            verdict = "ok" if reply.ok else "check"
            say(f"{verdict}: {reply.message} (score {reply.score:.2f})")


@app.command()
def adapt(
    writer: Annotated[str, typer.Option("--writer", metavar="ID", help="the writer to adapt to")],
    out: Annotated[
        Path,
        typer.Option("--out", "-o", metavar="DIR", help="folder for the writer's models"),
    ],
    data: DataOption = None,
    model: ModelOption = None,
    chars: CharsOption = None,
    max_letters: Annotated[
        int,
        typer.Option("--max-letters", min=3, help="use at most this many of the writer's letters"),
    ] = 10,
    seed: Annotated[int, typer.Option("--seed", help="which of the writer's letters are used")] = 0,
    force: ForceOption = False,
) -> None:
    """Adapt every model of --model to one writer's letters in --data (3 or more, any
    characters) and save the writer's models in --out."""
    import numpy as np

    from quill import model_store, train_store
    from quill.adaptation import AdaptError, adapt_models
    from quill.datasets import NoDataError, load_paths
    from quill.preprocessing import prepare_all
    from quill.samples import DataFormatError
    from quill.snapshot import SnapshotError
    from quill.training import DEFAULT_PARAMS

    src = model_dir(model)
    if not src.is_dir():
        fail(f"--model {src}: no such folder; train one with `quill train`")
    loaded, errors = model_store.load_dir(src)
    for path, why in errors.items():
        warn(f"  skipped {path}: {why}")
    if chars:
        loaded = {c: lm for c, lm in loaded.items() if c in chars}
    if not loaded:
        fail(f"--model {src}: no models to adapt")
    try:
        res = load_paths(data)
    except (NoDataError, OSError, DataFormatError) as exc:
        fail(str(exc))
    mine = [s for s in res.samples if s.writer == writer and s.char in loaded]
    if not mine:
        known = sorted({s.writer for s in res.samples})
        fail(
            f"no letters of writer {writer!r} for these models; writers: "
            + ", ".join(known[:12])
            + (" ..." if len(known) > 12 else "")
        )
    rng = np.random.default_rng(seed)
    mine = [mine[i] for i in np.sort(rng.permutation(len(mine))[:max_letters])]
    letters, _ = prepare_all(mine)
    refuse_overwrite(*(out / model_store.snapshot_name(c) for c in loaded), force=force)
    full = {}  # adaptation refits the population's letters: the full fit, not the snapshot
    for c in loaded:
        try:
            full[c] = train_store.load(src, c).model
        except SnapshotError as exc:
            warn(f"  {c!r} stays general: {exc}")
    if not full:
        fail(f"--model {src}: no training store to adapt from (`quill train --out DIR` writes one)")
    try:
        adapted, style = adapt_models(full, letters, writer)
    except AdaptError as exc:
        fail(exc.message)
    for c, m in adapted.items():
        params = {**DEFAULT_PARAMS, **loaded[c].snapshot.params, "writer": writer}
        payload = model_store.to_bytes(m, loaded[c].snapshot.version, params, [])
        model_store.save(out, payload, c)
    W = style.map
    say(
        f"adapted {len(adapted)} models to writer {writer!r} from {style.n_letters} letters "
        f"({''.join(sorted({p.char for p in letters}))}) -> {out}"
    )
    say(
        f"style map [[{W[0, 0]:.2f} {W[0, 1]:.2f}] [{W[1, 0]:.2f} {W[1, 1]:.2f}]], "
        f"size x{style.size:.2f}"
    )

"""`quill controller` (the service), `quill write-file TRAJ.json` and `quill write CHAR` (or
`quill write --word WORD`)."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Annotated, Literal

import typer
from quill_services.controller.pen_plane import PlaneUnreachable
from quill_services.controller.plots import save_plots
from quill_services.controller.service import run as run_controller
from quill_services.controller.writer import Writer

from quill import model_store
from quill.commands.lazy import command_app
from quill.commands.learn import load_word, word_or_fail
from quill.commands.options import (
    DeformOption,
    ForceOption,
    HeightOption,
    JoinOption,
    LetterDeformOption,
    ModelOption,
    OutDirOption,
    SeedOption,
    WordOption,
    model_dir,
    refuse_overwrite,
)
from quill.commands.output import emit, fail, service_logging
from quill.deformities import LetterDeformity
from quill.messages.base import MessageError
from quill.messages.controller import Placement, WriteRequest
from quill.messages.trajectory import Trajectory
from quill.snapshot import SnapshotError
from quill.synthesis import synthesize

app = command_app()

Stiffness = Annotated[
    Literal["learned", "fixed"],
    typer.Option(
        "--stiffness", help="learned (from the demonstrations' variance) or fixed impedance"
    ),
]
PenForce = Annotated[
    float, typer.Option("--pen-force", min=0.0, help="target pen force on the sheet, N")
]
XOption = Annotated[float, typer.Option("--x-mm", help="letter origin on the sheet, mm")]
YOption = Annotated[float, typer.Option("--y-mm", help="letter origin on the sheet, mm")]
CONTROLLER_OUT = Path("controller-out")


@app.command()
def controller(
    realtime: Annotated[
        bool,
        typer.Option(
            "--realtime", help="pace the simulation to the wall clock (default: as fast as it runs)"
        ),
    ] = False,
) -> int:
    """Run the controller service (simulated Baxter arm) in the foreground."""
    service_logging()
    try:
        return run_controller(realtime=realtime)
    except PlaneUnreachable as exc:
        fail(f"controller: {exc}")


def load_trajectory(path: Path, sample: int = 0) -> Trajectory:
    """A Trajectory from a Trajectory JSON, or sample N of `quill sample --format json` output."""
    raw = path.read_bytes()
    try:
        doc = json.loads(raw)
    except json.JSONDecodeError as exc:
        raise MessageError("bad_json", f"{path}: not JSON ({exc})") from None
    if isinstance(doc, dict) and "samples" in doc:
        samples = doc["samples"]
        if not 0 <= sample < len(samples):
            raise MessageError("invalid", f"{path} has {len(samples)} samples; no sample {sample}")
        body = {"char": doc.get("char", ""), "strokes": samples[sample].get("strokes")}
        return Trajectory.from_json(json.dumps(body))
    return Trajectory.from_json(raw)


@app.command("write-file")
def write_file(
    trajectory: Annotated[
        Path,
        typer.Argument(
            metavar="TRAJ.json", help="a Trajectory, or the output of `quill sample --format json`"
        ),
    ],
    sample: Annotated[
        int, typer.Option("--sample", min=0, help="which sample of a `quill sample` file")
    ] = 0,
    stiffness: Stiffness = "learned",
    pen_force: PenForce = 2.0,
    x_mm: XOption = 80.0,
    y_mm: YOption = 50.0,
    height_mm: HeightOption = None,
    scale: Annotated[float, typer.Option("--scale", help="paper mm per trajectory mm")] = 1.0,
    time_scale: Annotated[
        float, typer.Option("--time-scale", min=0.0, help="> 1 writes more slowly")
    ] = 1.0,
    out: OutDirOption = CONTROLLER_OUT,
    force: ForceOption = False,
) -> None:
    """Write a Trajectory JSON with the simulated arm; save the result JSON and pictures in OUT;
    print a one-line JSON summary."""
    try:
        traj = load_trajectory(trajectory, sample)
        req = WriteRequest(
            request_id=trajectory.stem,
            trajectory=traj,
            stiffness=stiffness,
            target_force_n=pen_force,
            time_scale=time_scale,
            placement=Placement(x_mm=x_mm, y_mm=y_mm, scale=scale, height_mm=height_mm),
        )
    except (OSError, MessageError, ValueError) as exc:
        fail(str(exc))
    _write_and_report(req, trajectory.stem, out, force)


WORD_X_HEIGHT_MM = 12.0
WORD_X_MM = 15.0


@app.command()
def write(
    char: Annotated[
        str | None,
        typer.Argument(metavar="[CHAR]", show_default=False, help="the character to write, e.g. a"),
    ] = None,
    word: WordOption = None,
    join: JoinOption = False,
    x_height_mm: Annotated[
        float | None,
        typer.Option(
            "--x-height-mm",
            min=0.0,
            show_default=False,
            help=f"word: its x-height in mm (default {WORD_X_HEIGHT_MM:g})",
        ),
    ] = None,
    deform_letter: LetterDeformOption = None,
    model: ModelOption = None,
    deform: DeformOption = None,
    seed: SeedOption = 0,
    stiffness: Stiffness = "learned",
    pen_force: PenForce = 2.0,
    height_mm: Annotated[
        float, typer.Option("--height-mm", min=0.0, help="letter height in mm")
    ] = 40.0,
    x_mm: Annotated[
        float | None,
        typer.Option(
            "--x-mm", show_default=False, help=f"origin on the sheet, mm (80; word: {WORD_X_MM:g})"
        ),
    ] = None,
    y_mm: YOption = 50.0,
    out: OutDirOption = CONTROLLER_OUT,
    force: ForceOption = False,
) -> None:
    """Synthesize a letter (or a word: letters on one baseline, pen lifts between them) from
    the model folder, optionally deformed, then have the simulated arm write it; save the
    result JSON and pictures in OUT; print a one-line JSON summary."""
    folder = model_dir(model)
    seed = 0 if seed is None else seed
    if (char is None) == (word is None):
        fail("give a CHAR or --word WORD (one of them)")
    if word is not None:
        every = [LetterDeformity(d) for d in deform or []] + list(deform_letter or [])
        models, layout = load_word(folder, word)
        xh = WORD_X_HEIGHT_MM if x_height_mm is None else x_height_mm
        res = word_or_fail(models, layout, word, seed, every, xh, join)
        req = WriteRequest(
            request_id=f"{word}-{seed}",
            trajectory=res.word,
            stiffness=stiffness,
            target_force_n=pen_force,
            placement=Placement(x_mm=WORD_X_MM if x_mm is None else x_mm, y_mm=y_mm),
        )
        stem = f"write_word_{word}" + ("_deformed" if every else "")
        _write_and_report(req, stem, out, force)
        return
    if deform_letter or x_height_mm is not None or join:
        fail("--deform-letter, --x-height-mm and --join go with --word")
    x_mm = 80.0 if x_mm is None else x_mm
    try:
        path = folder / model_store.snapshot_name(char)
        lm = model_store.load_file(path)
        traj = synthesize(lm.model, 1, seed, deform or [], height_mm=height_mm)[0]
    except FileNotFoundError:
        fail(
            f"no model for {char!r} in {folder}; train it with "
            f"`quill train --chars {char} --out {folder}`"
        )
    except (SnapshotError, ValueError, OSError) as exc:
        fail(str(exc))
    req = WriteRequest(
        request_id=f"{char}-{seed}",
        trajectory=traj,
        stiffness=stiffness,
        target_force_n=pen_force,
        placement=Placement(x_mm=x_mm, y_mm=y_mm),
    )
    stem = f"write_{ord(char):04x}" + ("_deformed" if deform else "")
    _write_and_report(req, stem, out, force)


SUMMARY = (
    "ink_rms_mm",
    "ink_max_mm",
    "force_in_band_share",
    "ink_between_strokes_mm",
    "torque_violations",
    "duration_s",
    "rtf",
)


def _write_and_report(req: WriteRequest, stem: str, out_dir: Path, force: bool) -> None:
    """Run one write with the simulated arm; save the result JSON and pictures; print a summary
    (exit 1 if the write faulted)."""
    result_path = out_dir / f"{stem}_result.json"
    refuse_overwrite(result_path, force=force)
    try:
        writer = Writer()
    except PlaneUnreachable as exc:
        fail(str(exc))
    outcome = writer.write(
        req.trajectory,
        req.placement,
        req.stiffness,
        req.target_force_n,
        time_scale=req.time_scale,
        request_id=req.request_id,
    )
    out_dir.mkdir(parents=True, exist_ok=True)
    result_path.write_bytes(outcome.to_message().to_json())
    pictures = save_plots(outcome, out_dir, stem) if outcome.sim is not None else []
    m = outcome.metrics
    emit(
        json.dumps(
            {
                "ok": outcome.ok,
                "fault": outcome.fault,
                "detail": outcome.fault_detail,
                **{k: getattr(m, k) for k in SUMMARY},
                "result": str(result_path),
                "pictures": [str(p) for p in pictures],
                "warnings": outcome.warnings,
            }
        )
    )
    if not outcome.ok:
        raise typer.Exit(1)

"""CLI: `quill controller` (the service), `quill write-file TRAJ.json` and `quill write CHAR`."""

from __future__ import annotations

import argparse
import json
import logging
import sys
from pathlib import Path

from quill.messages.base import MessageError


def _controller(args: argparse.Namespace) -> int:
    from quill.config import ConfigError

    from quill_services.controller.pen_plane import PlaneUnreachable
    from quill_services.controller.service import run

    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s %(message)s")
    try:
        return run(realtime=args.realtime)
    except (ConfigError, PlaneUnreachable) as exc:
        print(f"controller: {exc}", file=sys.stderr)
        return 2


def load_trajectory(path: Path, sample: int = 0):
    """A Trajectory from a Trajectory JSON, or sample N of `quill sample --format json` output."""
    from quill.messages.trajectory import Trajectory

    raw = path.read_bytes()
    try:
        doc = json.loads(raw)
    except json.JSONDecodeError as exc:
        raise MessageError("bad_json", f"{path}: not JSON ({exc})") from None
    if isinstance(doc, dict) and "samples" in doc:
        samples = doc["samples"]
        if not 0 <= sample < len(samples):
            raise MessageError("invalid", f"{path} has {len(samples)} samples; no sample {sample}")
        body = {"char": doc.get("char", ""), **samples[sample]}
        return Trajectory.from_json(json.dumps(body))
    return Trajectory.from_json(raw)


def _write_file(args: argparse.Namespace) -> int:
    from quill.messages.controller import Placement, WriteRequest

    path = Path(args.trajectory)
    try:
        traj = load_trajectory(path, args.sample)
        req = WriteRequest(
            request_id=path.stem,
            trajectory=traj,
            stiffness=args.stiffness,
            target_force_n=args.force,
            time_scale=args.time_scale,
            placement=Placement(
                x_mm=args.x_mm, y_mm=args.y_mm, scale=args.scale, height_mm=args.height_mm
            ),
        )
    except (OSError, MessageError, ValueError) as exc:
        print(f"write-file: {exc}", file=sys.stderr)
        return 2
    return _write_and_report(req, path.stem, Path(args.out))


def _write_char(args: argparse.Namespace) -> int:
    """`quill write a --deform slant=0.5`: synthesize from the model folder, then write."""
    from quill import model_store
    from quill.messages.controller import Placement, WriteRequest
    from quill.snapshot import SnapshotError
    from quill.synthesis import synthesize

    try:
        path = Path(args.model) / model_store.snapshot_name(args.char)
        lm = model_store.load_file(path)
        traj = synthesize(lm.model, 1, args.seed, args.deform, height_mm=args.height_mm)[0]
    except FileNotFoundError:
        print(
            f"write: no model for {args.char!r} in {args.model}; train it with "
            f"`quill train --chars {args.char} --out {args.model}`",
            file=sys.stderr,
        )
        return 2
    except (SnapshotError, ValueError, OSError) as exc:
        print(f"write: {exc}", file=sys.stderr)
        return 2
    req = WriteRequest(
        request_id=f"{args.char}-{args.seed}",
        trajectory=traj,
        stiffness=args.stiffness,
        target_force_n=args.force,
        placement=Placement(x_mm=args.x_mm, y_mm=args.y_mm),
    )
    stem = f"write_{ord(args.char):04x}" + ("_deformed" if args.deform else "")
    return _write_and_report(req, stem, Path(args.out))


def _write_and_report(req, stem: str, out_dir: Path) -> int:
    """Run one write with the simulated arm; save the result JSON and pictures; print a summary."""
    from quill_services.controller.pen_plane import PlaneUnreachable
    from quill_services.controller.plots import save_plots
    from quill_services.controller.writer import Writer

    try:
        writer = Writer()
    except PlaneUnreachable as exc:
        print(f"write: {exc}", file=sys.stderr)
        return 2
    out = writer.write(
        req.trajectory,
        req.placement,
        req.stiffness,
        req.target_force_n,
        time_scale=req.time_scale,
        request_id=req.request_id,
    )
    out_dir.mkdir(parents=True, exist_ok=True)
    result_path = out_dir / f"{stem}_result.json"
    result_path.write_bytes(out.to_message().to_json())
    pictures = save_plots(out, out_dir, stem) if out.sim is not None else []
    m = out.metrics
    summary = {
        k: getattr(m, k)
        for k in (
            "ink_rms_mm",
            "ink_max_mm",
            "force_in_band_share",
            "ink_between_strokes_mm",
            "torque_violations",
            "duration_s",
            "rtf",
        )
    }
    print(
        json.dumps(
            {
                "ok": out.ok,
                "fault": out.fault,
                "detail": out.fault_detail,
                **summary,
                "result": str(result_path),
                "pictures": [str(p) for p in pictures],
                "warnings": out.warnings,
            }
        )
    )
    return 0 if out.ok else 1


def register(sub: argparse._SubParsersAction) -> None:
    """Add `quill controller` and `quill write-file`."""
    svc = sub.add_parser("controller", help="run the controller service (simulated Baxter arm)")
    svc.add_argument(
        "--realtime",
        action="store_true",
        help="pace the simulation to the wall clock (default: as fast as it runs)",
    )
    svc.set_defaults(func=_controller)

    w = sub.add_parser(
        "write-file",
        help="write a Trajectory JSON with the simulated arm; save the result JSON and pictures",
    )
    w.add_argument(
        "trajectory",
        metavar="TRAJ.json",
        help="a Trajectory, or the output of `quill sample --format json`",
    )
    w.add_argument("--sample", type=int, default=0, help="which sample of a `quill sample` file")
    w.add_argument("--stiffness", choices=["learned", "fixed"], default="learned")
    w.add_argument("--force", type=float, default=2.0, help="target pen force, N (default 2)")
    w.add_argument("--x-mm", type=float, default=80.0, help="letter origin on the sheet, mm")
    w.add_argument("--y-mm", type=float, default=50.0, help="letter origin on the sheet, mm")
    w.add_argument("--height-mm", type=float, default=None, help="scale the letter to this height")
    w.add_argument("--scale", type=float, default=1.0, help="paper mm per trajectory mm")
    w.add_argument("--time-scale", type=float, default=1.0, help="> 1 writes more slowly")
    w.add_argument("--out", default="controller-out", help="folder for the result and pictures")
    w.set_defaults(func=_write_file)

    from quill.config import env_value
    from quill.deformities import parse

    wc = sub.add_parser("write", help="synthesize a letter (optionally deformed) and write it")
    wc.add_argument("char")
    wc.add_argument(
        "--model",
        default=env_value("QUILL_MODEL_DIR") or "models",
        help="model folder written by `quill train` (default QUILL_MODEL_DIR or models)",
    )
    wc.add_argument("--deform", action="append", default=[], type=parse, metavar="KIND=AMOUNT")
    wc.add_argument("--seed", type=int, default=0)
    wc.add_argument("--stiffness", choices=["learned", "fixed"], default="learned")
    wc.add_argument("--force", type=float, default=2.0, help="target pen force, N (default 2)")
    wc.add_argument("--height-mm", type=float, default=40.0)
    wc.add_argument("--x-mm", type=float, default=80.0, help="letter origin on the sheet, mm")
    wc.add_argument("--y-mm", type=float, default=50.0, help="letter origin on the sheet, mm")
    wc.add_argument("--out", default="controller-out", help="folder for the result and pictures")
    wc.set_defaults(func=_write_char)

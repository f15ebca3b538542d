"""`quill train` and `quill sample`."""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

from quill.datasets import NoDataError, load_paths
from quill.samples import DataFormatError

# Heavy modules (scikit-learn, matplotlib) are imported inside the commands: `quill --help`
# and the other commands stay fast.


def register(sub: argparse._SubParsersAction) -> None:
    tr = sub.add_parser("train", help="learn one model per character and save snapshots")
    tr.add_argument("--data", nargs="+", default=None, help="files or folders (QUILL_DATA)")
    tr.add_argument("--chars", default=None, help="characters to train, e.g. abc (default all)")
    tr.add_argument("--writers", nargs="+", default=None, help="writer ids to train on")
    tr.add_argument("--out", required=True, help="model folder")
    tr.add_argument("--estimator", default="ensemble", choices=["ensemble", "single", "gmm"])
    tr.add_argument("--splitter", default="random", choices=["random", "entropy"])
    tr.add_argument("--n-estimators", type=int, default=30, help="trees M")
    tr.add_argument("--max-depth", type=int, default=3)
    tr.add_argument("--seed", type=int, default=0)
    tr.add_argument(
        "--no-kinematics",
        action="store_true",
        help="skip the sigma-lognormal stage (faster; no deformities)",
    )
    tr.set_defaults(func=cmd_train)

    sa = sub.add_parser("sample", help="synthesize letters from a model folder")
    sa.add_argument("--model", required=True, help="model folder written by `quill train`")
    sa.add_argument("--char", required=True)
    sa.add_argument("--count", type=int, default=1)
    sa.add_argument("--seed", type=int, default=None)
    sa.add_argument(
        "--deform",
        action="append",
        default=[],
        metavar="KIND=AMOUNT",
        help="a named deformity, e.g. slant=0.6 (repeatable)",
    )
    sa.add_argument("--height-mm", type=float, default=None, help="letter height in mm")
    sa.add_argument(
        "--overlay",
        action="store_true",
        help="png/svg: add the speed profile and the fitted lognormal components",
    )
    sa.add_argument(
        "--sweep",
        action="store_true",
        help="png/svg: one row per deformity kind, from natural to strongly deformed",
    )
    sa.add_argument("--format", choices=["json", "png", "svg"], default="json")
    sa.add_argument("--out", default=None, help="file to write (default stdout for json)")
    sa.set_defaults(func=cmd_sample)


def _err(msg: str) -> int:
    print(f"error: {msg}", file=sys.stderr)
    return 2


def cmd_train(args: argparse.Namespace) -> int:
    from quill import model_store
    from quill.training import select, train

    out_dir = Path(args.out)
    if out_dir.exists() and not out_dir.is_dir():
        return _err(f"--out {out_dir}: is a file; give a folder for the model snapshots")
    try:
        res = load_paths(args.data)
    except (NoDataError, OSError, DataFormatError) as exc:
        return _err(str(exc))
    samples = select(res.samples, args.chars, args.writers)
    if not samples:
        return _err("no samples match --chars/--writers; see `quill data stats`")
    params = {
        "estimator": args.estimator,
        "splitter": args.splitter,
        "n_estimators": args.n_estimators,
        "max_depth": args.max_depth,
        "random_state": args.seed,
        "kinematics": not args.no_kinematics,
    }
    t0 = time.perf_counter()
    out = train(samples, params)
    try:
        for char, payload in out.snapshots.items():
            model_store.save(out_dir, payload, char)
    except OSError as exc:
        return _err(f"--out {out_dir}: cannot write the snapshots ({exc.strerror or exc})")
    dt = time.perf_counter() - t0
    print(
        f"trained {len(out.snapshots)} characters from {len(samples)} samples in {dt:.1f} s "
        f"-> {args.out}"
    )
    for char, why in out.failed.items():
        print(f"  skipped {char!r}: {why}", file=sys.stderr)
    return 0 if out.snapshots else 1


def load_model(model_dir: str, char: str):
    from quill import model_store

    path = Path(model_dir) / model_store.snapshot_name(char)  # ValueError unless one char
    if not Path(model_dir).is_dir():
        raise FileNotFoundError(
            f"--model {model_dir}: no such folder; train one with `quill train`"
        )
    if not path.exists():
        have, _ = model_store.load_dir(Path(model_dir))
        raise FileNotFoundError(
            f"no model for {char!r} in {model_dir} (has: {''.join(sorted(have)) or 'none'}); "
            f"train it with `quill train --chars {char} --out {model_dir}`"
        )
    return model_store.load_file(path)


def cmd_sample(args: argparse.Namespace) -> int:
    from quill.deformities import normalize

    if args.count < 1 or args.count > 1000:
        return _err("--count must be between 1 and 1000")
    try:
        deform = normalize(args.deform)
        lm = load_model(args.model, args.char)
    except (OSError, ValueError) as exc:  # SnapshotError is a ValueError
        return _err(str(exc))
    if args.format == "json":
        return _sample_json(args, lm, deform)
    return _sample_picture(args, lm, deform)


def _sample_json(args, lm, deform) -> int:
    from quill.synthesis import synthesize

    try:
        trajs = synthesize(lm.model, args.count, args.seed, deform, args.height_mm)
    except ValueError as exc:
        return _err(str(exc))
    doc = {
        "char": args.char,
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
    if args.out:
        Path(args.out).write_text(text)
    else:
        print(text)
    return 0


def _sample_picture(args, lm, deform) -> int:
    from quill.deformities import KINDS, Deformity
    from quill.plotting import grid, speed_overlay, trajectory_xy
    from quill.synthesis import draw, synthesize

    out = Path(args.out or f"{args.char}.{args.format}").with_suffix(f".{args.format}")
    model, label = lm.model, f"{args.char!r} v{lm.snapshot.version}"
    try:
        if args.sweep:
            amounts = (0.0, 0.25, 0.5, 0.75, 1.0)
            rows = [
                (
                    k,
                    [
                        trajectory_xy(synthesize(model, 1, args.seed or 0, [Deformity(k, a)])[0])
                        for a in amounts
                    ],
                )
                for k in KINDS
            ]
            grid(rows, out, title=f"{label}: deformity amounts 0 to 1, left to right")
        elif args.overlay:
            draws = draw(model, args.count, args.seed, deform)
            speed_overlay([(d.strokes, d.params, d.durations) for d in draws], out, title=label)
        else:
            trajs = synthesize(model, args.count, args.seed, deform, args.height_mm)
            grid(
                [(args.char, [trajectory_xy(t) for t in trajs])],
                out,
                title=f"{args.count} samples of {label}" + (f", {args.deform}" if deform else ""),
            )
    except ValueError as exc:
        return _err(str(exc))
    print(f"wrote {out}")
    return 0

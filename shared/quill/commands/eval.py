"""`quill eval`: the human-likeness report (automatic Turing-like test, legibility, diversity)."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

# The evaluation pulls in scikit-learn, scipy and matplotlib: imported inside the command so
# `quill --help` stays fast.


def register(sub: argparse._SubParsersAction) -> None:
    ev = sub.add_parser(
        "eval",
        help="measure human-likeness: 5-choice judge, C2ST, legibility, diversity, kinematics",
    )
    ev.add_argument("--data", nargs="+", default=None, help="files or folders (QUILL_DATA)")
    ev.add_argument(
        "--chars",
        default=None,
        help="characters to evaluate, e.g. abcAB, or 'all' letters (default: 20 letters "
        "drawn with --seed, as the paper's test showed 20)",
    )
    ev.add_argument("--out", default="out/eval", help="folder for report.json and report.html")
    ev.add_argument("--seed", type=int, default=0)
    ev.add_argument("--quick", action="store_true", help="a few characters, one fold (smoke)")
    ev.add_argument("--folds", type=int, default=None, help="writer folds (default 3)")
    ev.add_argument(
        "--judges",
        default=None,
        help="comma-separated judges of the panel (default: boosting,knn,logistic,density; the "
        "headline is the best of them)",
    )
    ev.add_argument(
        "--recognizer-data",
        nargs="+",
        default=None,
        help="letters of writers the models never see, for the legibility recognizer "
        "(default: the other corpora of QUILL_DATA, e.g. UNIPEN when evaluating UJI)",
    )
    ev.add_argument("--jobs", type=int, default=None, help="training processes (default 2)")
    ev.add_argument(
        "--no-kinematics", action="store_true", help="evaluate the position-space model only"
    )
    ev.add_argument(
        "--max-per-char", type=int, default=None, help="cap instances per character (UNIPEN)"
    )
    ev.set_defaults(func=cmd_eval)


def config_from_args(args: argparse.Namespace):
    """An EvalConfig from the command-line options (quick preset first, then overrides)."""
    from quill.evaluation.runner import EvalConfig

    over: dict = {"seed": args.seed}
    if args.chars:
        over["chars"], over["n_chars"] = (None, 0) if args.chars == "all" else (args.chars, 0)
    for key, value in (("n_folds", args.folds), ("n_jobs", args.jobs)):
        if value is not None:
            over[key] = value
    if args.judges:
        from quill.evaluation.judge import PANEL

        judges = tuple(j.strip() for j in args.judges.split(",") if j.strip())
        unknown = [j for j in judges if j not in PANEL]
        if unknown or not judges:
            raise ValueError(f"unknown judge {unknown}; the panel is {', '.join(PANEL)}")
        over["judges"] = judges
    if args.no_kinematics:
        over["kinematics"] = False
    if args.max_per_char:
        over["max_per_char"] = args.max_per_char
    return EvalConfig.quick(**over) if args.quick else EvalConfig(**over)


def cmd_eval(args: argparse.Namespace) -> int:
    from quill.datasets import NoDataError, resolve_paths
    from quill.samples import DataFormatError

    try:
        paths = resolve_paths(args.data)  # before the heavy imports: a bad path fails fast
        rec = resolve_paths(args.recognizer_data) if args.recognizer_data else None
        from quill.evaluation.runner import run

        ev = run(
            paths,
            args.out,
            config_from_args(args),
            progress=sys.stderr.isatty(),
            recognizer_paths=rec,
        )
    except (NoDataError, FileNotFoundError, DataFormatError, ValueError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    h, t = ev.report.headline, ev.report.targets
    for name, value in h.items():
        target = t.get(name)
        mark = ""
        if target and target.met is not None:
            mark = f"  (target {target.target}: {'met' if target.met else 'not met'})"
        print(f"{name:<30} {value:8.3f}{mark}" if value is not None else f"{name:<30} n/a")
    for note in ev.report.notes:
        print(f"note: {note}")
    out = Path(args.out)
    secs = ev.report.timings_s["total"]
    print(f"wrote {out / 'report.json'} and {out / 'report.html'} in {secs:.0f} s")
    return 0

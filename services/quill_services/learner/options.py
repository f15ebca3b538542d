"""Options of the learner, shared by `python -m quill_services.learner` and `quill learner`."""

from __future__ import annotations

import argparse
from dataclasses import dataclass, field
from pathlib import Path

DEFAULT_MAX_PER_CHAR = 256  # matches demonstrations.DEFAULT_MAX_PER_CHAR


@dataclass(frozen=True)
class LearnerOptions:
    """What to train when the model folder lacks it, and how; None = the configured default."""

    chars: str | None = None
    data: list[Path] | None = None
    model_dir: Path | None = None
    params: dict = field(default_factory=dict)
    max_demos_per_char: int = DEFAULT_MAX_PER_CHAR
    jobs: int | None = None  # training processes at start (None: every core)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--chars", default=None, help="characters to model (default: all in the data)"
    )
    parser.add_argument(
        "--data", nargs="+", default=None, help="dataset files or folders (default QUILL_DATA)"
    )
    parser.add_argument(
        "--model-dir", default=None, help="snapshot folder (default QUILL_MODEL_DIR)"
    )
    parser.add_argument("--n-estimators", type=int, default=None, help="trees M (default 30)")
    parser.add_argument("--seed", type=int, default=None, help="training random_state")
    parser.add_argument(
        "--no-kinematics",
        action="store_true",
        help="skip the sigma-lognormal stage (faster; no deformities)",
    )
    parser.add_argument(
        "--max-demos-per-char",
        type=int,
        default=DEFAULT_MAX_PER_CHAR,
        help="demonstrations kept per character",
    )
    parser.add_argument(
        "--jobs",
        type=int,
        default=None,
        help="processes training the missing characters at start (default: every core)",
    )


def from_args(args: argparse.Namespace) -> LearnerOptions:
    params: dict = {"kinematics": not args.no_kinematics}
    if args.n_estimators is not None:
        params["n_estimators"] = args.n_estimators
    if args.seed is not None:
        params["random_state"] = args.seed
    return LearnerOptions(
        chars=args.chars,
        data=[Path(p) for p in args.data] if args.data else None,
        model_dir=Path(args.model_dir) if args.model_dir else None,
        params=params,
        max_demos_per_char=args.max_demos_per_char,
        jobs=args.jobs if args.jobs and args.jobs > 0 else None,
    )


def parse(argv: list[str] | None = None) -> LearnerOptions:
    parser = argparse.ArgumentParser(prog="python -m quill_services.learner")
    add_arguments(parser)
    return from_args(parser.parse_args(argv))

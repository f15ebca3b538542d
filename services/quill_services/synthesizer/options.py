"""Options of the synthesizer (`python -m quill_services.synthesizer`, `quill synthesizer`)."""

from __future__ import annotations

import argparse
from dataclasses import dataclass

DEFAULT_NAME = "synthesizer"
DEFAULT_WORKERS = 2
DEFAULT_QUEUE = 32


@dataclass(frozen=True)
class SynthOptions:
    """Service name (liveliness token, events), worker threads, bounded queue length."""

    name: str = DEFAULT_NAME
    workers: int = DEFAULT_WORKERS
    queue: int = DEFAULT_QUEUE


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--name",
        default=DEFAULT_NAME,
        help="service name: liveliness token quill/alive/<name>, events quill/events/<name>/...",
    )
    parser.add_argument("--workers", type=int, default=DEFAULT_WORKERS, help="synthesis threads")
    parser.add_argument(
        "--queue", type=int, default=DEFAULT_QUEUE, help="queries waiting at most (then busy)"
    )


def from_args(args: argparse.Namespace) -> SynthOptions:
    return SynthOptions(name=args.name, workers=max(1, args.workers), queue=max(1, args.queue))


def parse(argv: list[str] | None = None) -> SynthOptions:
    parser = argparse.ArgumentParser(prog="python -m quill_services.synthesizer")
    add_arguments(parser)
    return from_args(parser.parse_args(argv))

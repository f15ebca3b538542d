"""`quill` command line: one entry point; each command group lives in its own module.

A command module exposes `register(subparsers)` and sets `func=` on each parser it adds.
A benchmark module exposes `run(args) -> Iterable[dict]` (one JSON line per dict).
"""

from __future__ import annotations

import argparse
import importlib
import json
import os
import sys
from collections.abc import Iterable

COMMAND_MODULES = (
    "quill.commands.data",
    "quill.commands.learn",
    "quill.commands.demo",
    "quill.commands.eval",
    "quill_services.controller.cli",
    "quill_services.recorder.cli",
    "quill.commands.services",
)

BENCHES = {
    "learn": "quill.bench.learn",
    "lognormal": "quill.bench.lognormal",
    "synth": "quill.bench.synth",
    "eval": "quill.bench.eval",
    "services": "quill.bench.services",
    "controller": "quill_services.controller.bench",
    "recorder": "quill_services.recorder.bench",
}


def _bench(args: argparse.Namespace) -> int:
    if args.name not in BENCHES:
        print(
            f"unknown benchmark {args.name!r}; choose one of {', '.join(BENCHES)}", file=sys.stderr
        )
        return 2
    try:
        module = importlib.import_module(BENCHES[args.name])
    except ModuleNotFoundError as exc:
        print(f"benchmark {args.name!r} is not available in this build ({exc})", file=sys.stderr)
        return 2
    rows: Iterable[dict] = module.run(args)
    for row in rows:
        row = {"bench": args.name, **row}
        if args.json:
            print(json.dumps(row), flush=True)
        else:
            extra = {k: v for k, v in row.items() if k not in ("bench", "metric", "value", "unit")}
            print(f"{row['metric']:<32} {row['value']!s:>14} {row.get('unit', ''):<6} {extra}")
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="quill", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True)
    for name in COMMAND_MODULES:
        try:
            module = importlib.import_module(name)
        except ModuleNotFoundError as exc:
            if exc.name and name.startswith(exc.name):
                continue  # that part of quill is not built yet
            raise
        module.register(sub)
    bench = sub.add_parser("bench", help="measure figures; prints JSON lines with --json")
    bench.add_argument("name", help=f"one of: {', '.join(BENCHES)}")
    bench.add_argument("--json", action="store_true", help="one JSON object per line")
    bench.add_argument("--data", nargs="+", default=None, help="data paths (default QUILL_DATA)")
    bench.add_argument("--quick", action="store_true", help="smaller sizes, for smoke tests")
    bench.set_defaults(func=_bench)
    return parser


def main(argv: list[str] | None = None) -> int:
    """Run one command. A bad input is one line on stderr and a non-zero exit, never a
    traceback: commands report what they know; a configuration error or an unexpected
    exception is caught here (QUILL_TRACEBACK=1 shows where the latter came from)."""
    from quill.config import ConfigError

    args = build_parser().parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except KeyboardInterrupt:
        return 130
    except ConfigError as exc:
        print(f"quill: {exc}", file=sys.stderr)
        return 2
    except Exception as exc:
        if os.environ.get("QUILL_TRACEBACK"):
            raise
        text = " ".join(f"{type(exc).__name__}: {exc}".split())[:500]
        print(f"quill {args.command}: internal error: {text}", file=sys.stderr)
        return 70


if __name__ == "__main__":
    sys.exit(main())

"""CLI: `quill recorder`, `quill recordings list|info|repair`, `quill replay`, `quill export`."""

from __future__ import annotations

import argparse
import json
import logging
import sys
from datetime import UTC, datetime
from pathlib import Path

from quill.config import ConfigError, load_settings


def _when(ns: int) -> str:
    return datetime.fromtimestamp(ns / 1e9, UTC).strftime("%Y-%m-%d %H:%M:%S") if ns else "-"


def _recorder(args: argparse.Namespace) -> int:
    if args.control is None:
        from quill_services.recorder.service import run

        logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s %(message)s")
        return run()
    from quill import keys
    from quill.messages.recorder import RecorderControl, RecorderStatus
    from quill.transport import RequestError, ServiceRunner, request

    with ServiceRunner("recorder-cli", signals=False) as runner:
        try:
            status = request(
                runner.session,
                keys.RECORDER_CONTROL,
                RecorderControl(action=args.control, label=args.label),
                RecorderStatus,
                timeout=args.timeout,
            )
        except RequestError as exc:
            print(f"recorder {args.control}: {exc.code}: {exc}", file=sys.stderr)
            return 1
    print(json.dumps(status.to_dict(), indent=2))
    return 0


def _list(args: argparse.Namespace) -> int:
    from quill_services.recorder.catalog import list_recordings

    folder = Path(args.dir) if args.dir else load_settings().recordings_dir
    infos, problems = list_recordings(folder)
    for problem in problems:
        print(f"quill recordings list: {problem}", file=sys.stderr)
    if args.json:
        for info in infos:
            print(json.dumps(info.to_dict()))
        return 1 if problems else 0
    if not infos and not problems:
        print(f"no recordings in {folder}")
    for info in infos:
        state = "ok" if info.complete else "INCOMPLETE (repair it)"
        print(
            f"{info.path.name}  {_when(info.start_ns)}  {info.duration_s:9.2f} s  "
            f"{info.messages:9d} msgs  {info.size / 1e6:8.2f} MB  {state}"
        )
    return 1 if problems else 0


def _info(args: argparse.Namespace) -> int:
    from quill_services.recorder.catalog import recording_info

    info = recording_info(Path(args.file))
    if args.json:
        print(json.dumps(info.to_dict(), indent=2))
        return 0
    print(f"{info.path}  ({info.size} bytes, {'complete' if info.complete else 'INCOMPLETE'})")
    if info.problem:
        print(f"  {info.problem}")
    print(
        f"  session {info.session_id or '?'}: {info.messages} messages, "
        f"{info.duration_s:.3f} s from {_when(info.start_ns)}"
    )
    for ch in sorted(info.channels, key=lambda c: c.topic):
        schema = ch.schema or "(no schema)"
        print(f"  {ch.topic:<40} {ch.messages:>8}  {schema}  [{ch.message_encoding}]")
    for name, values in info.metadata.items():
        print(f"  metadata {name}: {', '.join(sorted(values))}")
    return 0


def _repair(args: argparse.Namespace) -> int:
    from quill_services.recorder.repair import RepairError, repair

    try:
        report = repair(Path(args.file), Path(args.out) if args.out else None)
    except RepairError as exc:
        print(f"repair: {exc}", file=sys.stderr)
        return 1
    print(report.summary())
    return 0


def _replay(args: argparse.Namespace) -> int:
    from quill.transport import ServiceRunner

    from quill_services.recorder.replay import replay

    with ServiceRunner("replay") as runner:
        report = replay(
            runner.session, Path(args.file), args.speed, args.topics, args.prefix, runner.stopping
        )
    print(
        f"replayed {report.messages} messages in {report.duration_s:.2f} s "
        f"(skipped {report.skipped}, worst lateness {report.max_lag_s * 1000:.1f} ms)"
    )
    if report.truncated:
        print(f"stopped early: {report.truncated}", file=sys.stderr)
        return 1
    return 0


def _export(args: argparse.Namespace) -> int:
    from quill_services.recorder.export import export

    try:
        out, panels = export(Path(args.file), args.format, Path(args.out) if args.out else None)
    except ValueError as exc:
        print(f"export: {exc}", file=sys.stderr)
        return 1
    print(f"wrote {out} ({panels} panels)")
    return 0


def _guard(func):
    from quill_services.recorder.repair import RepairError

    def run(args: argparse.Namespace) -> int:
        try:
            return func(args)
        except (ConfigError, ConnectionError) as exc:
            print(f"quill: {exc}", file=sys.stderr)
            return 2
        except FileNotFoundError as exc:
            print(f"quill: {exc.filename}: no such file", file=sys.stderr)
            return 2
        except RepairError as exc:  # not a recording, or damaged: the message names the file
            print(f"quill: {exc}", file=sys.stderr)
            return 1
        except OSError as exc:
            print(f"quill: {exc.filename or ''}: {exc.strerror or exc}", file=sys.stderr)
            return 1

    return run


def register(sub: argparse._SubParsersAction) -> None:
    """Add the recorder's commands to the `quill` CLI."""
    rec = sub.add_parser("recorder", help="run the recorder service (or --control it)")
    rec.add_argument(
        "--control",
        choices=("start", "stop", "rotate", "status"),
        default=None,
        help="send this to a running recorder instead of running one",
    )
    rec.add_argument("--label", default="", help="session label (with --control start)")
    rec.add_argument("--timeout", type=float, default=10.0)
    rec.set_defaults(func=_guard(_recorder))

    recs = sub.add_parser("recordings", help="list, inspect and repair MCAP recordings")
    rsub = recs.add_subparsers(dest="recordings_command", required=True)
    p = rsub.add_parser("list", help="recordings in a folder (default QUILL_RECORDINGS_DIR)")
    p.add_argument("dir", nargs="?", default=None)
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=_guard(_list))
    p = rsub.add_parser("info", help="channels, counts, duration, schemas of one file")
    p.add_argument("file")
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=_guard(_info))
    p = rsub.add_parser("repair", help="salvage every complete chunk of a truncated file")
    p.add_argument("file")
    p.add_argument("--out", default=None, help="output (default FILE.repaired.mcap)")
    p.set_defaults(func=_guard(_repair))

    p = sub.add_parser("replay", help="republish a recording with its original timing")
    p.add_argument("file")
    p.add_argument("--speed", type=float, default=1.0, help="2 = twice as fast; 0 = no waits")
    p.add_argument("--topics", nargs="+", default=None, help="key expressions to replay")
    p.add_argument("--prefix", default="", help="prepended to every key, e.g. replay/")
    p.set_defaults(func=_guard(_replay))

    p = sub.add_parser("export", help="draw the letters and ink of a recording")
    p.add_argument("file")
    p.add_argument("--format", choices=("png", "svg"), default="png")
    p.add_argument("--out", default=None, help="output file (default FILE.<format>)")
    p.set_defaults(func=_guard(_export))

"""`quill data stats` and `quill data fetch`."""

from __future__ import annotations

import argparse
import hashlib
import sys
import urllib.request
from collections import Counter
from pathlib import Path

from rich.console import Console
from rich.table import Table

from quill.datasets import NoDataError, load_paths
from quill.samples import DataFormatError

UJI_V2_URL = (
    "https://archive.ics.uci.edu/ml/machine-learning-databases/uji-penchars/version2/"
    "ujipenchars2.txt"
)


def register(sub: argparse._SubParsersAction) -> None:
    data = sub.add_parser("data", help="inspect or fetch handwriting data")
    dsub = data.add_subparsers(dest="data_command", required=True)
    stats = dsub.add_parser("stats", help="what was loaded, what was skipped and why")
    stats.add_argument("--data", nargs="+", default=None, help="files or folders (QUILL_DATA)")
    stats.add_argument("--no-cache", action="store_true", help="re-parse, ignore the cache")
    stats.set_defaults(func=cmd_stats)
    fetch = dsub.add_parser("fetch", help="download UJI Pen Characters v2 (needs a network)")
    fetch.add_argument("--out", default="data", help="folder to write ujipenchars2.txt into")
    fetch.add_argument("--sha256", default=None, help="expected checksum of the file")
    fetch.set_defaults(func=cmd_fetch)


def _table(title: str, counts: Counter, cols: int = 1) -> Table:
    t = Table(title=title)
    t.add_column("key")
    t.add_column("count", justify="right")
    for k, v in sorted(counts.items(), key=lambda kv: (-kv[1], str(kv[0]))):
        t.add_row(str(k), str(v))
    return t


def cmd_stats(args: argparse.Namespace) -> int:
    console = Console()
    try:
        res = load_paths(args.data, use_cache=not args.no_cache)
    except (NoDataError, OSError, DataFormatError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    s = res.samples
    console.print(f"[bold]{len(s)} samples kept, {len(res.skipped)} skipped[/bold]")
    console.print(_table("per source", Counter(x.source for x in s)))
    console.print(_table("per character", Counter(x.char for x in s)))
    by_writer = Counter(x.writer for x in s)
    console.print(
        f"{len(by_writer)} writers; samples per writer: "
        f"min {min(by_writer.values(), default=0)}, "
        f"max {max(by_writer.values(), default=0)}"
    )
    console.print(_table("per writer", by_writer))
    console.print(_table("skipped, by reason", res.skip_counts()))
    return 0


def cmd_fetch(args: argparse.Namespace) -> int:
    out = Path(args.out) / "ujipenchars2.txt"
    try:
        from rich.progress import DownloadColumn, Progress

        with urllib.request.urlopen(UJI_V2_URL, timeout=20) as resp:
            total = int(resp.headers.get("Content-Length") or 0) or None
            h, chunks = hashlib.sha256(), []
            with Progress(*Progress.get_default_columns(), DownloadColumn()) as bar:
                task = bar.add_task("ujipenchars2.txt", total=total)
                while chunk := resp.read(1 << 16):
                    h.update(chunk)
                    chunks.append(chunk)
                    bar.advance(task, len(chunk))
    except OSError as exc:
        print(
            f"error: cannot download UJI v2 ({exc}). Without a network, copy "
            f"ujipenchars2.txt (from {UJI_V2_URL}) to a folder and set QUILL_DATA to it, "
            f"or point QUILL_DATA at UJI v1 / UNIPEN copies such as ../shared/data.",
            file=sys.stderr,
        )
        return 2
    digest = h.hexdigest()
    if args.sha256 and digest != args.sha256.lower():
        print(f"error: checksum mismatch: got {digest}, expected {args.sha256}", file=sys.stderr)
        return 2
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_bytes(b"".join(chunks))
    n = len(load_paths([out]).samples)
    print(f"wrote {out} ({n} samples, sha256 {digest}); export QUILL_DATA={out.parent}")
    return 0

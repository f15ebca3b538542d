"""`quill data stats` and `quill data fetch`."""

from __future__ import annotations

import hashlib
import urllib.request
from collections import Counter
from pathlib import Path
from typing import Annotated

import typer
from rich.progress import DownloadColumn, Progress
from rich.table import Table

from quill.commands.lazy import command_app
from quill.commands.options import DataOption, ForceOption, refuse_overwrite
from quill.commands.output import fail, say, show
from quill.datasets import NoDataError, load_paths
from quill.samples import DataFormatError

UJI_V2_URL = (
    "https://archive.ics.uci.edu/ml/machine-learning-databases/uji-penchars/version2/"
    "ujipenchars2.txt"
)

app = command_app()
data = command_app(help="Inspect or fetch handwriting data.")
app.add_typer(data, name="data")


def _table(title: str, counts: Counter) -> Table:
    t = Table(title=title)
    t.add_column("key")
    t.add_column("count", justify="right")
    for k, v in sorted(counts.items(), key=lambda kv: (-kv[1], str(kv[0]))):
        t.add_row(str(k), str(v))
    return t


@data.command()
def stats(
    data: DataOption = None,
    no_cache: Annotated[
        bool, typer.Option("--no-cache", help="re-parse the files, ignore the parse cache")
    ] = False,
) -> None:
    """What was loaded, what was skipped and why: counts per source, character and writer."""
    try:
        res = load_paths(data, use_cache=not no_cache)
    except (NoDataError, OSError, DataFormatError) as exc:
        fail(str(exc))
    s = res.samples
    say(f"{len(s)} samples kept, {len(res.skipped)} skipped")
    show(_table("per source", Counter(x.source for x in s)))
    show(_table("per character", Counter(x.char for x in s)))
    by_writer = Counter(x.writer for x in s)
    say(
        f"{len(by_writer)} writers; samples per writer: "
        f"min {min(by_writer.values(), default=0)}, "
        f"max {max(by_writer.values(), default=0)}"
    )
    show(_table("per writer", by_writer))
    show(_table("skipped, by reason", res.skip_counts()))


@data.command()
def fetch(
    out: Annotated[
        Path,
        typer.Option("--out", "-o", metavar="DIR", help="folder to write ujipenchars2.txt into"),
    ] = Path("data"),
    sha256: Annotated[
        str | None, typer.Option("--sha256", help="expected SHA-256 checksum of the file")
    ] = None,
    force: ForceOption = False,
) -> None:
    """Download UJI Pen Characters v2 (needs a network)."""
    target = out / "ujipenchars2.txt"
    refuse_overwrite(target, force=force)
    try:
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
        fail(
            f"cannot download UJI v2 ({exc}). Without a network, copy "
            f"ujipenchars2.txt (from {UJI_V2_URL}) to a folder and set QUILL_DATA to it, "
            f"or point QUILL_DATA at UJI v1 / UNIPEN copies such as ../shared/data."
        )
    digest = h.hexdigest()
    if sha256 and digest != sha256.lower():
        fail(f"checksum mismatch: got {digest}, expected {sha256}")
    target.parent.mkdir(parents=True, exist_ok=True)
    target.write_bytes(b"".join(chunks))
    n = len(load_paths([target]).samples)
    say(f"wrote {target} ({n} samples, sha256 {digest}); export QUILL_DATA={target.parent}")

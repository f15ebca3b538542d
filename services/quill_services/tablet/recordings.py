"""Recordings for the replay page: a folder's MCAP files, one file's messages in log-time order.

Read with the `mcap` library directly (a service never imports another, so not through the
recorder's code). Only JSON channels are read; joint states are left out (the page does not
draw them) and model snapshots are reduced to their character, version and hash.
"""

from __future__ import annotations

import json
import re
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

from mcap.exceptions import McapError
from mcap.reader import make_reader
from quill.errors import QuillError

MAX_MESSAGES = 400_000
SKIPPED_TOPICS = ("quill/controller/state",)
_NAME = re.compile(r"^[A-Za-z0-9][A-Za-z0-9._-]{0,200}\.mcap$")


class RecordingError(QuillError):
    """A recording cannot be read: not found, a bad name, or not a complete MCAP file."""

    code = "bad_recording"


@dataclass
class RecordingSummary:
    name: str
    size: int
    messages: int
    start_ns: int
    end_ns: int
    duration_s: float
    problem: str = ""


def _path(folder: Path, name: str) -> Path:
    if not _NAME.match(name):
        raise RecordingError(f"{name!r} is not a recording name (NAME.mcap in the folder)")
    path = Path(folder) / name
    if not path.is_file():
        raise RecordingError(f"no recording {name} in {folder}")
    return path


def summarize(path: Path) -> RecordingSummary:
    size = path.stat().st_size
    try:
        with path.open("rb") as fh:
            summary = make_reader(fh).get_summary()
    except (McapError, OSError, ValueError, EOFError) as exc:
        return RecordingSummary(path.name, size, 0, 0, 0, 0.0, f"unreadable: {exc}")
    stats = summary.statistics if summary else None
    if stats is None:
        return RecordingSummary(
            path.name, size, 0, 0, 0, 0.0, "incomplete (quill recordings repair)"
        )
    start, end = stats.message_start_time, stats.message_end_time
    return RecordingSummary(
        path.name, size, stats.message_count, start, end, max(0, end - start) / 1e9
    )


def list_recordings(folder: Path) -> list[dict[str, Any]]:
    """Every `*.mcap` of `folder`, newest name first."""
    folder = Path(folder)
    if not folder.is_dir():
        return []
    return [asdict(summarize(p)) for p in sorted(folder.glob("*.mcap"), reverse=True)]


def _reduce(topic: str, data: Any) -> Any:
    if topic.startswith("quill/model/") and isinstance(data, dict):
        return {k: data.get(k) for k in ("schema", "char", "version", "hash", "n_train")}
    return data


def read_recording(folder: Path, name: str, max_messages: int = MAX_MESSAGES) -> dict[str, Any]:
    """`{name, start_ns, end_ns, messages: [[t_s, topic, data], ...], truncated}`; t from start."""
    path = _path(folder, name)
    out: list[list[Any]] = []
    start = end = None
    truncated = False
    try:
        with path.open("rb") as fh:
            reader = make_reader(fh)
            for _schema, channel, message in reader.iter_messages(log_time_order=True):
                if channel.message_encoding != "json" or channel.topic in SKIPPED_TOPICS:
                    continue
                if len(out) >= max_messages:
                    truncated = True
                    break
                try:
                    data = json.loads(message.data)
                except ValueError:
                    continue
                start = message.log_time if start is None else start
                end = message.log_time
                out.append(
                    [(message.log_time - start) / 1e9, channel.topic, _reduce(channel.topic, data)]
                )
    except (McapError, OSError, ValueError, EOFError) as exc:
        raise RecordingError(
            f"{name}: cannot read it ({exc}); try `quill recordings repair`"
        ) from None
    return {
        "name": name,
        "start_ns": start or 0,
        "end_ns": end or 0,
        "messages": out,
        "truncated": truncated,
    }

"""What is in a recording (`quill recordings info`) and in a folder of them (`... list`)."""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from mcap.reader import make_reader
from mcap.records import Channel, Message

from quill_services.recorder.mcap_writer import MAGIC
from quill_services.recorder.repair import RepairError, scan_records
from quill_services.recorder.session import META_SESSION


@dataclass
class ChannelInfo:
    topic: str
    schema: str
    message_encoding: str
    messages: int


@dataclass
class RecordingInfo:
    """Summary of one MCAP file; `complete` is False for a truncated one (needs repair)."""

    path: Path
    size: int
    complete: bool
    messages: int
    start_ns: int
    end_ns: int
    channels: list[ChannelInfo] = field(default_factory=list)
    metadata: dict[str, dict[str, str]] = field(default_factory=dict)
    problem: str = ""

    @property
    def duration_s(self) -> float:
        return max(0, self.end_ns - self.start_ns) / 1e9

    @property
    def session_id(self) -> str:
        return self.metadata.get(META_SESSION, {}).get("session_id", "")

    def to_dict(self) -> dict[str, Any]:
        return {
            "path": str(self.path),
            "size": self.size,
            "complete": self.complete,
            "messages": self.messages,
            "duration_s": round(self.duration_s, 6),
            "start_ns": self.start_ns,
            "end_ns": self.end_ns,
            "session_id": self.session_id,
            "channels": [vars(c) for c in self.channels],
            "metadata": self.metadata,
            "problem": self.problem,
        }


def check_file(path: Path) -> None:
    """RepairError naming `path` unless it is a file that starts like an MCAP recording."""
    path = Path(path)
    if not path.exists():
        raise RepairError(f"{path}: no such file")
    if path.is_dir():
        raise RepairError(f"{path}: is a folder, not an MCAP recording")
    try:
        with open(path, "rb") as stream:
            head = stream.read(len(MAGIC))
    except OSError as exc:
        raise RepairError(f"{path}: cannot read it ({exc.strerror or exc})") from None
    if not head:
        raise RepairError(f"{path}: is empty, not an MCAP recording")
    if head != MAGIC:
        raise RepairError(f"{path}: is not an MCAP recording (bad magic bytes)")


def _from_summary(path: Path) -> RecordingInfo | None:
    with open(path, "rb") as stream:
        try:
            reader = make_reader(stream)
            summary = reader.get_summary()
            metadata = {m.name: dict(m.metadata) for m in reader.iter_metadata()}
        except Exception:
            return None
        if summary is None or summary.statistics is None:
            return None
    stats = summary.statistics
    channels = [
        ChannelInfo(
            ch.topic,
            summary.schemas[ch.schema_id].name if ch.schema_id else "",
            ch.message_encoding,
            stats.channel_message_counts.get(ch.id, 0),
        )
        for ch in summary.channels.values()
    ]
    return RecordingInfo(
        path,
        path.stat().st_size,
        True,
        stats.message_count,
        stats.message_start_time,
        stats.message_end_time,
        channels,
        metadata,
    )


def _from_scan(path: Path) -> RecordingInfo:
    scan, records = scan_records(path)
    counts: dict[int, int] = {}
    for record in records:
        channel = getattr(record, "channel_id", None)
        if channel is not None:
            counts[channel] = counts.get(channel, 0) + 1
    channels = [
        ChannelInfo(
            ch.topic,
            scan.schemas[ch.schema_id].name if ch.schema_id in scan.schemas else "",
            ch.message_encoding,
            counts.get(ch.id, 0),
        )
        for ch in scan.channels.values()
    ]
    metadata = {m.name: dict(m.metadata) for m in scan.metadata}
    problem = "" if scan.complete else f"incomplete: {scan.problem}; run `quill recordings repair`"
    return RecordingInfo(
        path,
        scan.size,
        scan.complete,
        scan.messages,
        scan.first_ns or 0,
        scan.last_ns or 0,
        channels,
        metadata,
        problem,
    )


def recording_info(path: Path) -> RecordingInfo:
    """Summary of `path`, from its index when complete, else by scanning its intact part.

    RepairError (one line naming the file) when it is no recording at all."""
    path = Path(path)
    check_file(path)
    try:
        return _from_summary(path) or _from_scan(path)
    except RepairError:
        raise
    except Exception as exc:  # a damaged file the mcap library trips over
        raise RepairError(f"{path}: unreadable ({type(exc).__name__}: {exc})"[:500]) from None


def list_recordings(folder: Path) -> tuple[list[RecordingInfo], list[str]]:
    """Every `*.mcap` in `folder`, oldest name first, and one line per file that is not one."""
    folder = Path(folder)
    if not folder.is_dir():
        raise RepairError(
            f"{folder}: is not a folder" if folder.exists() else f"{folder}: no such folder"
        )
    infos, problems = [], []
    for p in sorted(folder.glob("*.mcap")):
        try:
            infos.append(recording_info(p))
        except RepairError as exc:
            problems.append(str(exc))
    return infos, problems


def messages(path: Path) -> Iterator[tuple[Channel, Message]]:
    """(channel, message) of `path` in log-time order; of an incomplete file, its intact part.

    RepairError (naming the file) when it is no recording or its index lies about it."""
    check_file(path)
    with open(path, "rb") as stream:
        try:
            reader = make_reader(stream)
            indexed = reader.get_summary() is not None
        except Exception:  # no footer: a truncated file
            indexed = False
        if indexed:
            items = reader.iter_messages(log_time_order=True)
            while True:
                try:
                    _schema, channel, message = next(items)
                except StopIteration:
                    return
                except Exception as exc:
                    raise RepairError(
                        f"{path}: damaged ({type(exc).__name__}: {exc}); "
                        "try `quill recordings repair`"[:500]
                    ) from None
                yield channel, message
    scan, records = scan_records(Path(path))
    for record in records:
        if isinstance(record, Message) and record.channel_id in scan.channels:
            yield scan.channels[record.channel_id], record

"""What is in a recording (`quill recordings info`) and in a folder of them (`... list`)."""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from mcap.reader import make_reader
from mcap.records import Channel, Message

from services.recorder.repair import scan_records
from services.recorder.session import META_SESSION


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


def _from_summary(path: Path) -> RecordingInfo | None:
    with open(path, "rb") as stream:
        reader = make_reader(stream)
        try:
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
    """Summary of `path`, from its index when complete, else by scanning its intact part."""
    path = Path(path)
    return _from_summary(path) or _from_scan(path)


def list_recordings(folder: Path) -> list[RecordingInfo]:
    """Every `*.mcap` in `folder`, oldest name first."""
    return [recording_info(p) for p in sorted(Path(folder).glob("*.mcap"))]


def messages(path: Path) -> Iterator[tuple[Channel, Message]]:
    """(channel, message) of `path` in log-time order; of an incomplete file, its intact part."""
    with open(path, "rb") as stream:
        reader = make_reader(stream)
        try:
            indexed = reader.get_summary() is not None
        except Exception:  # no footer: a truncated file
            indexed = False
        if indexed:
            for _schema, channel, message in reader.iter_messages(log_time_order=True):
                yield channel, message
            return
    scan, records = scan_records(Path(path))
    for record in records:
        if isinstance(record, Message) and record.channel_id in scan.channels:
            yield scan.channels[record.channel_id], record

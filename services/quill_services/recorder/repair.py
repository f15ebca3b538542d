"""Salvage a truncated or damaged MCAP file: every complete, intact chunk into a new valid file.

`scan_records` walks the records in file order and stops at the first incomplete or corrupt one;
what it could not read is described in the `Scan` (bytes, and the time span of a partial chunk
when its header survived). `repair` writes what was salvaged with the same channels, schemas and
metadata, recomputes the snapshot versions seen, and adds a `quill.repair` metadata record.
"""

from __future__ import annotations

import contextlib
import io
import json
import struct
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import BinaryIO

from mcap.data_stream import ReadDataStream
from mcap.opcode import Opcode
from mcap.records import (
    Channel,
    Chunk,
    DataEnd,
    Footer,
    Header,
    McapRecord,
    Message,
    Metadata,
    Schema,
)
from mcap.stream_reader import breakup_chunk
from quill.errors import QuillError

from quill_services.recorder.mcap_writer import MAGIC, McapWriter
from quill_services.recorder.session import META_SNAPSHOTS, SnapshotTracker

_HEAD = struct.Struct("<BQ")
_CHUNK_TIMES = struct.Struct("<QQ")
_PARSERS = {
    Opcode.HEADER: Header.read,
    Opcode.SCHEMA: Schema.read,
    Opcode.CHANNEL: Channel.read,
    Opcode.CHUNK: Chunk.read,
    Opcode.METADATA: Metadata.read,
    Opcode.DATA_END: DataEnd.read,
    Opcode.FOOTER: Footer.read,
}


class RepairError(QuillError, ValueError):
    """The file cannot be salvaged at all (not MCAP) or the output exists."""

    code = "repair_failed"


@dataclass
class Scan:
    """What a sequential read of an MCAP file found."""

    path: Path
    size: int
    good_bytes: int = 0  # bytes up to the end of the last intact record
    chunks: int = 0
    messages: int = 0
    complete: bool = False  # a footer was reached
    problem: str = ""
    lost_span_ns: tuple[int, int] | None = None  # log times covered by a partial chunk
    first_ns: int | None = None
    last_ns: int | None = None
    schemas: dict[int, Schema] = field(default_factory=dict)
    channels: dict[int, Channel] = field(default_factory=dict)
    metadata: list[Metadata] = field(default_factory=list)

    @property
    def lost_bytes(self) -> int:
        return self.size - self.good_bytes if not self.complete else 0


def _note_partial_chunk(scan: Scan, body: bytes) -> None:
    if len(body) >= _CHUNK_TIMES.size:
        scan.lost_span_ns = _CHUNK_TIMES.unpack_from(body)


def _messages_of(scan: Scan, chunk: Chunk) -> list[Message]:
    out = []
    for record in breakup_chunk(chunk, validate_crc=True):
        if isinstance(record, Schema):
            scan.schemas[record.id] = record
        elif isinstance(record, Channel):
            scan.channels[record.id] = record
        elif isinstance(record, Message):
            out.append(record)
    return out


def _count(scan: Scan, messages: list[Message]) -> None:
    scan.chunks += 1
    scan.messages += len(messages)
    for m in messages:
        scan.first_ns = m.log_time if scan.first_ns is None else min(scan.first_ns, m.log_time)
        scan.last_ns = m.log_time if scan.last_ns is None else max(scan.last_ns, m.log_time)


def _records(stream: BinaryIO, scan: Scan) -> Iterator[McapRecord]:
    """Yield intact records (messages of intact chunks) until the first damaged one."""
    pos = len(MAGIC)
    while pos < scan.size:
        head = stream.read(_HEAD.size)
        if len(head) < _HEAD.size:
            scan.problem = f"file ends inside a record header at byte {pos}"
            return
        opcode, length = _HEAD.unpack(head)
        if pos + _HEAD.size + length > scan.size:
            body = stream.read(64)
            if opcode == Opcode.CHUNK:
                _note_partial_chunk(scan, body)
            scan.problem = f"record at byte {pos} is cut short (an incomplete chunk or record)"
            return
        body = stream.read(length)
        try:
            record = _parse(scan, opcode, body)
        except Exception as exc:
            if opcode == Opcode.CHUNK:
                _note_partial_chunk(scan, body)
            scan.problem = f"record at byte {pos} is damaged ({type(exc).__name__}: {exc})"
            return
        pos += _HEAD.size + length
        scan.good_bytes = pos
        if isinstance(record, list):
            yield from record
        elif record is not None:
            yield record
        if isinstance(record, Footer):
            scan.complete = stream.read(len(MAGIC)) == MAGIC
            scan.good_bytes = scan.size if scan.complete else pos
            if not scan.complete:
                scan.problem = "the footer is not followed by the closing magic bytes"
            return
    scan.problem = f"the file ends at byte {pos} without a footer (the writer never finished it)"


def _parse(scan: Scan, opcode: int, body: bytes) -> McapRecord | list[Message] | None:
    parser = _PARSERS.get(opcode)
    if parser is None:
        return None  # indexes, statistics, ...: rebuilt by the writer
    record = parser(ReadDataStream(io.BytesIO(body)))
    if isinstance(record, Chunk):
        messages = _messages_of(scan, record)
        _count(scan, messages)
        return messages
    if isinstance(record, Schema):
        scan.schemas[record.id] = record
    elif isinstance(record, Channel):
        scan.channels[record.id] = record
    elif isinstance(record, Metadata):
        scan.metadata.append(record)
    return record


def scan_records(path: Path) -> tuple[Scan, Iterator[McapRecord]]:
    """Open `path` and return its Scan (filled while iterating) and the record iterator."""
    path = Path(path)
    scan = Scan(path=path, size=path.stat().st_size)
    stream = open(path, "rb")  # noqa: SIM115 - closed when the iterator ends

    def iterate() -> Iterator[McapRecord]:
        with stream:
            if stream.read(len(MAGIC)) != MAGIC:
                raise RepairError(f"{path} is not an MCAP file (bad magic)")
            scan.good_bytes = len(MAGIC)
            yield from _records(stream, scan)

    return scan, iterate()


def scan_file(path: Path) -> Scan:
    """Read the whole file once and report what is intact."""
    result, records = scan_records(path)
    for _ in records:
        pass
    return result


def default_output(path: Path) -> Path:
    path = Path(path)
    return path.with_name(f"{path.stem}.repaired.mcap")


@dataclass
class RepairReport:
    """Result of one repair: where it went and what was lost."""

    source: Path
    output: Path
    scan: Scan

    def summary(self) -> str:
        s = self.scan
        lines = [f"salvaged {s.messages} messages in {s.chunks} complete chunks -> {self.output}"]
        if s.complete:
            lines.append("the source was complete; nothing was lost")
        else:
            lines.append(f"lost {s.lost_bytes} bytes at the end ({s.problem})")
            if s.lost_span_ns:
                start, end = s.lost_span_ns
                span = (end - start) / 1e9
                lines.append(f"the incomplete chunk held messages logged over {span:.3f} s")
            if s.last_ns is not None:
                lines.append(f"last salvaged message logged at {s.last_ns / 1e9:.3f} (UNIX s)")
        return "\n".join(lines)


def _copy(records: Iterator[McapRecord], writer: McapWriter, scan: Scan) -> SnapshotTracker:
    schema_ids: dict[int, int] = {}
    channel_ids: dict[int, int] = {}
    snapshots = SnapshotTracker()
    for record in records:
        if isinstance(record, Schema) and record.id not in schema_ids:
            schema_ids[record.id] = writer.add_schema(record.name, record.encoding, record.data)
        elif isinstance(record, Channel) and record.id not in channel_ids:
            channel_ids[record.id] = writer.add_channel(
                record.topic,
                record.message_encoding,
                schema_ids.get(record.schema_id, 0),
                record.metadata,
            )
        elif isinstance(record, Metadata) and record.name != META_SNAPSHOTS:
            writer.add_metadata(record.name, record.metadata)
        elif isinstance(record, Message) and record.channel_id in channel_ids:
            writer.add_message(
                channel_ids[record.channel_id],
                record.log_time,
                record.publish_time,
                record.data,
                record.sequence,
            )
            topic = scan.channels[record.channel_id].topic
            if topic.startswith("quill/model/"):
                with contextlib.suppress(ValueError):
                    snapshots.observe(topic, json.loads(record.data))
    return snapshots


def repair(path: Path, output: Path | None = None) -> RepairReport:
    """Write every intact record of `path` to `output` (default `<stem>.repaired.mcap`)."""
    path = Path(path)
    output = Path(output) if output else default_output(path)
    result, records = scan_records(path)
    try:
        out = open(output, "xb")  # noqa: SIM115
    except FileExistsError:
        raise RepairError(f"{output} exists; remove it or pass another --out") from None
    with out:
        writer = McapWriter(out, library="quill repair")
        writer.start()
        snapshots = _copy(records, writer, result)
        writer.add_metadata(META_SNAPSHOTS, snapshots.as_metadata())
        writer.add_metadata(
            "quill.repair",
            {
                "source": str(path),
                "salvaged_messages": str(result.messages),
                "salvaged_chunks": str(result.chunks),
                "lost_bytes": str(result.lost_bytes),
                "problem": result.problem or "none",
            },
        )
        writer.finish()
    return RepairReport(source=path, output=output, scan=result)

"""Append-only MCAP writer: zstd chunks bounded in size, flushed on demand, fast message path.

Messages are packed straight into the open chunk (no per-message objects), so the recorder keeps
up with tens of thousands of messages per second. Schema, channel and metadata records go to the
data section as soon as they are added, before any chunk that refers to them, so every complete
chunk of a truncated file can be read back (see `repair`). The rare records use mcap's own
record classes; readers are mcap's (`mcap.reader.make_reader`).
"""

from __future__ import annotations

import struct
import sys
import zlib
from array import array
from typing import BinaryIO

import zstandard
from mcap.data_stream import RecordBuilder
from mcap.opcode import Opcode
from mcap.records import (
    Channel,
    Chunk,
    ChunkIndex,
    DataEnd,
    Footer,
    Header,
    McapRecord,
    Metadata,
    MetadataIndex,
    Schema,
    Statistics,
    SummaryOffset,
)

MAGIC = bytes([137, 77, 67, 65, 80, 48, 13, 10])
_MESSAGE = struct.Struct("<BQHIQQ")  # opcode, length, channel, sequence, log, publish
_MESSAGE_FIXED = 2 + 4 + 8 + 8
_INDEX_HEAD = struct.Struct("<BQHI")  # opcode, length, channel, records byte length
_NO_TIME = 2**64 - 1


def _encode(record: McapRecord) -> bytes:
    builder = RecordBuilder()
    record.write(builder)
    return builder.end()


class McapWriter:
    """Write one MCAP file to `stream` (which the caller opens and closes)."""

    def __init__(
        self, stream: BinaryIO, chunk_bytes: int = 1024 * 1024, library: str = "quill"
    ) -> None:
        self._out = stream
        self._chunk_bytes = chunk_bytes
        self._library = library
        self._zstd = zstandard.ZstdCompressor(level=3)
        self._pos = 0
        self._buf = bytearray()
        self._index: dict[int, array] = {}
        self._tmin, self._tmax = _NO_TIME, 0
        self._schemas: list[Schema] = []
        self._channels: list[Channel] = []
        self._chunk_indexes: list[ChunkIndex] = []
        self._metadata_indexes: list[MetadataIndex] = []
        self._counts: dict[int, int] = {}
        self._first, self._last = _NO_TIME, 0
        self.message_count = 0
        self.finished = False

    @property
    def bytes_written(self) -> int:
        """Bytes handed to the stream so far (the open chunk not included)."""
        return self._pos

    @property
    def chunk_count(self) -> int:
        return len(self._chunk_indexes)

    def _write(self, data: bytes | bytearray) -> None:
        self._out.write(data)
        self._pos += len(data)

    def start(self, profile: str = "") -> None:
        self._write(MAGIC)
        self._write(_encode(Header(profile=profile, library=self._library)))

    def add_schema(self, name: str, encoding: str, data: bytes) -> int:
        schema = Schema(id=len(self._schemas) + 1, name=name, encoding=encoding, data=data)
        self._schemas.append(schema)
        self._write(_encode(schema))
        return schema.id

    def add_channel(
        self, topic: str, message_encoding: str, schema_id: int, metadata: dict[str, str]
    ) -> int:
        channel = Channel(
            id=len(self._channels) + 1,
            topic=topic,
            message_encoding=message_encoding,
            schema_id=schema_id,
            metadata=dict(metadata),
        )
        self._channels.append(channel)
        self._counts[channel.id] = 0
        self._write(_encode(channel))
        return channel.id

    def add_metadata(self, name: str, data: dict[str, str]) -> None:
        offset = self._pos
        record = _encode(Metadata(name=name, metadata=dict(data)))
        self._write(record)
        self._metadata_indexes.append(MetadataIndex(offset=offset, length=len(record), name=name))

    def add_message(
        self, channel_id: int, log_time: int, publish_time: int, data: bytes, sequence: int = 0
    ) -> None:
        """Append one message to the open chunk; closes the chunk when it is full."""
        buf = self._buf
        index = self._index.get(channel_id)
        if index is None:
            index = self._index[channel_id] = array("Q")
        index.append(log_time)
        index.append(len(buf))
        buf += _MESSAGE.pack(
            5,
            _MESSAGE_FIXED + len(data),
            channel_id,
            sequence & 0xFFFFFFFF,
            log_time,
            publish_time,
        )
        buf += data
        if log_time < self._tmin:
            self._tmin = log_time
        if log_time > self._tmax:
            self._tmax = log_time
        self._counts[channel_id] += 1
        self.message_count += 1
        if len(buf) >= self._chunk_bytes:
            self._close_chunk()

    def _close_chunk(self) -> None:
        if not self._buf:
            return
        data = bytes(self._buf)
        packed = self._zstd.compress(data)
        chunk = Chunk(
            compression="zstd",
            data=packed,
            message_start_time=self._tmin,
            message_end_time=self._tmax,
            uncompressed_crc=zlib.crc32(data),
            uncompressed_size=len(data),
        )
        start = self._pos
        encoded = _encode(chunk)
        index_start = start + len(encoded)
        indexes, offsets = bytearray(), {}
        for channel_id, entries in self._index.items():
            if sys.byteorder != "little":
                entries.byteswap()
            body = entries.tobytes()
            offsets[channel_id] = index_start + len(indexes)
            indexes += _INDEX_HEAD.pack(7, 6 + len(body), channel_id, len(body))
            indexes += body
        self._write(encoded + indexes)  # one write: a chunk is on disk whole or not at all
        self._chunk_indexes.append(
            ChunkIndex(
                message_start_time=self._tmin,
                message_end_time=self._tmax,
                chunk_start_offset=start,
                chunk_length=len(encoded),
                message_index_offsets=offsets,
                message_index_length=len(indexes),
                compression="zstd",
                compressed_size=len(packed),
                uncompressed_size=len(data),
            )
        )
        self._first, self._last = min(self._first, self._tmin), max(self._last, self._tmax)
        self._buf = bytearray()
        self._index = {}
        self._tmin, self._tmax = _NO_TIME, 0

    def flush(self) -> None:
        """Close the open chunk (if any) and flush the stream: a crash after this loses nothing."""
        self._close_chunk()
        self._out.flush()

    def _statistics(self) -> Statistics:
        return Statistics(
            message_count=self.message_count,
            schema_count=len(self._schemas),
            channel_count=len(self._channels),
            attachment_count=0,
            metadata_count=len(self._metadata_indexes),
            chunk_count=len(self._chunk_indexes),
            message_start_time=0 if self.message_count == 0 else self._first,
            message_end_time=self._last,
            channel_message_counts=dict(self._counts),
        )

    def finish(self) -> None:
        """Write the summary section and footer; the file is then complete and indexed."""
        self._close_chunk()
        self._write(_encode(DataEnd(data_section_crc=0)))
        summary_start = self._pos
        summary = bytearray()
        offsets: list[SummaryOffset] = []
        groups = (
            (Opcode.SCHEMA, self._schemas),
            (Opcode.CHANNEL, self._channels),
            (Opcode.STATISTICS, [self._statistics()]),
            (Opcode.CHUNK_INDEX, self._chunk_indexes),
            (Opcode.METADATA_INDEX, self._metadata_indexes),
        )
        for opcode, records in groups:
            if not records:
                continue
            start = len(summary)
            for record in records:
                summary += _encode(record)
            offsets.append(SummaryOffset(opcode, summary_start + start, len(summary) - start))
        offset_start = summary_start + len(summary)
        for offset in offsets:
            summary += _encode(offset)
        footer_head = struct.pack("<BQQQ", Opcode.FOOTER, 20, summary_start, offset_start)
        crc = zlib.crc32(footer_head, zlib.crc32(summary))
        footer = _encode(Footer(summary_start, offset_start, crc))
        self._write(bytes(summary) + footer + MAGIC)
        self._out.flush()
        self.finished = True

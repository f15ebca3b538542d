"""One recording file: naming, channels per key and schema, metadata, snapshot versions seen.

Channels: a key's messages with a known `schema` go on a channel with that model's JSON Schema
(`jsonschema` / `json`); payloads that are JSON without a known schema go on a schema-less
`json` channel, anything else on a schema-less `application/octet-stream` channel (same topic).
"""

from __future__ import annotations

import contextlib
import json
import os
import secrets
import socket
from dataclasses import dataclass, field
from datetime import UTC, datetime
from importlib import metadata as importlib_metadata
from pathlib import Path
from typing import Any, BinaryIO

from quill.messages.base import MAX_SNAPSHOT_MESSAGE_BYTES

from quill_services.recorder.mcap_writer import McapWriter
from quill_services.recorder.registry import message_types, schema_bytes

RAW_JSON = "json"
RAW_BYTES = "application/octet-stream"
RAW_REASON = {RAW_JSON: "JSON without a known quill schema", RAW_BYTES: "not JSON"}
SNAPSHOT_PREFIX = "quill/model/"
SNAPSHOT_FIELDS = (
    "char",
    "version",
    "snapshot_version",
    "hash",
    "content_hash",
    "sha256",
    "created",
    "trained_at",
    "n_demos",
)
MAX_SNAPSHOTS_PER_KEY = 64
META_SESSION = "quill.session"
META_SNAPSHOTS = "quill.snapshots"
META_STATS = "quill.stats"


def quill_version() -> str:
    try:
        return importlib_metadata.version("quill-handwriting")
    except importlib_metadata.PackageNotFoundError:
        return "unknown"


def new_session_id() -> str:
    return secrets.token_hex(6)


def file_name(session_id: str, part: int, started: datetime) -> str:
    """`quill-<UTC time>-<session>-<part>.mcap`: sortable and unique per session and part."""
    return f"quill-{started:%Y%m%dT%H%M%S.%f}Z-{session_id}-{part:03d}.mcap"


def classify(payload: bytes) -> tuple[str, Any]:
    """(schema name | RAW_JSON | RAW_BYTES, decoded JSON or None) of one payload."""
    if len(payload) > MAX_SNAPSHOT_MESSAGE_BYTES:  # the largest message quill sends
        return RAW_BYTES, None
    try:
        obj = json.loads(payload)
    except ValueError:  # includes UnicodeDecodeError
        return RAW_BYTES, None
    if isinstance(obj, dict):
        name = obj.get("schema")
        model = message_types().get(name) if isinstance(name, str) else None
        if model is not None and obj.get("schema_version") == model.SCHEMA_VERSION:
            return name, obj
    return RAW_JSON, obj


@dataclass
class SnapshotTracker:
    """Model snapshot versions seen on `quill/model/<char>`, distinct, in order of arrival."""

    seen: dict[str, list[dict[str, Any]]] = field(default_factory=dict)

    def observe(self, key: str, obj: Any) -> None:
        if not key.startswith(SNAPSHOT_PREFIX) or not isinstance(obj, dict):
            return
        summary = {k: obj[k] for k in SNAPSHOT_FIELDS if isinstance(obj.get(k), str | int)}
        summary["schema"] = obj.get("schema", "")
        versions = self.seen.setdefault(key, [])
        if summary not in versions and len(versions) < MAX_SNAPSHOTS_PER_KEY:
            versions.append(summary)

    def as_metadata(self) -> dict[str, str]:
        return {key: json.dumps(v, sort_keys=True) for key, v in sorted(self.seen.items())}


class RecordingFile:
    """An open MCAP file of one session part; `add` records, `close` finishes it."""

    def __init__(
        self,
        stream: BinaryIO,
        path: Path,
        session_id: str,
        part: int,
        chunk_bytes: int,
        info: dict[str, str],
    ) -> None:
        self.path, self.session_id, self.part = path, session_id, part
        self._stream = stream
        library = f"quill {quill_version()}"
        self.writer = McapWriter(stream, chunk_bytes=chunk_bytes, library=library)
        self.snapshots = SnapshotTracker()
        self._channels: dict[tuple[str, str], int] = {}
        self._schemas: dict[str, int] = {}
        self._sequence: dict[int, int] = {}
        self.raw = 0
        self.writer.start(profile="")
        self.writer.add_metadata(META_SESSION, info)
        self.writer.flush()

    @classmethod
    def create(
        cls, folder: Path, session_id: str, part: int, chunk_bytes: int, info: dict[str, Any]
    ) -> RecordingFile:
        """Create a new file in `folder` (never overwriting one); raises OSError."""
        folder.mkdir(parents=True, exist_ok=True)
        started = datetime.now(UTC)
        path = folder / file_name(session_id, part, started)
        stream = open(path, "xb", buffering=256 * 1024)  # noqa: SIM115 - owned by the file
        meta = {
            "session_id": session_id,
            "part": str(part),
            "quill_version": quill_version(),
            "started": started.isoformat(),
            "host": socket.gethostname(),
            "pid": str(os.getpid()),
        }
        meta.update({k: v if isinstance(v, str) else json.dumps(v) for k, v in info.items()})
        try:
            return cls(stream, path, session_id, part, chunk_bytes, meta)
        except BaseException:
            stream.close()
            raise

    def _channel(self, key: str, kind: str) -> int:
        channel = self._channels.get((key, kind))
        if channel is not None:
            return channel
        if kind in RAW_REASON:
            channel = self.writer.add_channel(key, kind, 0, {"quill.payload": RAW_REASON[kind]})
        else:
            schema = self._schemas.get(kind)
            if schema is None:
                schema = self._schemas[kind] = self.writer.add_schema(
                    kind, "jsonschema", schema_bytes(kind)
                )
            version = str(message_types()[kind].SCHEMA_VERSION)
            channel = self.writer.add_channel(key, "json", schema, {"schema_version": version})
        self._channels[(key, kind)] = channel
        self._sequence[channel] = 0
        return channel

    def add(self, key: str, payload: bytes, log_ns: int, publish_ns: int) -> None:
        """Record one sample on its channel (created on first use)."""
        kind, obj = classify(payload)
        if kind in RAW_REASON:
            self.raw += 1
        if key.startswith(SNAPSHOT_PREFIX):
            self.snapshots.observe(key, obj)
        channel = self._channel(key, kind)
        seq = self._sequence[channel] = self._sequence[channel] + 1
        self.writer.add_message(channel, log_ns, publish_ns, payload, seq)

    def flush(self) -> None:
        self.writer.flush()

    def close(self, stats: dict[str, Any]) -> None:
        """Write snapshot versions and statistics, the summary and footer; close the file."""
        try:
            self.writer.flush()
            self.writer.add_metadata(META_SNAPSHOTS, self.snapshots.as_metadata())
            self.writer.add_metadata(
                META_STATS,
                {k: str(v) for k, v in stats.items()} | {"stopped": datetime.now(UTC).isoformat()},
            )
            self.writer.finish()
            self._stream.flush()
            os.fsync(self._stream.fileno())
        finally:
            self._stream.close()

    def abandon(self) -> None:
        """Close the stream after a write error without finishing (repair can salvage it)."""
        with contextlib.suppress(OSError):
            self._stream.close()

"""One recording file: naming, channels per key and schema, metadata, snapshot versions seen.

Channels: a key's messages with a known `schema` go on a channel with that model's JSON Schema
(`jsonschema` / `json`); payloads that are JSON without a known schema go on a schema-less
`json` channel, anything else on a schema-less `application/octet-stream` channel (same topic).

What is not recorded verbatim:
- model snapshots (`quill/model/<c>`): a `quill.SnapshotRef` (character, version, content
  hash, size) on the same topic, never the model itself; the versions seen are also in the
  `quill.snapshots` metadata;
- demonstrations (`quill/demo/<c>`): children's handwriting with their names. Unless the
  recorder's `demos` setting is `full` (QUILL_RECORD_DEMOS=full), a `quill.DemoSummary` on the
  same topic: character, stroke and point counts, source and request id; no strokes, no
  writer name, no note.
Log time is the receive time, except for the controller's samples paced in real time: their
`stamp_ns` (the robot's clock; quill.messages.controller), when within 5 s of the receive time.
Besides, the Foxglove views of `foxglove_views` are written on their own channels, and every
recorded message's request id is indexed, so a control can wait for given messages
(`RecordedMark`, see quill.messages.recorder).
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import os
import secrets
import socket
from collections import OrderedDict
from dataclasses import dataclass, field
from datetime import UTC, datetime
from importlib import metadata as importlib_metadata
from pathlib import Path
from typing import Any, BinaryIO

import zenoh
from quill import keys
from quill.messages.base import MAX_SNAPSHOT_MESSAGE_BYTES
from quill.messages.demo import DemoSummary
from quill.messages.recorder import RecordedMark, SnapshotRef

from quill_services.recorder.foxglove_views import DERIVED, FoxgloveViews, RawJson
from quill_services.recorder.mcap_writer import McapWriter
from quill_services.recorder.registry import message_types, schema_bytes

RAW_JSON = "json"
RAW_BYTES = "application/octet-stream"
RAW_REASON = {RAW_JSON: "JSON without a known quill schema", RAW_BYTES: "not JSON"}
SNAPSHOT_PREFIX = "quill/model/"
DEMO_PREFIX = "quill/demo/"
# the controller's paced samples carry their robot-clock time (`stamp_ns`): their log time
STAMPED = frozenset(
    {
        "quill.controller.PenState",
        "quill.controller.JointState",
        "quill.controller.Ink",
        "quill.controller.LinkFrames",
    }
)
MAX_STAMP_SKEW_NS = 5_000_000_000  # a stamp further than this from the receive time is ignored
MAX_INDEXED_IDS = 65536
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


def request_id_of(obj: Any) -> str:
    """The request id a message carries: its own, or its request's (an `Event`)."""
    if not isinstance(obj, dict):
        return ""
    rid = obj.get("request_id")
    if not rid:
        request = obj.get("request")
        rid = request.get("request_id") if isinstance(request, dict) else ""
    return rid if isinstance(rid, str) else ""


def snapshot_ref(payload: bytes, obj: Any) -> bytes:
    """What is recorded for a snapshot on `quill/model/<c>`: which one, not the model."""
    doc = obj if isinstance(obj, dict) else {}

    def pick(name: str, kind: type, default: Any) -> Any:
        value = doc.get(name)
        return value if isinstance(value, kind) and not isinstance(value, bool) else default

    digest = pick("hash", str, "")
    if len(digest) != 64:
        digest = hashlib.sha256(payload).hexdigest()
    char = pick("char", str, "")
    return SnapshotRef(
        char=char if len(char) == 1 else "",
        version=pick("version", int, 0),
        hash=digest,
        n_train=pick("n_train", int, 0),
        created=float(pick("created", int | float, 0.0)),
        schema_of=pick("schema", str, "")[:128],
        payload_bytes=len(payload),
    ).to_json()


def demo_summary(key: str, obj: Any) -> bytes:
    """What is recorded for a demonstration by default: counts and provenance, no strokes,
    no writer name (see the module docstring)."""
    doc = obj if isinstance(obj, dict) else {}
    try:
        char = keys.char_of(key)
    except keys.KeyExprError:
        char = ""
    strokes = doc.get("strokes") if isinstance(doc.get("strokes"), list) else []
    points = sum(len(s.get("x", ())) for s in strokes if isinstance(s, dict))
    source = doc.get("source") if isinstance(doc.get("source"), str) else ""
    rid = doc.get("request_id") if isinstance(doc.get("request_id"), str) else ""
    return DemoSummary(
        char=char if len(char) == 1 else "",
        source=source[:32],
        request_id=rid[:64],
        n_strokes=len(strokes),
        n_points=points,
    ).to_json()


class RequestIndex:
    """Keys on which each recent request id was recorded (bounded, oldest ids forgotten)."""

    def __init__(self, limit: int = MAX_INDEXED_IDS) -> None:
        self.limit = limit
        self._keys: OrderedDict[str, set[str]] = OrderedDict()

    def add(self, request_id: str, key: str) -> None:
        seen = self._keys.get(request_id)
        if seen is None:
            seen = self._keys[request_id] = set()
            if len(self._keys) > self.limit:
                self._keys.popitem(last=False)
        seen.add(key)

    def seen(self, request_id: str, expr: zenoh.KeyExpr) -> bool:
        return any(expr.includes(k) for k in self._keys.get(request_id, ()))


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
        demos: str = "summary",
    ) -> None:
        self.path, self.session_id, self.part = path, session_id, part
        self.demos = demos
        self.views = FoxgloveViews()
        self.ids = RequestIndex()
        self._counts: dict[str, int] = {}  # messages per topic (derived views not included)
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
        cls,
        folder: Path,
        session_id: str,
        part: int,
        chunk_bytes: int,
        info: dict[str, Any],
        demos: str = "summary",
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
            return cls(stream, path, session_id, part, chunk_bytes, meta, demos)
        except BaseException:
            stream.close()
            raise

    def _channel(self, key: str, kind: str, meta: dict[str, str] | None = None) -> int:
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
            metadata = {"schema_version": version, **(meta or {})}
            channel = self.writer.add_channel(key, "json", schema, metadata)
        self._channels[(key, kind)] = channel
        self._sequence[channel] = 0
        return channel

    def _protobuf_channel(self, key: str, message: Any) -> int:
        schema_of = type(message).get_schema()
        kind = schema_of.name
        channel = self._channels.get((key, kind))
        if channel is not None:
            return channel
        schema = self._schemas.get(kind)
        if schema is None:
            schema = self._schemas[kind] = self.writer.add_schema(
                kind, schema_of.encoding, bytes(schema_of.data)
            )
        channel = self.writer.add_channel(key, "protobuf", schema, dict(DERIVED))
        self._channels[(key, kind)] = channel
        self._sequence[channel] = 0
        return channel

    def _raw_json_channel(self, key: str, message: RawJson) -> int:
        channel = self._channels.get((key, message.schema_name))
        if channel is not None:
            return channel
        schema = self._schemas.get(message.schema_name)
        if schema is None:
            schema = self._schemas[message.schema_name] = self.writer.add_schema(
                message.schema_name, "jsonschema", message.schema
            )
        channel = self.writer.add_channel(key, "json", schema, dict(DERIVED))
        self._channels[(key, message.schema_name)] = channel
        self._sequence[channel] = 0
        return channel

    def _write(self, channel: int, log_ns: int, publish_ns: int, payload: bytes) -> None:
        seq = self._sequence[channel] = self._sequence[channel] + 1
        self.writer.add_message(channel, log_ns, publish_ns, payload, seq)

    def add(self, key: str, payload: bytes, log_ns: int, publish_ns: int) -> None:
        """Record one sample on its channel (created on first use), and its Foxglove views."""
        kind, obj = classify(payload)
        if kind in STAMPED:
            stamp = obj.get("stamp_ns")
            if isinstance(stamp, int) and stamp > 0 and abs(stamp - log_ns) < MAX_STAMP_SKEW_NS:
                log_ns = stamp
        if key.startswith(SNAPSHOT_PREFIX):
            self.snapshots.observe(key, obj)
            payload, kind = snapshot_ref(payload, obj), SnapshotRef.SCHEMA
        elif key.startswith(DEMO_PREFIX) and self.demos != "full":
            payload, kind = demo_summary(key, obj), DemoSummary.SCHEMA
        if kind in RAW_REASON:
            self.raw += 1
        self._write(self._channel(key, kind), log_ns, publish_ns, payload)
        self._counts[key] = self._counts.get(key, 0) + 1
        rid = request_id_of(obj)
        if rid:
            self.ids.add(rid, key)
        for view in self.views.derive(key, kind, obj, log_ns):
            if isinstance(view.message, RawJson):
                channel = self._raw_json_channel(view.topic, view.message)
                data = view.message.payload
            elif view.protobuf:
                channel = self._protobuf_channel(view.topic, view.message)
                data = view.message.encode()
            else:
                channel = self._channel(view.topic, view.message.SCHEMA, DERIVED)
                data = view.message.to_json()
            self._write(channel, log_ns, publish_ns, data)

    def recorded(self, mark: RecordedMark) -> bool:
        """Whether this file holds every message `mark` asks for."""
        expr = zenoh.KeyExpr(mark.key)
        if mark.count:
            count = sum(n for k, n in self._counts.items() if expr.includes(k))
            if count < mark.count:
                return False
        return all(self.ids.seen(rid, expr) for rid in mark.request_ids)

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

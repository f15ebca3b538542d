"""Model snapshots: a safe, versioned JSON document with base64 numeric arrays (never pickle).

Layout: {"format": "quill.snapshot", "format_version": 1, "char", "version", "created",
"params", "data_fingerprint", "n_train", "model": {...}, "arrays": {name: {dtype, shape, data}},
"hash"}. `hash` is sha256 over the canonical JSON (sorted keys, no spaces) of everything else;
decode() checks format, version, hash, dtypes and shapes before it builds anything.
"""

from __future__ import annotations

import base64
import hashlib
import json
import os
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from quill.errors import QuillError

FORMAT = "quill.snapshot"
FORMAT_VERSION = 1
MAX_SNAPSHOT_BYTES = 64 * 1024 * 1024
_DTYPES = {"<f8", "<f4", "<i8", "<i4", "|b1"}


class SnapshotError(QuillError, ValueError):
    """A snapshot is malformed, tampered with, truncated, or of an unknown version."""

    code = "bad_snapshot"


@dataclass(frozen=True)
class Snapshot:
    """Decoded snapshot: header fields plus the model's JSON state and its arrays."""

    char: str
    version: int
    created: float
    params: dict[str, Any]
    data_fingerprint: str
    n_train: int
    model: dict[str, Any]
    arrays: dict[str, np.ndarray]
    hash: str


def canonical(obj: Any) -> bytes:
    return json.dumps(obj, sort_keys=True, separators=(",", ":"), allow_nan=False).encode()


def _encode_array(a: np.ndarray) -> dict[str, Any]:
    a = np.ascontiguousarray(a)
    if a.dtype.kind == "f":
        a = a.astype("<f8")
    elif a.dtype.kind in "iu":
        a = a.astype("<i8")
    elif a.dtype.kind == "b":
        a = a.astype("|b1")
    else:
        raise SnapshotError(f"cannot store arrays of dtype {a.dtype}")
    return {
        "dtype": a.dtype.str,
        "shape": list(a.shape),
        "data": base64.b64encode(a.tobytes()).decode(),
    }


def _decode_array(name: str, d: Any) -> np.ndarray:
    if not isinstance(d, dict) or set(d) != {"dtype", "shape", "data"}:
        raise SnapshotError(f"array {name!r} must have exactly dtype, shape and data")
    if d["dtype"] not in _DTYPES:
        raise SnapshotError(f"array {name!r} has unsupported dtype {d['dtype']!r}")
    shape = d["shape"]
    if not isinstance(shape, list) or not all(isinstance(s, int) and s >= 0 for s in shape):
        raise SnapshotError(f"array {name!r} has an invalid shape {shape!r}")
    try:
        raw = base64.b64decode(d["data"], validate=True)
    except (ValueError, TypeError):
        raise SnapshotError(f"array {name!r} data is not valid base64") from None
    dtype = np.dtype(d["dtype"])
    if len(raw) != int(np.prod(shape)) * dtype.itemsize:
        raise SnapshotError(f"array {name!r}: {len(raw)} bytes do not fit shape {shape}")
    return np.frombuffer(raw, dtype=dtype).reshape(shape).copy()


def data_fingerprint(strokes: list[np.ndarray]) -> str:
    """sha256 of the training strokes, in order, as float64 bytes."""
    h = hashlib.sha256()
    for s in strokes:
        h.update(np.ascontiguousarray(s, dtype="<f8").tobytes())
    return h.hexdigest()


def encode(
    char: str,
    version: int,
    params: dict[str, Any],
    fingerprint: str,
    n_train: int,
    model: dict[str, Any],
    arrays: dict[str, np.ndarray],
    created: float | None = None,
) -> bytes:
    """Serialize to bytes (UTF-8 JSON) with the content hash filled in."""
    doc = {
        "format": FORMAT,
        "format_version": FORMAT_VERSION,
        "char": char,
        "version": version,
        "created": time.time() if created is None else created,
        "params": params,
        "data_fingerprint": fingerprint,
        "n_train": n_train,
        "model": model,
        "arrays": {k: _encode_array(v) for k, v in sorted(arrays.items())},
    }
    doc["hash"] = hashlib.sha256(canonical(doc)).hexdigest()
    return canonical(doc)


def decode(payload: bytes | str) -> Snapshot:
    """Parse and verify; raises SnapshotError naming what is wrong, never half-loads."""
    if len(payload) > MAX_SNAPSHOT_BYTES:
        raise SnapshotError(f"snapshot of {len(payload)} bytes exceeds {MAX_SNAPSHOT_BYTES}")
    try:
        doc = json.loads(payload)
    except (ValueError, UnicodeDecodeError) as exc:
        raise SnapshotError(f"snapshot is not valid JSON (truncated?): {exc}") from None
    if not isinstance(doc, dict) or doc.get("format") != FORMAT:
        raise SnapshotError(f"not a quill snapshot (format must be {FORMAT!r})")
    if doc.get("format_version") != FORMAT_VERSION:
        raise SnapshotError(
            f"snapshot format_version {doc.get('format_version')!r} is not supported "
            f"(this build reads {FORMAT_VERSION}); retrain with `quill train`"
        )
    claimed = doc.pop("hash", None)
    if claimed != hashlib.sha256(canonical(doc)).hexdigest():
        raise SnapshotError("snapshot hash mismatch: the file was modified or corrupted")
    need = {
        "char": str,
        "version": int,
        "created": (int, float),
        "params": dict,
        "data_fingerprint": str,
        "n_train": int,
        "model": dict,
        "arrays": dict,
    }
    for key, typ in need.items():
        if not isinstance(doc.get(key), typ):
            raise SnapshotError(f"snapshot field {key!r} is missing or of the wrong type")
    arrays = {k: _decode_array(k, v) for k, v in doc["arrays"].items()}
    return Snapshot(
        doc["char"],
        doc["version"],
        float(doc["created"]),
        doc["params"],
        doc["data_fingerprint"],
        doc["n_train"],
        doc["model"],
        arrays,
        claimed,
    )


def write_atomic(path: Path, payload: bytes) -> None:
    """Write via a temp file and os.replace, so a reader never sees a partial snapshot."""
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as fh:
            fh.write(payload)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise

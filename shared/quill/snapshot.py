"""Model snapshots: a small JSON header and raw little-endian arrays in one file (never pickle).

Layout (format_version 2): MAGIC (8 bytes), the header length (u32 little-endian), the header
(canonical JSON: sorted keys, no spaces), then the body: every array's raw little-endian bytes,
each at an 8-byte aligned offset, zstd-compressed (level 3: a quarter smaller). The header
holds {"format": "quill.snapshot", "format_version": 2, "char", "version", "created",
"params", "data_fingerprint", "n_train", "model": {...}, "arrays": {name: {dtype, shape,
offset}}, "compression": "zstd", "body_bytes" (compressed), "raw_bytes", "hash", "signature"}.
`hash` is sha256 over the canonical header without `hash` and `signature`, then the body as
stored; `decode()` checks it before it decompresses or reads anything, then the sizes, dtypes,
shapes and offsets.

`signature` (added by `sign`, optional) is {"alg": "ed25519", "key": key id, "value": base64}
over the canonical header without `signature` (so it covers the hash), then the body. The hash
alone has no key: anyone can recompute it; only the signature says the learner made the
snapshot. `verify(payload, verifier)` checks it before any field is looked at.

Format 1 (JSON with base64 arrays and the training letters themselves) is refused with an
`old_snapshot` error that says to retrain; nothing of it is read.
"""

from __future__ import annotations

import hashlib
import json
import os
import struct
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import zstandard

from quill.errors import QuillError
from quill.signing import ALGORITHM, Signer, Verifier

__all__ = [
    "FORMAT",
    "FORMAT_VERSION",
    "MAGIC",
    "MAX_SNAPSHOT_BYTES",
    "MAX_HEADER_BYTES",
    "SnapshotError",
    "OldSnapshotError",
    "SignatureError",
    "Snapshot",
    "canonical",
    "data_fingerprint",
    "encode",
    "split",
    "join",
    "seal",
    "sign",
    "is_signed",
    "verify",
    "decode",
    "write_atomic",
]

FORMAT = "quill.snapshot"
FORMAT_VERSION = 2
MAGIC = b"QUILLSNP"
MAX_SNAPSHOT_BYTES = 64 * 1024 * 1024
MAX_HEADER_BYTES = 4 * 1024 * 1024
_PREFIX = struct.Struct("<8sI")
_ALIGN = 8
_ZSTD_LEVEL = 3
_DTYPES = {"<f8", "<f4", "<i8", "<i4", "|b1"}


class SnapshotError(QuillError, ValueError):
    """A snapshot is malformed, tampered with, truncated, or of an unknown version."""

    code = "bad_snapshot"


class OldSnapshotError(SnapshotError):
    """A snapshot of format 1 (JSON holding the training letters): retrain it."""

    code = "old_snapshot"


class SignatureError(SnapshotError):
    """A snapshot is unsigned, or not signed by the trusted learner key."""

    code = "bad_signature"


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
    signed_by: str = ""  # key id of the signature (not verified by decode; see verify)
    n_bytes: int = 0  # size of the snapshot file


def canonical(obj: Any) -> bytes:
    return json.dumps(obj, sort_keys=True, separators=(",", ":"), allow_nan=False).encode()


def data_fingerprint(strokes: list[np.ndarray]) -> str:
    """sha256 of the training strokes, in order, as float64 bytes."""
    h = hashlib.sha256()
    for s in strokes:
        h.update(np.ascontiguousarray(s, dtype="<f8").tobytes())
    return h.hexdigest()


def _le(a: np.ndarray) -> np.ndarray:
    """The array as one of the stored dtypes, little-endian and contiguous (float32 stays)."""
    a = np.asarray(a)
    if a.dtype.kind == "f":
        a = a.astype("<f4" if a.dtype.itemsize == 4 else "<f8", copy=False)
    elif a.dtype.kind in "iu":
        a = a.astype("<i8", copy=False)
    elif a.dtype.kind == "b":
        a = a.astype("|b1", copy=False)
    else:
        raise SnapshotError(f"cannot store arrays of dtype {a.dtype}")
    return np.ascontiguousarray(a)


def _canonical_header(header: dict[str, Any], drop: tuple[str, ...]) -> bytes:
    try:
        return canonical({k: v for k, v in header.items() if k not in drop})
    except (ValueError, TypeError) as exc:  # NaN or infinities in a received header
        raise SnapshotError(f"snapshot header is not canonical JSON: {exc}") from None


def _hash(header: dict[str, Any], body: bytes | memoryview) -> str:
    h = hashlib.sha256(_canonical_header(header, ("hash", "signature")))
    h.update(body)
    return h.hexdigest()


def join(header: dict[str, Any], body: bytes | memoryview) -> bytes:
    """Snapshot bytes of a header and its body, as they are (nothing recomputed)."""
    head = canonical(header)
    pad = (-(_PREFIX.size + len(head))) % _ALIGN  # the body starts 8-byte aligned
    head += b" " * pad
    return _PREFIX.pack(MAGIC, len(head)) + head + bytes(body)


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
    """Serialize to snapshot bytes with the content hash filled in (float32 arrays are kept
    float32, other floats float64)."""
    index, chunks, offset = {}, [], 0
    for name, a in sorted(arrays.items()):
        a = _le(a)
        raw = a.tobytes()
        index[name] = {"dtype": a.dtype.str, "shape": list(a.shape), "offset": offset}
        pad = (-len(raw)) % _ALIGN
        chunks.append(raw + b"\0" * pad)
        offset += len(raw) + pad
    raw = b"".join(chunks)
    body = zstandard.ZstdCompressor(level=_ZSTD_LEVEL).compress(raw)
    header = {
        "format": FORMAT,
        "format_version": FORMAT_VERSION,
        "char": char,
        "version": version,
        "created": time.time() if created is None else created,
        "params": params,
        "data_fingerprint": fingerprint,
        "n_train": n_train,
        "model": model,
        "arrays": index,
        "compression": "zstd",
        "body_bytes": len(body),
        "raw_bytes": len(raw),
    }
    header["hash"] = _hash(header, body)
    return join(header, body)


def split(payload: bytes | bytearray | memoryview) -> tuple[dict[str, Any], memoryview]:
    """(header, body) of snapshot bytes: size, magic and header checked, nothing verified.

    A format 1 snapshot (a JSON document) raises OldSnapshotError."""
    if len(payload) > MAX_SNAPSHOT_BYTES:
        raise SnapshotError(f"snapshot of {len(payload)} bytes exceeds {MAX_SNAPSHOT_BYTES}")
    view = memoryview(payload).cast("B")
    if bytes(view[:1]) == b"{":
        raise OldSnapshotError(
            "an old-format snapshot (format_version 1: JSON holding the training letters), "
            "which this quill no longer reads; retrain it with `quill train ... --out DIR`"
        )
    if len(view) < _PREFIX.size or bytes(view[:8]) != MAGIC:
        raise SnapshotError(f"not a quill snapshot (it must start with {MAGIC!r})")
    _, n_head = _PREFIX.unpack_from(view)
    if n_head > MAX_HEADER_BYTES or _PREFIX.size + n_head > len(view):
        raise SnapshotError(f"snapshot header of {n_head} bytes does not fit (truncated?)")
    try:
        header = json.loads(bytes(view[_PREFIX.size : _PREFIX.size + n_head]))
    except (ValueError, UnicodeDecodeError) as exc:
        raise SnapshotError(f"snapshot header is not valid JSON: {exc}") from None
    if not isinstance(header, dict) or header.get("format") != FORMAT:
        raise SnapshotError(f"not a quill snapshot (format must be {FORMAT!r})")
    if header.get("format_version") != FORMAT_VERSION:
        raise SnapshotError(
            f"snapshot format_version {header.get('format_version')!r} is not supported "
            f"(this build reads {FORMAT_VERSION}); retrain it with `quill train ... --out DIR`"
        )
    return header, view[_PREFIX.size + n_head :]


def seal(header: dict[str, Any], body: bytes | memoryview) -> bytes:
    """Snapshot bytes of `header` (changed by the caller) and `body`, hash recomputed,
    unsigned."""
    header = {k: v for k, v in header.items() if k not in ("hash", "signature")}
    header["hash"] = _hash(header, body)
    return join(header, body)


def _signed_part(header: dict[str, Any], body: bytes | memoryview) -> bytes:
    return _canonical_header(header, ("signature",)) + bytes(body)


def sign(payload: bytes, signer: Signer) -> bytes:
    """The snapshot bytes `payload` with the signature of `signer` (replacing any other)."""
    try:
        header, body = split(payload)
    except SnapshotError as exc:
        raise SnapshotError(f"cannot sign: {exc}") from None
    value = signer.sign(_signed_part(header, body))
    header = {**header, "signature": {"alg": ALGORITHM, "key": signer.key_id, "value": value}}
    return join(header, body)


def is_signed(payload: bytes) -> bool:
    """Whether snapshot bytes carry a signature (not whether it verifies)."""
    try:
        header, _ = split(payload)
    except SnapshotError:
        return False
    return "signature" in header


def verify(payload: bytes, verifier: Verifier) -> None:
    """Raise SignatureError unless the snapshot bytes carry a signature of `verifier`'s key
    over their content. Looks at no other field first."""
    try:
        header, body = split(payload)
    except OldSnapshotError:
        raise
    except SnapshotError as exc:
        raise SignatureError(f"not a snapshot ({exc}); refused unverified") from None
    sig = header.get("signature")
    if sig is None:
        raise SignatureError("snapshot is not signed; only the learner's signed snapshots count")
    if not isinstance(sig, dict) or sig.get("alg") != ALGORITHM:
        raise SignatureError(f"snapshot signature is not an {ALGORITHM} signature")
    value = sig.get("value")
    if not isinstance(value, str) or not verifier.verify(_signed_part(header, body), value):
        who = sig.get("key") if isinstance(sig.get("key"), str) else "?"
        raise SignatureError(
            f"snapshot signature (key {who[:16]}) does not verify with the trusted learner key "
            f"{verifier.key_id}: forged, modified, or signed by another learner"
        )


def _array(name: str, d: Any, body: memoryview) -> np.ndarray:
    if not isinstance(d, dict) or set(d) != {"dtype", "shape", "offset"}:
        raise SnapshotError(f"array {name!r} must have exactly dtype, shape and offset")
    if d["dtype"] not in _DTYPES:
        raise SnapshotError(f"array {name!r} has unsupported dtype {d['dtype']!r}")
    shape, offset = d["shape"], d["offset"]
    if not isinstance(shape, list) or not all(
        isinstance(s, int) and not isinstance(s, bool) and s >= 0 for s in shape
    ):
        raise SnapshotError(f"array {name!r} has an invalid shape {shape!r}")
    if not isinstance(offset, int) or isinstance(offset, bool) or offset < 0 or offset % _ALIGN:
        raise SnapshotError(f"array {name!r} has an invalid offset {offset!r}")
    dtype = np.dtype(d["dtype"])
    n = int(np.prod(shape, dtype=np.int64)) * dtype.itemsize
    if offset + n > len(body):
        raise SnapshotError(f"array {name!r}: {n} bytes at {offset} run past the body")
    return np.frombuffer(body, dtype=dtype, count=n // dtype.itemsize, offset=offset).reshape(shape)


def _decompress(header: dict[str, Any], body: memoryview) -> memoryview:
    """The raw array bytes of a hash-checked body (SnapshotError if they are not what the
    header says)."""
    n = header["raw_bytes"]
    if header.get("compression") != "zstd":
        raise SnapshotError(f"unknown snapshot compression {header.get('compression')!r}")
    if not 0 <= n <= 4 * MAX_SNAPSHOT_BYTES:
        raise SnapshotError(f"snapshot arrays of {n} bytes exceed {4 * MAX_SNAPSHOT_BYTES}")
    try:
        raw = zstandard.ZstdDecompressor().decompress(body, max_output_size=n)
    except zstandard.ZstdError as exc:
        raise SnapshotError(f"snapshot body does not decompress: {exc}") from None
    if len(raw) != n:
        raise SnapshotError(f"snapshot arrays are {len(raw)} bytes, the header says {n}")
    return memoryview(raw)


def decode(payload: bytes, verifier: Verifier | None = None) -> Snapshot:
    """Parse and check; raises SnapshotError naming what is wrong, never half-loads.

    With `verifier`, the signature is checked first (SignatureError if it is missing or not
    of that key); without, a signature present is kept but not checked. The content hash is
    checked before anything is decompressed or read. Arrays are read-only.
    """
    if verifier is not None:
        verify(payload, verifier)
    header, body = split(payload)
    signature = header.get("signature")
    signed_by = signature.get("key", "") if isinstance(signature, dict) else ""
    claimed = header.get("hash")
    if claimed != _hash(header, body):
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
        "body_bytes": int,
        "raw_bytes": int,
    }
    for key, typ in need.items():
        if not isinstance(header.get(key), typ):
            raise SnapshotError(f"snapshot field {key!r} is missing or of the wrong type")
    if header["body_bytes"] != len(body):
        raise SnapshotError(f"snapshot body is {len(body)} bytes, the header says otherwise")
    raw = _decompress(header, body)
    arrays = {k: _array(k, v, raw) for k, v in header["arrays"].items()}
    return Snapshot(
        header["char"],
        header["version"],
        float(header["created"]),
        header["params"],
        header["data_fingerprint"],
        header["n_train"],
        header["model"],
        arrays,
        claimed,
        signed_by if isinstance(signed_by, str) else "",
        len(payload),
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

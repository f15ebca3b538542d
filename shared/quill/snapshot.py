"""Model snapshots: a safe, versioned JSON document with base64 numeric arrays (never pickle).

Layout: {"format": "quill.snapshot", "format_version": 1, "char", "version", "created",
"params", "data_fingerprint", "n_train", "model": {...}, "arrays": {name: {dtype, shape, data}},
"hash", "signature"}. `hash` is sha256 over the canonical JSON (sorted keys, no spaces) of
everything but `hash` and `signature`; decode() checks format, version, hash, dtypes and shapes
before it builds anything.

`signature` (added by `sign`, optional) is {"alg": "ed25519", "key": key id, "value": base64}
over the canonical JSON of everything but `signature` (so it covers the hash). The hash alone
has no key: anyone can recompute it; only the signature says the learner made the snapshot.
`verify(doc, verifier)` checks it on the parsed document before any field is looked at.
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
from quill.signing import ALGORITHM, Signer, Verifier

__all__ = [
    "FORMAT",
    "FORMAT_VERSION",
    "MAX_SNAPSHOT_BYTES",
    "SnapshotError",
    "SignatureError",
    "Snapshot",
    "canonical",
    "data_fingerprint",
    "encode",
    "sign",
    "is_signed",
    "verify",
    "parse",
    "decode",
    "write_atomic",
]

FORMAT = "quill.snapshot"
FORMAT_VERSION = 1
MAX_SNAPSHOT_BYTES = 64 * 1024 * 1024
_DTYPES = {"<f8", "<f4", "<i8", "<i4", "|b1"}


class SnapshotError(QuillError, ValueError):
    """A snapshot is malformed, tampered with, truncated, or of an unknown version."""

    code = "bad_snapshot"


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


def _signed_part(doc: dict[str, Any]) -> bytes:
    return canonical({k: v for k, v in doc.items() if k != "signature"})


def sign(payload: bytes, signer: Signer) -> bytes:
    """The snapshot bytes `payload` with the signature of `signer` (replacing any other)."""
    try:
        doc = json.loads(payload)
    except (ValueError, UnicodeDecodeError) as exc:
        raise SnapshotError(f"cannot sign: not a snapshot ({exc})") from None
    if not isinstance(doc, dict) or doc.get("format") != FORMAT:
        raise SnapshotError(f"cannot sign: not a quill snapshot (format must be {FORMAT!r})")
    value = signer.sign(_signed_part(doc))
    doc["signature"] = {"alg": ALGORITHM, "key": signer.key_id, "value": value}
    return canonical(doc)


def is_signed(doc: Any) -> bool:
    return isinstance(doc, dict) and "signature" in doc


def verify(doc: Any, verifier: Verifier) -> None:
    """Raise SignatureError unless the parsed snapshot document `doc` carries a signature of
    `verifier`'s key over its content. Looks at nothing else first."""
    if not isinstance(doc, dict):
        raise SignatureError("not a snapshot document; refused unverified")
    sig = doc.get("signature")
    if sig is None:
        raise SignatureError("snapshot is not signed; only the learner's signed snapshots count")
    if not isinstance(sig, dict) or sig.get("alg") != ALGORITHM:
        raise SignatureError(f"snapshot signature is not an {ALGORITHM} signature")
    value = sig.get("value")
    if not isinstance(value, str) or not verifier.verify(_signed_part(doc), value):
        who = sig.get("key") if isinstance(sig.get("key"), str) else "?"
        raise SignatureError(
            f"snapshot signature (key {who[:16]}) does not verify with the trusted learner key "
            f"{verifier.key_id}: forged, modified, or signed by another learner"
        )


def parse(payload: bytes | str) -> Any:
    """The JSON document of snapshot bytes (size-checked), not yet verified in any way."""
    if len(payload) > MAX_SNAPSHOT_BYTES:
        raise SnapshotError(f"snapshot of {len(payload)} bytes exceeds {MAX_SNAPSHOT_BYTES}")
    try:
        return json.loads(payload)
    except (ValueError, UnicodeDecodeError) as exc:
        raise SnapshotError(f"snapshot is not valid JSON (truncated?): {exc}") from None


def decode(payload: bytes | str, verifier: Verifier | None = None) -> Snapshot:
    """Parse and check; raises SnapshotError naming what is wrong, never half-loads.

    With `verifier`, the signature is checked first (SignatureError if it is missing or not
    of that key); without, a signature present is kept but not checked.
    """
    doc = parse(payload)
    if verifier is not None:
        verify(doc, verifier)
    if not isinstance(doc, dict) or doc.get("format") != FORMAT:
        raise SnapshotError(f"not a quill snapshot (format must be {FORMAT!r})")
    if doc.get("format_version") != FORMAT_VERSION:
        raise SnapshotError(
            f"snapshot format_version {doc.get('format_version')!r} is not supported "
            f"(this build reads {FORMAT_VERSION}); retrain with `quill train`"
        )
    signature = doc.pop("signature", None)
    signed_by = signature.get("key", "") if isinstance(signature, dict) else ""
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
        signed_by if isinstance(signed_by, str) else "",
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

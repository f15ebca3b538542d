"""Content-keyed cache of parsed LoadResults, so repeated runs do not re-parse the same files.

The key is a sha256 over the loader's name, version and parameters and, per source file, its
path relative to `root`, size and content sha256 (contents, not mtimes: a copy or `touch` keeps
the entry, any edit invalidates it). An entry is one `.npz` (no pickle): concatenated point
arrays, offsets, a JSON block for strings and skips, and a sha256 over all of it. It is written
to a temporary file and renamed into place, so a reader sees a whole entry or none; one that
does not verify (truncated, corrupt, another format) is deleted and rebuilt.

Location: `$QUILL_CACHE`, else `~/.cache/quill/`.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import os
import tempfile
from collections.abc import Callable, Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from quill.config import env_value
from quill.errors import QuillError
from quill.samples import LoadResult, Sample, Skip, Stroke

__all__ = [
    "FORMAT",
    "FORMAT_VERSION",
    "CacheError",
    "cache_dir",
    "file_digest",
    "cache_key",
    "cached",
    "write_entry",
    "read_entry",
]

FORMAT = "quill-loadresult"
FORMAT_VERSION = 1
_ARRAYS = ("x", "y", "t", "pressure", "timed", "pressed", "stroke_end", "sample_end", "meta")


class CacheError(QuillError, ValueError):
    """A cache entry that is missing parts, inconsistent or fails its checksum."""

    code = "bad_cache"


def cache_dir() -> Path:
    """`$QUILL_CACHE`, else `~/.cache/quill`."""
    env = env_value("QUILL_CACHE")
    return Path(env) if env else Path.home() / ".cache" / "quill"


def file_digest(path: Path) -> str:
    """sha256 of a file's content, hex."""
    with open(path, "rb") as fh:
        return hashlib.file_digest(fh, "sha256").hexdigest()


def cache_key(
    name: str,
    version: int,
    files: Iterable[Path],
    *,
    root: Path | None = None,
    params: Mapping[str, Any] | None = None,
) -> str:
    """sha256 (hex) over loader name, version, params and each file's relative path and content."""
    h = hashlib.sha256()
    head = {"format": FORMAT_VERSION, "name": name, "version": version, "params": params or {}}
    h.update(json.dumps(head, sort_keys=True, default=str).encode())
    for path in sorted(Path(p) for p in files):
        rel = path.relative_to(root).as_posix() if root else path.as_posix()
        h.update(f"\0{rel}\0{path.stat().st_size}\0{file_digest(path)}".encode())
    return h.hexdigest()


def cached(
    name: str,
    version: int,
    files: Sequence[Path],
    build: Callable[[], LoadResult],
    *,
    root: Path | None = None,
    params: Mapping[str, Any] | None = None,
    directory: Path | None = None,
) -> LoadResult:
    """`build()`'s result, from the cache when an entry for exactly these inputs verifies.

    Bump `version` whenever the loader's output for the same files changes. A cache that cannot
    be read or written never fails the load: the result is then built (and returned) as usual.
    """
    key = cache_key(name, version, files, root=root, params=params)
    path = (directory or cache_dir()) / f"{_safe(name)}-{key[:32]}.npz"
    if path.exists():
        try:
            return read_entry(path, key)
        except Exception:  # any unreadable entry is rebuilt, whatever the failure
            _remove(path)
    result = build()
    with contextlib.suppress(OSError):  # read-only or full disk: serve the result uncached
        write_entry(path, key, result)
    return result


def _safe(name: str) -> str:
    return "".join(c if c.isalnum() or c in "-_" else "_" for c in name) or "loader"


def _remove(path: Path) -> None:
    with contextlib.suppress(OSError):
        path.unlink()


# ---------------------------------------------------------------- entry format


def _pack(key: str, result: LoadResult) -> dict[str, np.ndarray]:
    """A LoadResult as named numpy arrays (strings and skips in a JSON byte array)."""
    strokes = [st for s in result.samples for st in s.strokes]
    meta = {
        "format": FORMAT,
        "format_version": FORMAT_VERSION,
        "key": key,
        "samples": [[s.char, s.writer, s.source, s.sample_id] for s in result.samples],
        "skipped": [[k.path, k.line, k.reason, k.detail] for k in result.skipped],
    }

    return {
        "x": _cat([st.x for st in strokes]),
        "y": _cat([st.y for st in strokes]),
        "t": _cat([st.t for st in strokes if st.t is not None]),
        "pressure": _cat([st.pressure for st in strokes if st.pressure is not None]),
        "timed": np.array([st.t is not None for st in strokes], bool),
        "pressed": np.array([st.pressure is not None for st in strokes], bool),
        "stroke_end": np.cumsum([len(st) for st in strokes], dtype=np.int64),
        "sample_end": np.cumsum([len(s.strokes) for s in result.samples], dtype=np.int64),
        "meta": np.frombuffer(json.dumps(meta, ensure_ascii=False).encode(), np.uint8),
    }


def _cat(parts: list[np.ndarray]) -> np.ndarray:
    """The parts end to end as float64 (empty if none)."""
    return np.concatenate(parts).astype(np.float64, copy=False) if parts else np.zeros(0)


def _digest(arrays: Mapping[str, np.ndarray]) -> np.ndarray:
    """sha256 over every array's name, dtype, shape and bytes, in a fixed order."""
    h = hashlib.sha256()
    for name in _ARRAYS:
        a = np.ascontiguousarray(arrays[name])
        h.update(f"{name}:{a.dtype.str}:{a.shape};".encode())
        h.update(a.data)
    return np.frombuffer(h.digest(), np.uint8)


def write_entry(path: Path, key: str, result: LoadResult) -> None:
    """Write `result` atomically to `path` (temporary file in the same folder, then rename)."""
    arrays = _pack(key, result)
    arrays["digest"] = _digest(arrays)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.stem}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as fh:
            np.savez(fh, **arrays)
        os.replace(tmp, path)
    except BaseException:
        _remove(Path(tmp))
        raise


def read_entry(path: Path, key: str) -> LoadResult:
    """The LoadResult stored at `path` for `key`; CacheError or an I/O error if it fails checks."""
    with np.load(path, allow_pickle=False) as npz:
        if set(npz.files) != {*_ARRAYS, "digest"}:
            raise CacheError(f"{path}: unexpected arrays {sorted(npz.files)}")
        arrays = {name: npz[name] for name in _ARRAYS}
        digest = npz["digest"]
    if not np.array_equal(digest, _digest(arrays)):
        raise CacheError(f"{path}: checksum mismatch")
    meta = json.loads(arrays["meta"].tobytes().decode())
    if meta.get("format") != FORMAT or meta.get("key") != key:
        raise CacheError(f"{path}: not an entry for this key")
    return _unpack(arrays, meta)


def _unpack(a: Mapping[str, np.ndarray], meta: Mapping[str, Any]) -> LoadResult:
    """Inverse of _pack; CacheError if the offsets do not fit the arrays."""
    stroke_end, sample_end, timed, pressed = (
        a[k] for k in ("stroke_end", "sample_end", "timed", "pressed")
    )
    lengths = np.diff(stroke_end, prepend=0)
    ok = (
        len(meta["samples"]) == len(sample_end)
        and len(timed) == len(pressed) == len(stroke_end)
        and len(a["x"]) == len(a["y"]) == (stroke_end[-1] if len(stroke_end) else 0)
        and len(a["t"]) == lengths[timed].sum()
        and len(a["pressure"]) == lengths[pressed].sum()
        and (sample_end[-1] if len(sample_end) else 0) == len(stroke_end)
        and np.all(lengths >= 0)
        and np.all(np.diff(sample_end, prepend=0) >= 0)
    )
    if not ok:
        raise CacheError("offsets do not match the arrays")
    x, y = a["x"], a["y"]
    t = _pieces(a["t"], lengths, timed)
    p = _pieces(a["pressure"], lengths, pressed)
    bounds = zip((stroke_end - lengths).tolist(), stroke_end.tolist(), t, p, strict=True)
    strokes = [Stroke(x[i:j], y[i:j], ti, pi) for i, j, ti, pi in bounds]
    samples, first = [], 0
    for (char, writer, source, sample_id), last in zip(
        meta["samples"], sample_end.tolist(), strict=True
    ):
        samples.append(Sample(char, writer, source, tuple(strokes[first:last]), sample_id))
        first = last
    skipped = [Skip(*row) for row in meta["skipped"]]
    return LoadResult(samples=samples, skipped=skipped)


def _pieces(
    values: np.ndarray, lengths: np.ndarray, present: np.ndarray
) -> list[np.ndarray | None]:
    """Per stroke: its slice of `values` (which holds only the present strokes), else None."""
    ends = np.cumsum(np.where(present, lengths, 0)).tolist()
    return [
        values[e - n : e] if has else None
        for e, n, has in zip(ends, lengths.tolist(), present.tolist(), strict=True)
    ]

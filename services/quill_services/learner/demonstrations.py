"""Accepted demonstrations on disk: validated, provenance-tagged, one JSON file each, bounded.

Layout: `<root>/char-0061/<demo_id>.json` holding {"format": "quill.demonstration",
"format_version": 1, "id", "received_ns", "key", "provenance": {...}, "demonstration": {...}}.
`demo_id` is a hash of the character and the stroke data, so a repeated demonstration is
recognised. Files are written atomically (temp file, fsync, rename); unreadable ones are
reported by `load()` and left out.
"""

from __future__ import annotations

import hashlib
import json
import threading
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from quill.messages.base import MessageError
from quill.messages.demo import Demonstration
from quill.model_store import snapshot_name
from quill.preprocessing import MIN_STROKE_POINTS, prepare
from quill.samples import Sample, Stroke
from quill.snapshot import canonical, write_atomic

FORMAT = "quill.demonstration"
FORMAT_VERSION = 1
MAX_POINTS_PER_STROKE = 5000
MAX_POINTS = 20_000
MAX_COORD_MM = 2000.0
MIN_EXTENT_MM = 1.0
MAX_EXTENT_MM = 500.0
MIN_STROKE_S = 0.02
MAX_CHAR_S = 30.0
MAX_SPEED_MM_S = 3000.0
DEFAULT_MAX_PER_CHAR = 256
DEFAULT_MAX_TOTAL = 4096


class DemoError(MessageError):
    """A demonstration is refused; `code` is stable, the message says what to fix."""


def demo_id(demo: Demonstration) -> str:
    """Content id: sha256 of the character and the (t, x, y, pressure) of every stroke."""
    body = [demo.char, [[s.t, s.x, s.y, s.pressure] for s in demo.strokes]]
    return hashlib.sha256(canonical(body)).hexdigest()[:24]


# --- validation --------------------------------------------------------------------------


def _check_stroke(i: int, t: np.ndarray, xy: np.ndarray, prev_end: float) -> None:
    n = len(t)
    if n < MIN_STROKE_POINTS:
        raise DemoError(
            "too_short", f"stroke {i + 1} has {n} points; each needs at least {MIN_STROKE_POINTS}"
        )
    if n > MAX_POINTS_PER_STROKE:
        raise DemoError(
            "too_large", f"stroke {i + 1} has {n} points; at most {MAX_POINTS_PER_STROKE}"
        )
    if np.abs(xy).max() > MAX_COORD_MM:
        raise DemoError(
            "invalid", f"stroke {i + 1} leaves the +-{MAX_COORD_MM:g} mm area; send millimetres"
        )
    if t[0] < 0 or t[0] < prev_end:
        raise DemoError(
            "invalid",
            f"stroke {i + 1} starts at t={t[0]:.3f} s, before the previous stroke ended "
            f"(t={prev_end:.3f} s); give t in s from the character's start, strokes in order",
        )
    if t[-1] - t[0] < MIN_STROKE_S:
        raise DemoError(
            "invalid",
            f"stroke {i + 1} lasts {t[-1] - t[0]:.3f} s; a pen stroke takes at least "
            f"{MIN_STROKE_S:g} s (are the time stamps in seconds?)",
        )


def _check_shape(strokes: list[tuple[np.ndarray, np.ndarray]]) -> None:
    pts = np.concatenate([xy for _, xy in strokes])
    extent = float(np.ptp(pts, axis=0).max())
    if extent < MIN_EXTENT_MM or extent > MAX_EXTENT_MM:
        raise DemoError(
            "invalid",
            f"the letter spans {extent:.2f} mm; expected {MIN_EXTENT_MM:g}..{MAX_EXTENT_MM:g} mm",
        )
    length = sum(float(np.linalg.norm(np.diff(xy, axis=0), axis=1).sum()) for _, xy in strokes)
    down = sum(float(t[-1] - t[0]) for t, _ in strokes)
    if length / down > MAX_SPEED_MM_S:
        raise DemoError(
            "invalid",
            f"the pen would move at {length / down:.0f} mm/s on average; more than a hand "
            f"writes ({MAX_SPEED_MM_S:g}); are t in seconds and x, y in millimetres?",
        )


def check(demo: Demonstration, known: Mapping[str, Sequence[int]]) -> None:
    """Refuse (DemoError) a demonstration the learner cannot use for `demo.char`.

    `known` maps each character the learner models to the stroke counts its model has.
    """
    counts = known.get(demo.char)
    if counts is None:
        have = "".join(sorted(known)) or "none yet"
        raise DemoError(
            "unknown_char", f"the learner has no model of {demo.char!r} to improve (has: {have})"
        )
    if len(demo.strokes) not in counts:
        raise DemoError(
            "invalid",
            f"{demo.char!r} is written with {' or '.join(map(str, counts))} strokes here; "
            f"this demonstration has {len(demo.strokes)}",
        )
    arrays, prev_end, total = [], 0.0, 0
    for i, s in enumerate(demo.strokes):
        t, xy = np.asarray(s.t, float), np.column_stack([s.x, s.y]).astype(float)
        if s.pressure is not None and not np.isfinite(s.pressure).all():
            raise DemoError("invalid", f"stroke {i + 1}: pressure values must be finite")
        _check_stroke(i, t, xy, prev_end)
        arrays.append((t, xy))
        prev_end, total = float(t[-1]), total + len(t)
    if total > MAX_POINTS:
        raise DemoError("too_large", f"{total} points in all; at most {MAX_POINTS}")
    if prev_end > MAX_CHAR_S:
        raise DemoError("invalid", f"the letter takes {prev_end:.1f} s; at most {MAX_CHAR_S:g} s")
    _check_shape(arrays)
    if prepare(to_sample(demo, "check")) is None:
        raise DemoError("invalid", "the strokes cannot be resampled; send denser strokes")


def to_sample(demo: Demonstration, ident: str) -> Sample:
    """The demonstration as a training Sample (source "demo", writer tagged)."""
    strokes = tuple(
        Stroke(
            x=np.asarray(s.x, float),
            y=np.asarray(s.y, float),
            t=np.asarray(s.t, float),
            pressure=None if s.pressure is None else np.asarray(s.pressure, float),
        )
        for s in demo.strokes
    )
    return Sample(demo.char, f"demo:{demo.writer}", "demo", strokes, ident)


# --- storage -----------------------------------------------------------------------------


@dataclass(frozen=True)
class Added:
    demo_id: str
    new: bool
    n_demos: int


class DemoStore:
    """Demonstrations under `root`: at most `max_per_char` per character, `max_total` in all."""

    def __init__(
        self,
        root: Path,
        max_per_char: int = DEFAULT_MAX_PER_CHAR,
        max_total: int = DEFAULT_MAX_TOTAL,
    ) -> None:
        self.root = Path(root)
        self.max_per_char = max_per_char
        self.max_total = max_total
        self._ids: dict[str, list[str]] = {}
        self._lock = threading.Lock()

    def _dir(self, char: str) -> Path:
        return self.root / Path(snapshot_name(char)).stem

    def load(self) -> dict[str, str]:
        """Index every stored demonstration; returns {file: why} for the ones left out."""
        errors: dict[str, str] = {}
        found: dict[str, list[tuple[int, str]]] = {}
        for path in sorted(self.root.glob("char-*/*.json")):
            try:
                record = self._read(path)
            except (OSError, ValueError) as exc:
                errors[str(path)] = str(exc)
                continue
            char = record["demonstration"]["char"]
            found.setdefault(char, []).append((int(record["received_ns"]), record["id"]))
        with self._lock:
            self._ids = {c: [i for _, i in sorted(v)] for c, v in found.items()}
        return errors

    def _read(self, path: Path) -> dict:
        record = json.loads(path.read_bytes())
        if not isinstance(record, dict) or record.get("format") != FORMAT:
            raise ValueError("not a quill demonstration file")
        if record.get("format_version") != FORMAT_VERSION:
            raise ValueError(f"format_version {record.get('format_version')!r} is not supported")
        demo = Demonstration.model_validate(record["demonstration"])
        if demo_id(demo) != record.get("id") or path.stem != record.get("id"):
            raise ValueError("content does not match its id (modified or corrupted)")
        record["demonstration"] = demo.to_dict()
        return record

    def count(self, char: str | None = None) -> int:
        with self._lock:
            if char is None:
                return sum(len(v) for v in self._ids.values())
            return len(self._ids.get(char, ()))

    def ids(self, char: str) -> list[str]:
        with self._lock:
            return list(self._ids.get(char, ()))

    def chars(self) -> list[str]:
        with self._lock:
            return sorted(c for c, v in self._ids.items() if v)

    def add(self, demo: Demonstration, key: str) -> Added:
        """Store a checked demonstration (atomic write); a repeated one is not stored twice."""
        ident = demo_id(demo)
        with self._lock:
            have = self._ids.setdefault(demo.char, [])
            if ident in have:
                return Added(ident, False, len(have))
            if len(have) >= self.max_per_char:
                raise DemoError(
                    "store_full",
                    f"{len(have)} demonstrations of {demo.char!r} are stored, the limit; "
                    "an operator can archive some from the model folder",
                )
            if sum(len(v) for v in self._ids.values()) >= self.max_total:
                raise DemoError("store_full", f"{self.max_total} demonstrations stored, the limit")
            write_atomic(self._dir(demo.char) / f"{ident}.json", self._record(demo, ident, key))
            have.append(ident)
            return Added(ident, True, len(have))

    def _record(self, demo: Demonstration, ident: str, key: str) -> bytes:
        body = demo.model_copy(
            update={"strokes": [s.model_copy(update={"cov": None}) for s in demo.strokes]}
        )
        record = {
            "format": FORMAT,
            "format_version": FORMAT_VERSION,
            "id": ident,
            "received_ns": time.time_ns(),
            "key": key,
            "provenance": {
                "writer": demo.writer,
                "source": demo.source,
                "session": demo.session,
                "note": demo.note,
                "sender_time_ns": demo.time_ns,
            },
            "demonstration": body.to_dict(),
        }
        return json.dumps(record).encode()

    def samples(self, char: str, ids: Sequence[str] | None = None) -> list[Sample]:
        """Training samples of the stored demonstrations of `char` (all, or those in `ids`)."""
        out = []
        for ident in self.ids(char) if ids is None else ids:
            record = self._read(self._dir(char) / f"{ident}.json")
            demo = Demonstration.model_validate(record["demonstration"])
            out.append(to_sample(demo, ident))
        return out

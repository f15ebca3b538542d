"""The one sample type every loader produces: strokes in millimetres, y up, optional time stamps."""

from __future__ import annotations

from collections import Counter
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Protocol, TypeVar

import numpy as np

from quill.errors import QuillError

__all__ = ["DataFormatError", "Stroke", "Sample", "Skip", "LoadResult", "per_char"]


class DataFormatError(QuillError, ValueError):
    """A source file is malformed; names the file and the 1-based line."""

    code = "bad_data"

    def __init__(self, path: str | Path, line: int | None, what: str) -> None:
        self.path, self.line, self.what = str(path), line, what
        where = f"{self.path}:{line}" if line is not None else self.path
        super().__init__(f"{where}: {what}")


@dataclass(frozen=True)
class Stroke:
    """One pen-down trace. `x`, `y` in mm (y up); `t` in s from the character's start, or None."""

    x: np.ndarray
    y: np.ndarray
    t: np.ndarray | None = None
    pressure: np.ndarray | None = None

    def __post_init__(self) -> None:
        n = len(self.x)
        if len(self.y) != n or (self.t is not None and len(self.t) != n):
            raise ValueError("stroke arrays x, y, t must have the same length")

    def __len__(self) -> int:
        return len(self.x)

    @property
    def xy(self) -> np.ndarray:
        """(n, 2) positions in mm."""
        return np.column_stack([self.x, self.y])


@dataclass(frozen=True)
class Sample:
    """One written character by one writer from one source."""

    char: str
    writer: str
    source: str  # "uji-v1" | "uji-v2" | "unipen" | "demo" ...
    strokes: tuple[Stroke, ...]
    sample_id: str = ""

    @property
    def n_strokes(self) -> int:
        return len(self.strokes)

    @property
    def timed(self) -> bool:
        return all(s.t is not None for s in self.strokes)


@dataclass(frozen=True)
class Skip:
    """A sample a loader did not keep: where, and why (reason is a short stable code)."""

    path: str
    line: int | None
    reason: str
    detail: str = ""


@dataclass
class LoadResult:
    """What a loader kept and what it skipped."""

    samples: list[Sample] = field(default_factory=list)
    skipped: list[Skip] = field(default_factory=list)

    def extend(self, other: LoadResult) -> None:
        self.samples.extend(other.samples)
        self.skipped.extend(other.skipped)

    def skip_counts(self) -> Counter[str]:
        return Counter(s.reason for s in self.skipped)


class _HasChar(Protocol):
    char: str


C = TypeVar("C", bound=_HasChar)


def per_char(items: Sequence[C], n: int, rng: np.random.Generator | int = 0) -> list[C]:
    """At most n of `items` of each character (a seeded choice), in their order."""
    rng = np.random.default_rng(rng)
    chars = np.array([it.char for it in items])
    keep = [rng.permutation(np.flatnonzero(chars == c))[:n] for c in np.unique(chars)]
    return [items[i] for i in np.sort(np.concatenate(keep))] if keep else []

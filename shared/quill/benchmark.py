"""What every benchmark shares: its options, result rows, timing and data by source.

A benchmark is a module with `run(options: BenchOptions) -> Iterable[dict]`, one `row` per
figure; `quill bench NAME --json` prints each as one JSON line. The library's benchmarks live
in `quill.bench.*` (app layer), the services' own in `quill_services.<name>.bench`; both
import this module, so no service imports the app layer.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from quill.datasets import load_paths
from quill.samples import Sample

__all__ = ["BenchOptions", "best_time", "load_by_source", "row"]


@dataclass(frozen=True)
class BenchOptions:
    """The options of `quill bench NAME`: data paths (None: QUILL_DATA), JSON output (no
    progress bars then), and smaller sizes for smoke tests."""

    name: str = ""
    data: list[str] | None = None
    json: bool = False
    quick: bool = False


def row(metric: str, value: float | None, unit: str = "", **extra: Any) -> dict[str, Any]:
    """One figure: `{"metric", "value" (rounded to 6 decimals), "unit", **extra}`; a missing
    value (None or NaN, e.g. a rank correlation of a constant measure) is null, so every row
    is valid JSON."""
    if value is None or value != value:
        return {"metric": metric, "value": None, "unit": unit, **extra}
    return {"metric": metric, "value": round(float(value), 6), "unit": unit, **extra}


def load_by_source(paths: list[str] | None) -> dict[str, list[Sample]]:
    """All samples under the data paths, keyed by source (uji-v1, uji-v2, unipen)."""
    out: dict[str, list[Sample]] = {}
    for s in load_paths(paths).samples:
        out.setdefault(s.source, []).append(s)
    return out


def best_time(fn: Callable[[], Any], repeat: int = 3) -> float:
    """Best wall time of `repeat` calls, in seconds."""
    best = float("inf")
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return best

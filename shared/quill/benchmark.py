"""Helpers shared by the benchmarks (the app layer's `quill bench` and the services' own bench
modules): data loading by source, timing, result rows."""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any

from quill.datasets import load_paths
from quill.samples import Sample


def row(metric: str, value: float, unit: str = "", **extra: Any) -> dict[str, Any]:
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

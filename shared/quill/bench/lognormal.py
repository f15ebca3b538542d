"""`quill bench lognormal`: sigma-lognormal extraction quality (velocity SNR), K, and speed.

Strokes are real and sampled with a fixed seed (STROKES per dataset, QUICK_STROKES with --quick):
- UJI (v1 or v2): the lead's preprocessing (normalize, smooth sigma = 3 samples, time-uniform
  resampling to 100 points), analysed on the phase grid z_i = 0.01 i;
- UNIPEN: timed strokes in mm and s at their own time stamps, lightly smoothed first (Gaussian,
  UNIPEN_SMOOTH_S seconds); strokes without trusted time stamps are left out.
SNR is on velocity (see `quill.extraction`); a failed fit counts with its snr_db (0 dB when no
component was found), so shares and quantiles are over all sampled strokes.
"""

from __future__ import annotations

import sys
import time
from collections import Counter
from collections.abc import Iterator

import numpy as np
from rich.console import Console
from rich.progress import Progress
from scipy.ndimage import gaussian_filter1d

from quill.benchmark import BenchOptions, load_by_source, row
from quill.extraction import MIN_POINTS, Fit, extract
from quill.preprocessing import prepare_all, stroke_points
from quill.samples import Sample

STROKES = 300
QUICK_STROKES = 40
SEED = 0
UNIPEN_SMOOTH_S = 0.015  # Gaussian sigma in seconds (1.5 samples at 100 Hz): about a 9 Hz cut
Stroke = tuple[np.ndarray, np.ndarray | None]
Spent = tuple[float, float]  # wall, CPU seconds


def uji_strokes(samples: list[Sample]) -> list[Stroke]:
    """Every stroke after the lead's preprocessing: (100, 2) points on the phase grid."""
    prepared, _ = prepare_all(samples)
    return [(stroke_points(v), None) for p in prepared for v in p.strokes]


def smooth_timed(xy: np.ndarray, t: np.ndarray, sigma_s: float = UNIPEN_SMOOTH_S) -> np.ndarray:
    """Gaussian smoothing of a timed stroke with sigma in seconds (mode 'nearest')."""
    step = float(np.median(np.diff(t)))
    if not step > 0:
        return xy
    return gaussian_filter1d(xy, sigma_s / step, axis=0, mode="nearest")


def unipen_strokes(samples: list[Sample]) -> list[Stroke]:
    """Every timed stroke with at least MIN_POINTS points, lightly smoothed, in mm and s."""
    out = []
    for s in samples:
        for k in s.strokes:
            if k.t is not None and len(k) >= MIN_POINTS and k.t[-1] > k.t[0]:
                out.append((smooth_timed(k.xy, k.t), np.asarray(k.t, dtype=float)))
    return out


def _sample(strokes: list[Stroke], n: int, seed: int) -> list[Stroke]:
    """n strokes drawn without replacement with a fixed seed (all if fewer)."""
    if len(strokes) <= n:
        return strokes
    idx = np.random.default_rng(seed).choice(len(strokes), n, replace=False)
    return [strokes[i] for i in np.sort(idx)]


def _extract_all(strokes: list[Stroke], label: str, progress: Progress) -> tuple[list[Fit], Spent]:
    """Fits for every stroke and the wall and CPU seconds spent in `extract`."""
    task = progress.add_task(f"extract {label}", total=len(strokes))
    fits, wall, cpu = [], 0.0, 0.0
    for xy, t in strokes:
        w0, c0 = time.perf_counter(), time.process_time()
        fits.append(extract(xy, t))
        wall += time.perf_counter() - w0
        cpu += time.process_time() - c0
        progress.advance(task)
    return fits, (wall, cpu)


def _ms_row(metric: str, spent: Spent, n: int) -> dict:
    """Mean wall milliseconds per stroke, with the CPU figure (robust on a loaded machine)."""
    wall, cpu = spent
    return row(metric, 1e3 * wall / max(n, 1), "ms", n=n, cpu_ms=round(1e3 * cpu / max(n, 1), 2))


def _quality_rows(name: str, fits: list[Fit], spent: Spent) -> Iterator[dict]:
    """SNR quantiles and shares, failures, K and time for one dataset."""
    snr = np.array([f.snr_db for f in fits])
    n = len(fits)
    yield row(f"snr_db_median_{name}", np.median(snr), "dB", n=n)
    yield row(f"snr_db_p10_{name}", np.percentile(snr, 10), "dB", n=n)
    for level in (15, 20, 25):
        yield row(f"snr_share_ge_{level}db_{name}", np.mean(snr >= level), "", n=n)
    reasons = dict(Counter(f.reason for f in fits if not f.ok))
    yield row(f"fail_share_{name}", np.mean([not f.ok for f in fits]), "", n=n, reasons=reasons)
    ks = [f.n_components for f in fits if f.ok]
    yield row(f"components_per_stroke_median_{name}", np.median(ks) if ks else 0, "", n=len(ks))
    yield _ms_row(f"extract_ms_per_stroke_{name}", spent, n)


def _missing_rows(name: str, why: str) -> Iterator[dict]:
    """Headline rows with value None when a dataset is absent."""
    for m in ("snr_db_median", "snr_db_p10", "snr_share_ge_15db", "snr_share_ge_20db"):
        yield {"metric": f"{m}_{name}", "value": None, "unit": "", "n": 0, "note": why}
    yield {"metric": f"fail_share_{name}", "value": None, "unit": "", "n": 0, "note": why}


def run(args: BenchOptions) -> Iterator[dict]:
    """Extract a fixed random sample of real strokes per dataset; one row per figure."""
    n = QUICK_STROKES if getattr(args, "quick", False) else STROKES
    data = load_by_source(getattr(args, "data", None))
    sets = {
        "uji": uji_strokes(data.get("uji-v1") or data.get("uji-v2") or []),
        "unipen": unipen_strokes(data.get("unipen", [])),
    }
    all_fits, all_spent = [], (0.0, 0.0)
    console = Console(stderr=True)
    with Progress(console=console, transient=True, disable=not sys.stderr.isatty()) as progress:
        for name, strokes in sets.items():
            if not strokes:
                yield from _missing_rows(name, f"no {name} strokes under the data paths")
                continue
            fits, spent = _extract_all(_sample(strokes, n, SEED), name, progress)
            all_fits += fits
            all_spent = (all_spent[0] + spent[0], all_spent[1] + spent[1])
            yield from _quality_rows(name, fits, spent)
    ks = [f.n_components for f in all_fits if f.ok]
    yield row("components_per_stroke_median", np.median(ks) if ks else 0, "", n=len(ks))
    yield _ms_row("extract_ms_per_stroke", all_spent, len(all_fits))

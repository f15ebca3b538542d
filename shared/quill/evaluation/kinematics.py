"""Kinematic realism: sigma-lognormal re-fit and motor-control regularities of strokes.

Per stroke (100 time-uniform points of a prepared instance, duration T):
- `snr_db`, `n_components`, `fit_ok`: `quill.extraction.extract` on the phase grid (NaN when
  no extractor is given);
- `duration` T in s, `speed_peaks` (prominent maxima of |v|), `log_jerk` (dimensionless);
- `beta`: the two-thirds power law v = g kappa^(-beta), fitted as the least-squares slope of
  log v on log kappa (kappa = |v x a| / |v|^3) over interior points; people give beta ~ 1/3.
Sets are compared per metric by medians and the two-sample Kolmogorov-Smirnov statistic.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import numpy as np
from scipy import stats

from quill.evaluation.features import dimensionless_jerk, speed_peaks, stroke_velocity
from quill.extraction import extract
from quill.preprocessing import Prepared, stroke_points

__all__ = [
    "METRICS",
    "EDGE",
    "MIN_SPEED_SHARE",
    "MIN_LOG_KAPPA_RANGE",
    "Extractor",
    "default_extractor",
    "power_law_beta",
    "stroke_kinematics",
    "kinematics_table",
    "compare",
]

METRICS = ("snr_db", "n_components", "fit_ok", "duration", "speed_peaks", "log_jerk", "beta")
EDGE = 5  # points dropped at each end for the power law (onset and stop are not steady)
MIN_SPEED_SHARE = 0.05  # ... and points slower than this share of the peak speed
MIN_LOG_KAPPA_RANGE = 1.0  # a slope needs curvature varying at least e-fold along the stroke

Extractor = Callable[[np.ndarray], tuple[float, int, bool]]


def default_extractor() -> Extractor:
    """(snr_db, K, ok) of `quill.extraction.extract` on the phase grid."""

    def fit(pts: np.ndarray) -> tuple[float, int, bool]:
        f = extract(pts)
        return float(f.snr_db), int(f.n_components), bool(f.ok)

    return fit


def power_law_beta(pts: np.ndarray, duration: float) -> float:
    """-slope of log |v| on log kappa over interior, moving points; NaN when under-determined
    (fewer than 10 such points, or curvature varying less than e-fold: a nearly straight or
    circular stroke has no slope to measure)."""
    dt = duration / (len(pts) - 1)
    v = stroke_velocity(pts, duration)
    a = np.gradient(v, dt, axis=0)
    speed = np.linalg.norm(v, axis=1)
    cross = np.abs(v[:, 0] * a[:, 1] - v[:, 1] * a[:, 0])
    kappa = cross / np.maximum(speed, 1e-12) ** 3
    sl = slice(EDGE, len(pts) - EDGE)
    s, k = speed[sl], kappa[sl]
    keep = (s > MIN_SPEED_SHARE * speed.max()) & (k > 0)
    if keep.sum() < 10 or np.ptp(np.log(k[keep])) < MIN_LOG_KAPPA_RANGE:
        return float("nan")
    slope = np.polyfit(np.log(k[keep]), np.log(s[keep]), 1)[0]
    return float(-slope)


def stroke_kinematics(pts: np.ndarray, duration: float, extractor: Extractor | None) -> dict:
    """Every metric in METRICS for one stroke (re-fit metrics NaN without an extractor)."""
    speed = np.linalg.norm(stroke_velocity(pts, duration), axis=1)
    snr, k, ok = extractor(pts) if extractor else (np.nan, np.nan, np.nan)
    return {
        "snr_db": snr,
        "n_components": k,
        "fit_ok": float(ok),
        "duration": float(duration),
        "speed_peaks": float(speed_peaks(speed)),
        "log_jerk": dimensionless_jerk(pts, duration),
        "beta": power_law_beta(pts, duration),
    }


def kinematics_table(
    items: Sequence[Prepared],
    max_strokes: int,
    extractor: Extractor | None,
    random_state: int | None = 0,
) -> dict[str, np.ndarray]:
    """Metric -> values over at most max_strokes strokes drawn at random from `items`."""
    strokes = [
        (pts, T)
        for p in items
        for pts, T in zip(stroke_points(p.strokes), p.durations, strict=True)
    ]
    rng = np.random.default_rng(random_state)
    pick = rng.permutation(len(strokes))[:max_strokes]
    rows = [stroke_kinematics(*strokes[i], extractor) for i in pick]
    return {m: np.array([r[m] for r in rows], dtype=float) for m in METRICS}


def compare(real: dict[str, np.ndarray], synth: dict[str, np.ndarray]) -> dict[str, dict]:
    """Per metric: medians (and means) of both sets and the KS statistic with its p-value."""
    out = {}
    for m in METRICS:
        a, b = real[m][np.isfinite(real[m])], synth[m][np.isfinite(synth[m])]
        if len(a) < 2 or len(b) < 2:
            continue
        ks = stats.ks_2samp(a, b)
        out[m] = {
            "real_median": float(np.median(a)),
            "synth_median": float(np.median(b)),
            "real_mean": float(a.mean()),
            "synth_mean": float(b.mean()),
            "ks": float(ks.statistic),
            "ks_p": float(ks.pvalue),
            "n_real": len(a),
            "n_synth": len(b),
        }
    return out

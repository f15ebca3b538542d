"""Preprocessing of algorithms.md §1: normalize, smooth, time-uniform resample, group by strokes.

A stroke becomes a 200-vector [x_1..x_100, y_1..y_100] (x-block then y-block) in the
character's normalized frame, plus its duration in seconds.
"""

from __future__ import annotations

from collections import defaultdict
from collections.abc import Iterable, Sequence
from dataclasses import dataclass

import numpy as np

from quill.samples import Sample

__all__ = [
    "N_POINTS",
    "SMOOTH_SIGMA",
    "MIN_STROKE_POINTS",
    "ASSUMED_RATE_HZ",
    "Normalization",
    "Prepared",
    "normalization",
    "smooth",
    "resample",
    "stroke_vector",
    "stroke_points",
    "prepare",
    "prepare_all",
    "group_by_stroke_count",
    "writer_split",
]

N_POINTS = 100
SMOOTH_SIGMA = 3.0  # samples
MIN_STROKE_POINTS = 8  # reference passes <= 3 through raw and breaks the layout; we drop < 8
ASSUMED_RATE_HZ = 100.0  # untimed sources (UJI): duration = n_orig / 100 s


@dataclass(frozen=True)
class Normalization:
    """p_norm = (p_mm - center) / scale; `scale` is mm per normalized unit."""

    center: np.ndarray
    scale: float


@dataclass(frozen=True)
class Prepared:
    """One character instance after preprocessing."""

    char: str
    writer: str
    strokes: np.ndarray  # (S, 200) normalized, x-block then y-block
    durations: np.ndarray  # (S,) seconds
    norm: Normalization
    sample_id: str = ""

    @property
    def n_strokes(self) -> int:
        return self.strokes.shape[0]


def normalization(sample: Sample) -> Normalization:
    """Pooled mean of all points; scale = the largest positive excursion over both axes."""
    pts = np.concatenate([s.xy for s in sample.strokes])
    c = pts.mean(axis=0)
    s = float((pts - c).max())
    return Normalization(center=c, scale=s if s > 0 else 1.0)


def smooth(xy: np.ndarray, sigma: float = SMOOTH_SIGMA) -> np.ndarray:
    """Gaussian filter of sigma samples on x and y separately (reflect mode); <= 3 points kept."""
    if len(xy) <= 3:
        return xy
    from scipy.ndimage import gaussian_filter1d  # scipy: only when preparing

    return gaussian_filter1d(xy, sigma, axis=0, mode="reflect")


def resample(xy: np.ndarray, tau: np.ndarray | None = None, n: int = N_POINTS) -> np.ndarray:
    """Interpolating cubic spline of (x, y)(tau), evaluated at n uniform tau in [0, 1].

    tau defaults to the sample index mapped to [0, 1] (time-uniform for a constant rate).
    """
    if tau is None:
        tau = np.linspace(0.0, 1.0, len(xy))
    keep = np.concatenate([[True], np.diff(tau) > 0])  # spline needs strictly rising tau
    from scipy.interpolate import make_interp_spline  # only when preparing

    spline = make_interp_spline(tau[keep], xy[keep], k=3)
    return spline(np.linspace(tau[0], tau[-1], n))


def stroke_vector(xy: np.ndarray) -> np.ndarray:
    """(100, 2) -> 200-vector, x-block then y-block."""
    return xy.T.reshape(-1)


def stroke_points(vec: np.ndarray) -> np.ndarray:
    """200-vector (or (..., 200)) -> (..., 100, 2)."""
    v = np.asarray(vec)
    return np.swapaxes(v.reshape(*v.shape[:-1], 2, -1), -1, -2)


def prepare(sample: Sample) -> Prepared | None:
    """Normalize, smooth and resample every stroke; None if a stroke has < 8 points."""
    if any(len(s) < MIN_STROKE_POINTS for s in sample.strokes):
        return None
    norm = normalization(sample)
    vecs, durs = [], []
    for s in sample.strokes:
        xy = smooth((s.xy - norm.center) / norm.scale)
        if s.t is not None and s.t[-1] > s.t[0]:
            tau = (s.t - s.t[0]) / (s.t[-1] - s.t[0])
            durs.append(float(s.t[-1] - s.t[0]))
        else:
            tau = None
            durs.append(len(s) / ASSUMED_RATE_HZ)
        vecs.append(stroke_vector(resample(xy, tau)))
    return Prepared(
        sample.char, sample.writer, np.array(vecs), np.array(durs), norm, sample.sample_id
    )


def prepare_all(samples: Iterable[Sample]) -> tuple[list[Prepared], int]:
    """Prepare every sample; returns the kept ones and how many were dropped."""
    kept, dropped = [], 0
    for s in samples:
        p = prepare(s)
        if p is None:
            dropped += 1
        else:
            kept.append(p)
    return kept, dropped


def group_by_stroke_count(items: Sequence[Prepared]) -> dict[int, list[Prepared]]:
    """Instances of one character grouped by their number of strokes S."""
    groups: dict[int, list[Prepared]] = defaultdict(list)
    for p in items:
        groups[p.n_strokes].append(p)
    return dict(sorted(groups.items()))


def writer_split(
    writers: Sequence[str], test_size: float = 0.3, random_state: int | None = 0
) -> tuple[set[str], set[str]]:
    """Split writer ids into (train, test) sets; no writer is on both sides."""
    uniq = sorted(set(writers))
    if len(uniq) < 2:
        raise ValueError("a writer split needs at least 2 writers")
    rng = np.random.default_rng(random_state)
    order = rng.permutation(len(uniq))
    n_test = min(len(uniq) - 1, max(1, round(test_size * len(uniq))))
    test = {uniq[i] for i in order[:n_test]}
    return set(uniq) - test, test

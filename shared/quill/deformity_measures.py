"""Measured deformity of a synthesized letter against the natural one drawn with the same seed.

Each measure reads only the output trajectory (points and time stamps), never the parameters:
  proportion  arc length ratio (deformed / natural)
  alignment   largest per-point direction change (deg) between natural and deformed paths
  slant       clockwise rotation (deg) of the best rigid (Procrustes) fit natural -> deformed
  curvature   straightening: absolute turning without cusps, natural / deformed (amount < 0)
  continuity  jerkiness: rise of the log dimensionless jerk (T^5/L^2 int |p'''|^2 dt, the
              judge's smoothness feature) over the natural letter, mean over strokes
  placement   mean distance (mm) from the last stroke to the others, minus natural
  size        bounding-box height ratio
  order       share of strokes written at another place in the sequence than naturally
  direction   share of strokes traced the other way (each matched to its natural stroke)

`monotonicity` says how faithfully a measure follows a sweep of amounts: the Spearman rho of
the measured values against what the letter was given (quill.deformities.applied), so a switch
(order, direction) is judged against its switch; against the amount itself an exact step at
DISCRETE_AT can reach at most sqrt(13.5 / 17.5) = 0.878 over six amounts 0, 0.2, .., 1 (the
tied values below and above the step), however right it is.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from quill.deformities import applied
from quill.evaluation.features import dimensionless_jerk
from quill.messages.trajectory import Trajectory

__all__ = [
    "SWEEP_SIGN",
    "CUSP",
    "COARSE",
    "arc_length",
    "by_arc_length",
    "turning",
    "rotation_deg",
    "direction_change_deg",
    "jerk",
    "stroke_gap",
    "height",
    "stroke_matches",
    "measure",
    "monotonicity",
]

# Direction in which benchmarks and tests sweep each kind. Curvature is swept toward "too
# straight": making arcs curlier does not raise the path's total turning monotonically once
# overlapping components fold (measured on UNIPEN 'a'), straightening does.
SWEEP_SIGN = {"curvature": -1.0}
CUSP = 1.5  # rad per coarse step: a reversal at a junction (a cusp) turns by ~pi, whatever the arcs
COARSE = 24  # points per stroke (by arc length) for the curvature measure


def _pts(tr: Trajectory) -> list[np.ndarray]:
    return [np.column_stack([s.x, s.y]) for s in tr.strokes]


def arc_length(tr: Trajectory) -> float:
    return float(sum(np.linalg.norm(np.diff(p, axis=0), axis=1).sum() for p in _pts(tr)))


def by_arc_length(p: np.ndarray, n: int) -> np.ndarray:
    """(n, 2) points equally spaced along the polyline p (N, 2)."""
    s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(p, axis=0), axis=1))])
    u = np.linspace(0.0, s[-1], n)
    return np.column_stack([np.interp(u, s, p[:, 0]), np.interp(u, s, p[:, 1])])


def turning(tr: Trajectory, cusp: float = np.inf, n: int | None = None) -> float:
    """Total absolute turning (rad) over all strokes; steps above `cusp` rad are left out.

    n: first resample every stroke to n points by arc length (the letter's gross turning,
    without the small wiggles of a human path)."""
    total = 0.0
    for p in _pts(tr):
        d = np.diff(p if n is None else by_arc_length(p, n), axis=0)

        keep = np.linalg.norm(d, axis=1) > 1e-9
        step = np.abs(np.diff(np.unwrap(np.arctan2(d[keep, 1], d[keep, 0]))))
        total += float(step[step < cusp].sum())
    return total


def rotation_deg(natural: Trajectory, deformed: Trajectory) -> float:
    """Clockwise angle of the Procrustes rotation taking the natural points onto the deformed."""
    a, b = np.concatenate(_pts(natural)), np.concatenate(_pts(deformed))
    a, b = a - a.mean(0), b - b.mean(0)
    h = a.T @ b
    return float(-np.degrees(np.arctan2(h[0, 1] - h[1, 0], h[0, 0] + h[1, 1])))


def direction_change_deg(natural: Trajectory, deformed: Trajectory) -> float:
    """95th percentile of the per-sample tangent direction difference (deg)."""
    diffs = []
    for p, q in zip(_pts(natural), _pts(deformed), strict=True):
        dp, dq = np.diff(p, axis=0), np.diff(q, axis=0)
        a = np.arctan2(dq[:, 1], dq[:, 0]) - np.arctan2(dp[:, 1], dp[:, 0])
        diffs.append(np.abs(np.angle(np.exp(1j * a))))
    return float(np.degrees(np.percentile(np.concatenate(diffs), 95)))


def jerk(tr: Trajectory) -> float:
    """Mean over strokes of the log dimensionless jerk (see quill.evaluation.features)."""
    durations = [float(np.ptp(s.t)) for s in tr.strokes]
    values = [dimensionless_jerk(p, T) for p, T in zip(_pts(tr), durations, strict=True)]
    return float(np.mean(values))


def stroke_gap(tr: Trajectory) -> float:
    """Mean distance (mm) from the last stroke's points to the nearest point of the others."""
    pts = _pts(tr)
    if len(pts) < 2:
        return 0.0
    last, others = pts[-1], np.concatenate(pts[:-1])
    return float(np.linalg.norm(last[:, None] - others[None], axis=2).min(axis=1).mean())


def height(tr: Trajectory) -> float:
    return float(np.ptp(np.concatenate(_pts(tr))[:, 1]))


def stroke_matches(natural: Trajectory, deformed: Trajectory) -> list[tuple[int, bool]]:
    """For every deformed stroke, (the natural stroke it traces, whether backwards): the
    natural stroke and direction nearest in mean point distance (by arc length)."""
    nat = [by_arc_length(p, COARSE) for p in _pts(natural)]
    out = []
    for q in (by_arc_length(p, COARSE) for p in _pts(deformed)):
        fwd = [np.linalg.norm(q - p, axis=1).mean() for p in nat]
        back = [np.linalg.norm(q[::-1] - p, axis=1).mean() for p in nat]
        j = int(np.argmin(np.minimum(fwd, back)))
        out.append((j, bool(back[j] < fwd[j])))
    return out


def measure(kind: str, natural: Trajectory, deformed: Trajectory) -> float:
    """The measured deformity of `kind` (see the module docstring)."""
    if kind == "proportion":
        return arc_length(deformed) / arc_length(natural)
    if kind == "alignment":
        return direction_change_deg(natural, deformed)
    if kind == "slant":
        return rotation_deg(natural, deformed)
    if kind == "curvature":  # swept toward too straight: see SWEEP_SIGN
        return turning(natural, CUSP, COARSE) / max(turning(deformed, CUSP, COARSE), 1e-9)
    if kind == "continuity":
        return jerk(deformed) - jerk(natural)
    if kind == "placement":
        return stroke_gap(deformed) - stroke_gap(natural)
    if kind == "size":
        return height(deformed) / height(natural)
    if kind in ("order", "direction"):
        m = stroke_matches(natural, deformed)
        if kind == "order":
            return float(np.mean([j != k for k, (j, _) in enumerate(m)]))
        return float(np.mean([back for _, back in m]))
    raise ValueError(f"no measure for deformity {kind!r}")


def monotonicity(kind: str, amounts: Sequence[float], values: Sequence[float]) -> float:
    """Spearman rho of measured `values` against what the letter got at each amount
    (`applied`: the amount, or the switch of a discrete kind); NaN when either is constant."""
    from scipy import stats  # seconds to import; only sweeps need it

    given = [applied(kind, a) for a in amounts]
    if len(set(given)) < 2 or len(set(values)) < 2:
        return float("nan")
    return float(stats.spearmanr(given, values)[0])

"""What the judges see: fixed-length descriptions of one prepared character instance.

Every character goes through `shared.preprocessing.prepare` first (real and synthesized alike),
so a stroke is 100 time-uniform points in the normalized frame with a duration T in seconds and
a step dt = T / 99. From those the judge gets, per instance:

- shape: the pen-down path (strokes in writing order, concatenated) resampled by index to
  N_SHAPE points, x-block then y-block (2 N_SHAPE values);
- speed: |dp/dt| of every stroke divided by the instance's mean speed, concatenated and resampled
  to N_PROFILE values, plus log mean speed;
- curvature: the signed turning angle per step, concatenated and resampled to N_PROFILE values,
  plus log mean |kappa| (kappa = dtheta / ds) and the share of clockwise turning;
- timing: log total pen-down duration, number of strokes, time of the speed peak within each
  stroke (mean), speed peaks per stroke, log dimensionless jerk T^5/L^2 int |p'''|^2 dt.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from shared.preprocessing import Prepared, stroke_points

N_SHAPE = 32
N_PROFILE = 16
_EPS = 1e-9


def resample_index(values: np.ndarray, n: int) -> np.ndarray:
    """Linear interpolation of values (m, ...) at n points uniform over the index range."""
    m = len(values)
    src = np.linspace(0.0, 1.0, m)
    dst = np.linspace(0.0, 1.0, n)
    flat = values.reshape(m, -1)
    out = np.column_stack([np.interp(dst, src, flat[:, k]) for k in range(flat.shape[1])])
    return out.reshape(n, *values.shape[1:])


def path(p: Prepared) -> np.ndarray:
    """(S * 100, 2) pen-down points of all strokes in writing order."""
    return stroke_points(p.strokes).reshape(-1, 2)


def shape_vector(p: Prepared, n: int = N_SHAPE) -> np.ndarray:
    """The concatenated path resampled to n points: [x_1..x_n, y_1..y_n]."""
    return resample_index(path(p), n).T.reshape(-1)


def shape_matrix(items: Sequence[Prepared], n: int = N_SHAPE) -> np.ndarray:
    """(len(items), 2 n) shape vectors; RMS point distance = norm / sqrt(n)."""
    return np.array([shape_vector(p, n) for p in items]).reshape(len(items), 2 * n)


def stroke_velocity(pts: np.ndarray, duration: float) -> np.ndarray:
    """Central-difference velocity (100, 2) of one stroke on its time-uniform grid."""
    dt = max(float(duration), _EPS) / (len(pts) - 1)
    return np.gradient(pts, dt, axis=0)


def turning(pts: np.ndarray) -> np.ndarray:
    """Signed turning angle (rad) between successive steps, wrapped to (-pi, pi]; (n - 2,)."""
    d = np.diff(pts, axis=0)
    heading = np.arctan2(d[:, 1], d[:, 0])
    return np.angle(np.exp(1j * np.diff(heading)))


def speed_peaks(speed: np.ndarray, prominence: float = 0.1) -> int:
    """Interior local maxima of a speed profile above `prominence` times its maximum."""
    from scipy.signal import find_peaks

    idx, _ = find_peaks(speed, prominence=prominence * float(speed.max() + _EPS))
    return max(1, len(idx))


def dimensionless_jerk(pts: np.ndarray, duration: float) -> float:
    """log of T^5 / L^2 * sum |p'''|^2 dt (L = path length): smoothness, scale-free."""
    dt = max(float(duration), _EPS) / (len(pts) - 1)
    jerk = np.diff(pts, n=3, axis=0) / dt**3
    length = float(np.linalg.norm(np.diff(pts, axis=0), axis=1).sum())
    value = (duration**5 / max(length, _EPS) ** 2) * float((jerk**2).sum() * dt)
    return float(np.log(value + _EPS))


def features(p: Prepared) -> np.ndarray:
    """The judge's feature vector of one instance (see the module docstring for the layout)."""
    strokes = stroke_points(p.strokes)
    speeds, turns, peaks, peak_times, jerks, kappas = [], [], [], [], [], []
    for pts, T in zip(strokes, p.durations, strict=True):
        v = np.linalg.norm(stroke_velocity(pts, T), axis=1)
        th = turning(pts)
        ds = np.linalg.norm(np.diff(pts, axis=0), axis=1)
        speeds.append(v)
        turns.append(th)
        peaks.append(speed_peaks(v))
        peak_times.append(np.argmax(v) / (len(v) - 1))
        jerks.append(dimensionless_jerk(pts, T))
        kappas.append(np.abs(th) / np.maximum(0.5 * (ds[1:] + ds[:-1]), _EPS))
    speed = np.concatenate(speeds)
    turn = np.concatenate(turns)
    mean_speed = float(speed.mean()) + _EPS
    summary = [
        np.log(mean_speed),
        float(np.log(np.mean(np.concatenate(kappas)) + _EPS)),
        float(np.mean(turn < 0)),
        float(np.log(np.sum(p.durations) + _EPS)),
        float(p.n_strokes),
        float(np.mean(peak_times)),
        float(np.mean(peaks)),
        float(np.mean(jerks)),
    ]
    return np.concatenate(
        [
            shape_vector(p),
            resample_index(speed / mean_speed, N_PROFILE),
            resample_index(turn, N_PROFILE),
            summary,
        ]
    )


def feature_names() -> list[str]:
    """Names of the columns of `features`, in order."""
    return (
        [f"shape_x{i}" for i in range(N_SHAPE)]
        + [f"shape_y{i}" for i in range(N_SHAPE)]
        + [f"speed{i}" for i in range(N_PROFILE)]
        + [f"turn{i}" for i in range(N_PROFILE)]
        + [
            "log_mean_speed",
            "log_mean_abs_curvature",
            "clockwise_share",
            "log_duration",
            "n_strokes",
            "speed_peak_time",
            "speed_peaks",
            "log_jerk",
        ]
    )


def feature_matrix(items: Sequence[Prepared]) -> np.ndarray:
    """(len(items), n_features) judge features."""
    return np.array([features(p) for p in items]).reshape(len(items), len(feature_names()))


FEATURE_GROUPS = {
    "shape": ("shape_",),
    "speed": ("speed", "log_mean_speed"),
    "curvature": ("turn", "log_mean_abs_curvature", "clockwise_share"),
    "timing": ("log_duration", "n_strokes", "speed_peak_time", "speed_peaks", "log_jerk"),
}


def feature_groups() -> dict[str, np.ndarray]:
    """Boolean column masks of the feature groups (shape, speed, curvature, timing)."""
    names = feature_names()
    timing = set(FEATURE_GROUPS["timing"])

    def member(name: str, group: str) -> bool:
        if group != "timing" and name in timing:
            return False
        return any(name.startswith(p) for p in FEATURE_GROUPS[group])

    return {g: np.array([member(n, g) for n in names]) for g in FEATURE_GROUPS}

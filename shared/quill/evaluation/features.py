"""What the judges see: fixed-length descriptions of one prepared character instance.

Every character goes through `quill.preprocessing.prepare` first (real and synthesized alike),
so a stroke is 100 time-uniform points in the normalized frame with a duration T in seconds.
Millimetres are p_mm = p_norm * norm.scale (one scale for both axes: aspect ratio kept).

For the kinematic features each stroke is re-sampled at a fixed TIME step DT (a cubic spline
through the 100 points at t_i = i T / 99, evaluated at t = 0, DT, 2 DT, ...), so people and a
generator are compared at the same time resolution whatever their stroke durations. On that
grid q_k (mm), per stroke:

- velocity v_k = (q_{k+1} - q_k) / DT, speed |v_k| (mm/s);
- chord at lag L: c_k = q_{k+L} - q_k, heading h_k = atan2(c_k), turning
  tau_k^L = wrap(h_{k+L} - h_k) (chords shorter than 1 % of the letter size are dropped, their
  heading is noise), and its change d_k^L = wrap(tau_{k+L}^L - tau_k^L) (the high-frequency
  part: zero on a circle, large where the direction wobbles);
- curvature kappa_k = tau_k^1 / |c_k| (1/mm) and the speed-curvature power law
  log v = a + beta log R, R = 1 / |kappa| (people: beta ~ 1/3).

Columns (prefix -> group of `feature_groups`):

- ``shape_`` (shape): the pen-down path (strokes in writing order) resampled by index to N_SHAPE
  points, normalized frame (same as `shape_vector`);
- ``traj_`` (shape): the pen-down path resampled by TIME to N_TRAJ points, centred on the
  bounding box and divided by the letter size U = max(width, height), plus the velocity at those
  points divided by the mean speed;
- ``size_`` (size): width, height (mm), log(width / height), log path length / U;
- ``speed_`` (speed): the speed profile over pen-down time resampled to N_PROFILE values
  (divided by the mean), log mean and peak speed, coefficient of variation, pause share
  (time below 10 % of the stroke's peak speed), speed at stroke start and end / peak, log mean
  |acceleration| / mean speed * 1 s;
- ``turn_`` and ``curv_`` (curvature): the lag-1 turning profile resampled to N_PROFILE values;
  for each lag L in LAGS mean |tau^L|, std tau^L, log mean (d^L)^2; log median and 90th
  percentile |kappa|, power-law slope beta and correlation, clockwise share, inflections per
  second;
- ``time_`` (timing): log total duration, number of strokes, log mean stroke duration, speed
  peaks per stroke and per second, mean time of the speed peak in its stroke, log
  dimensionless jerk;
- ``rel_`` (strokes): for stroke j = 2 .. 1 + N_REL relative to stroke 1, in units of U: start,
  centroid, jump from the end of stroke j - 1, log size ratio (bounding-box diagonal), direction
  (cos, sin) of its start-to-end chord, log duration ratio; its junctions with the strokes
  before it, as log(gap / U + GAP_FLOOR): the gap from its start, from its end and its smallest
  gap (0 where it touches or crosses them), the gaps from the start and the end of stroke 1 to
  it; where the closest approach to stroke 1 lies along stroke j and along stroke 1 (0..1).
  NaN when the letter has no stroke j.
"""

from __future__ import annotations

from collections.abc import Sequence
from functools import cache

import numpy as np
from scipy.interpolate import CubicSpline

from quill.preprocessing import Prepared, stroke_points

__all__ = [
    "N_SHAPE",
    "N_PROFILE",
    "N_TRAJ",
    "N_REL",
    "N_REL_COLS",
    "GAP_FLOOR",
    "DT",
    "LAGS",
    "resample_index",
    "path",
    "shape_vector",
    "shape_matrix",
    "stroke_velocity",
    "turning",
    "speed_peaks",
    "dimensionless_jerk",
    "time_resample",
    "features",
    "feature_names",
    "feature_matrix",
    "feature_matrices",
    "FEATURE_GROUPS",
    "TRAJECTORY_PREFIXES",
    "columns",
    "feature_groups",
]

N_SHAPE = 32
N_PROFILE = 16
N_TRAJ = 24
N_REL = 2
N_REL_COLS = 17
GAP_FLOOR = 0.02  # letter sizes: gaps below this count as touching
DT = 0.012  # s: the common time step of the kinematic features
LAGS = (1, 2, 4, 8)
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


def time_resample(pts: np.ndarray, duration: float, dt: float = DT) -> np.ndarray:
    """A stroke (n, 2) on its time-uniform grid over [0, duration], at t = 0, dt, 2 dt, ...

    Cubic spline through the points; (m, 2) with m = floor(duration / dt) + 1, at least 3.
    """
    T = max(float(duration), _EPS)
    m = int(np.floor(T / dt)) + 1
    grid = np.arange(m) * dt if m >= 3 else np.linspace(0.0, T, 3)
    return CubicSpline(np.linspace(0.0, T, len(pts)), pts, axis=0)(grid)


def _wrap(a: np.ndarray) -> np.ndarray:
    return (a + np.pi) % (2 * np.pi) - np.pi


def _lag_turns(q: np.ndarray, lag: int, min_chord: float) -> tuple[np.ndarray, np.ndarray]:
    """Turning tau^lag and its change d^lag of one time-resampled stroke (NaN where masked)."""
    if len(q) <= 2 * lag:
        return np.array([np.nan]), np.array([np.nan])
    c = q[lag:] - q[:-lag]
    ok = np.linalg.norm(c, axis=1) >= min_chord
    h = np.arctan2(c[:, 1], c[:, 0])
    tau = _wrap(h[lag:] - h[:-lag])
    tau[~(ok[lag:] & ok[:-lag])] = np.nan
    d = _wrap(tau[lag:] - tau[:-lag]) if len(tau) > lag else np.array([np.nan])
    return tau, d


def _nanstat(fn, x: np.ndarray, default: float = 0.0) -> float:
    x = x[np.isfinite(x)]
    return float(fn(x)) if len(x) else default


def _kinematics(p: Prepared, strokes_mm: np.ndarray, size: float) -> dict[str, np.ndarray]:
    """Speed, turning and curvature features on the common time grid (see module doc)."""
    min_chord = 0.01 * size
    speeds, accs, turns1, kap, logv, logr = [], [], [], [], [], []
    lag_tau = {L: [] for L in LAGS}
    lag_d = {L: [] for L in LAGS}
    pause, start_v, end_v, peaks, peak_t, jerks = [], [], [], [], [], []
    for pts, T in zip(strokes_mm, p.durations, strict=True):
        q = time_resample(pts, T)
        step = np.diff(q, axis=0)
        ds = np.linalg.norm(step, axis=1)
        v = ds / DT
        vmax = float(v.max()) + _EPS
        speeds.append(v)
        accs.append(np.abs(np.diff(v)) / DT)
        pause.append(float(np.mean(v < 0.1 * vmax)))
        n5 = max(1, len(v) // 20)
        start_v.append(float(v[:n5].mean()) / vmax)
        end_v.append(float(v[-n5:].mean()) / vmax)
        peaks.append(speed_peaks(v))
        peak_t.append(np.argmax(v) / max(len(v) - 1, 1))
        jerks.append(dimensionless_jerk(pts, T))
        for L in LAGS:
            tau, d = _lag_turns(q, L, min_chord)
            lag_tau[L].append(tau)
            lag_d[L].append(d)
        t1 = lag_tau[1][-1]
        turns1.append(np.nan_to_num(t1))
        chord = 0.5 * (ds[1:] + ds[:-1])
        k = np.abs(t1) / np.maximum(chord, _EPS)
        kap.append(k)
        vm = 0.5 * (v[1:] + v[:-1])
        good = np.isfinite(k) & (k > _EPS) & (vm > 0.05 * vmax)
        logv.append(np.log(vm[good]))
        logr.append(-np.log(k[good]))
    speed = np.concatenate(speeds)
    mean_v = float(speed.mean()) + _EPS
    acc = np.concatenate(accs) if sum(len(a) for a in accs) else np.zeros(1)
    turn1 = np.concatenate(turns1)
    kappa = np.concatenate(kap)
    lv, lr = np.concatenate(logv), np.concatenate(logr)
    if len(lv) > 3 and lr.std() > _EPS and lv.std() > _EPS:
        beta, _ = np.polyfit(lr, lv, 1)
        corr = float(np.corrcoef(lr, lv)[0, 1])
    else:
        beta, corr = 0.0, 0.0
    total_T = float(np.sum(p.durations)) + _EPS
    sign = np.sign(turn1[np.abs(turn1) > 1e-3])
    inflections = float(np.sum(sign[1:] != sign[:-1])) if len(sign) > 1 else 0.0
    lag_stats = []
    for L in LAGS:
        tau, d = np.concatenate(lag_tau[L]), np.concatenate(lag_d[L])
        lag_stats += [
            _nanstat(lambda x: np.mean(np.abs(x)), tau),
            _nanstat(np.std, tau),
            float(np.log(_nanstat(lambda x: np.mean(x**2), d) + 1e-8)),
        ]
    return {
        "speed_profile": resample_index(speed / mean_v, N_PROFILE),
        "speed_stats": np.array(
            [
                np.log(mean_v),
                np.log(speed.max() + _EPS),
                speed.std() / mean_v,
                np.mean(pause),
                np.mean(start_v),
                np.mean(end_v),
                np.log(acc.mean() / mean_v + _EPS),
            ]
        ),
        "turn_profile": resample_index(turn1, N_PROFILE),
        "curv_stats": np.array(
            lag_stats
            + [
                _nanstat(lambda x: np.log(np.median(x) + _EPS), kappa),
                _nanstat(lambda x: np.log(np.percentile(x, 90) + _EPS), kappa),
                float(beta),
                corr,
                float(np.mean(turn1 < 0)),
                inflections / total_T,
            ]
        ),
        "time_stats": np.array(
            [
                np.log(total_T),
                float(p.n_strokes),
                np.log(total_T / p.n_strokes),
                float(np.mean(peaks)),
                float(np.sum(peaks)) / total_T,
                float(np.mean(peak_t)),
                float(np.mean(jerks)),
            ]
        ),
    }


def _log_gap(d: np.ndarray | float) -> np.ndarray | float:
    """log(distance / U + GAP_FLOOR): touching (0) and a near miss stay apart."""
    return np.log(d + GAP_FLOOR)


def _relations(strokes_mm: np.ndarray, durations: np.ndarray, size: float) -> np.ndarray:
    """Stroke j = 2 .. 1 + N_REL relative to stroke 1 (and the strokes before it), in
    letter-size units (NaN if absent)."""
    out = np.full((N_REL, N_REL_COLS), np.nan)
    first = strokes_mm[0]
    diag = lambda s: float(np.linalg.norm(np.ptp(s, axis=0))) + _EPS  # noqa: E731
    for j in range(1, min(len(strokes_mm), N_REL + 1)):
        s = strokes_mm[j]
        chord = s[-1] - s[0]
        angle = np.arctan2(chord[1], chord[0])
        before = strokes_mm[:j].reshape(-1, 2)
        d = np.sqrt(((s[:, None] - before[None]) ** 2).sum(-1)) / size  # (100, 100 j)
        d1 = d[:, : len(first)]  # to stroke 1
        i, k = np.unravel_index(np.argmin(d1), d1.shape)
        out[j - 1] = np.concatenate(
            [
                (s[0] - first[0]) / size,
                (s.mean(axis=0) - first.mean(axis=0)) / size,
                (s[0] - strokes_mm[j - 1][-1]) / size,
                [np.log(diag(s) / diag(first))],
                [np.cos(angle), np.sin(angle)],
                [np.log((durations[j] + _EPS) / (durations[0] + _EPS))],
                _log_gap(np.array([d[0].min(), d[-1].min(), d.min()])),
                _log_gap(np.array([d1[:, 0].min(), d1[:, -1].min()])),
                [i / (len(s) - 1), k / (len(first) - 1)],
            ]
        )
    return out.reshape(-1)


def _trajectory(strokes_mm: np.ndarray, durations: np.ndarray, size: float) -> np.ndarray:
    """Pen-down path resampled by time to N_TRAJ points (centred, / size) and its velocity."""
    n = strokes_mm.shape[1]
    t = np.concatenate(
        [np.sum(durations[:i]) + np.linspace(0, durations[i], n) for i in range(len(durations))]
    )
    t = t + 1e-9 * np.arange(len(t))  # strictly rising across stroke joins
    pts = strokes_mm.reshape(-1, 2)
    lo, hi = pts.min(axis=0), pts.max(axis=0)
    grid = np.linspace(t[0], t[-1], N_TRAJ)
    xy = np.column_stack([np.interp(grid, t, pts[:, k]) for k in range(2)])
    xy = (xy - 0.5 * (lo + hi)) / size
    vel = np.concatenate(
        [stroke_velocity(s, T) for s, T in zip(strokes_mm, durations, strict=True)]
    )
    v = np.column_stack([np.interp(grid, t, vel[:, k]) for k in range(2)])
    v = v / (np.linalg.norm(vel, axis=1).mean() + _EPS)
    return np.concatenate([xy.T.reshape(-1), v.T.reshape(-1)])


def features(p: Prepared) -> np.ndarray:
    """The judge's feature vector of one instance (see the module docstring for the layout)."""
    strokes_mm = stroke_points(p.strokes) * float(p.norm.scale)
    pts = strokes_mm.reshape(-1, 2)
    w, h = np.ptp(pts, axis=0) + 1e-6
    size = float(max(w, h))
    length = float(np.sum(np.linalg.norm(np.diff(strokes_mm, axis=1), axis=2)))
    kin = _kinematics(p, strokes_mm, size)
    return np.concatenate(
        [
            shape_vector(p),
            _trajectory(strokes_mm, p.durations, size),
            [w, h, np.log(w / h), np.log(length / size)],
            kin["speed_profile"],
            kin["speed_stats"],
            kin["turn_profile"],
            kin["curv_stats"],
            kin["time_stats"],
            _relations(strokes_mm, p.durations, size),
        ]
    )


@cache
def _names() -> tuple[str, ...]:
    lag = [f"curv_lag{L}_{s}" for L in LAGS for s in ("mean_abs", "std", "log_hf")]
    rel = [
        f"rel{j}_{s}"
        for j in range(2, N_REL + 2)
        for s in (
            "start_x",
            "start_y",
            "centroid_x",
            "centroid_y",
            "jump_x",
            "jump_y",
            "log_size",
            "dir_cos",
            "dir_sin",
            "log_duration",
            "gap_start",
            "gap_end",
            "gap_min",
            "gap_first_start",
            "gap_first_end",
            "near_pos",
            "near_pos_first",
        )
    ]
    return tuple(
        [f"shape_x{i}" for i in range(N_SHAPE)]
        + [f"shape_y{i}" for i in range(N_SHAPE)]
        + [f"traj_{c}{i}" for c in ("x", "y", "vx", "vy") for i in range(N_TRAJ)]
        + ["size_width_mm", "size_height_mm", "size_log_aspect", "size_log_length"]
        + [f"speed_profile{i}" for i in range(N_PROFILE)]
        + [
            "speed_log_mean",
            "speed_log_peak",
            "speed_cv",
            "speed_pause_share",
            "speed_start",
            "speed_end",
            "speed_log_acc",
        ]
        + [f"turn_profile{i}" for i in range(N_PROFILE)]
        + lag
        + [
            "curv_log_median_kappa",
            "curv_log_p90_kappa",
            "curv_power_law_beta",
            "curv_power_law_corr",
            "curv_clockwise_share",
            "curv_inflections_per_s",
        ]
        + [
            "time_log_duration",
            "time_n_strokes",
            "time_log_stroke_duration",
            "time_peaks_per_stroke",
            "time_peaks_per_s",
            "time_peak_position",
            "time_log_jerk",
        ]
        + rel
    )


def feature_names() -> list[str]:
    """Names of the columns of `features`, in order."""
    return list(_names())


def feature_matrix(items: Sequence[Prepared]) -> np.ndarray:
    """(len(items), n_features) judge features (NaN marks an absent stroke j >= 2)."""
    return np.array([features(p) for p in items]).reshape(len(items), len(_names()))


def feature_matrices(sets: Sequence[Sequence[Prepared]], n_jobs: int = 1) -> list[np.ndarray]:
    """`feature_matrix` of every set; with n_jobs > 1 the letters of all sets in chunks over
    n_jobs processes (loky, one BLAS thread each): the same numbers, as every letter's
    features are its own."""
    items = [p for s in sets for p in s]
    if n_jobs <= 1 or len(items) < 2:
        return [feature_matrix(s) for s in sets]
    from joblib import Parallel, delayed, parallel_config

    chunks = np.array_split(np.arange(len(items)), min(len(items), 4 * n_jobs))
    with parallel_config(backend="loky", inner_max_num_threads=1):
        got = Parallel(n_jobs=n_jobs)(
            delayed(feature_matrix)([items[i] for i in c]) for c in chunks if len(c)
        )
    X = np.vstack(got)
    ends = np.cumsum([len(s) for s in sets])
    return [X[e - len(s) : e] for s, e in zip(sets, ends, strict=True)]


FEATURE_GROUPS = {
    "shape": ("shape_", "traj_"),
    "size": ("size_",),
    "speed": ("speed_",),
    "curvature": ("turn_", "curv_"),
    "timing": ("time_",),
    "strokes": ("rel",),
}
TRAJECTORY_PREFIXES = ("traj_",)  # what the k-NN judge compares (time-aligned path, velocity)


def columns(prefixes: Sequence[str]) -> np.ndarray:
    """Boolean column mask of the features whose names start with one of `prefixes`."""
    return np.array([n.startswith(tuple(prefixes)) for n in _names()])


def feature_groups() -> dict[str, np.ndarray]:
    """Boolean column masks of the feature groups (shape, size, speed, curvature, timing,
    strokes); every column is in exactly one group."""
    return {g: columns(prefixes) for g, prefixes in FEATURE_GROUPS.items()}

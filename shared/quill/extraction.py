"""Sigma-lognormal extraction: characteristic-point initialization, bounded least squares, greedy K.

`extract(xy, t)` fits K lognormal components (see `quill.lognormal`) to one stroke.

- Time base: t=None means the phase grid z_i = 0.01 i (a 100-point stroke spans [0, 0.99], the
  lead's UJI layout); real time stamps (s) are used as given, after dropping repeated stamps
  and, if the spacing is not uniform, cubic-spline resampling to a uniform grid of the median
  step. Internally time maps to tau in [0, 1] and lengths to a unit bounding box; results are
  mapped back exactly (time-rescaling identity).
- Observed velocity: interval averages v_i = (xy_{i+1} - xy_i)/dt; the model's is computed the
  same way from the closed-form positions, so a noise-free stroke is fitted exactly.
- Initialization (RXZERO, O'Reilly & Plamondon 2009, reference bugs fixed): peaks of the lightly
  smoothed speed, characteristic points t1..t5 with sub-sample precision, the nine
  (sigma formula, point pair) candidates for (D, t0, mu, sigma) with guards for beta >= 1 and
  ln beta = 0, angles from unwrapped directions; XZERO-style removal of the other components.
- Refinement: `least_squares(method="trf")` (as quill.trust_region runs it) with an analytic
  Jacobian on the velocity residual plus POSITION_WEIGHT times the position residual. The
  solver varies the peak time t3 = t0 + e^{mu - sigma^2} instead of t0 (far better
  conditioned); bounds: 0 < D <= D_MAX,
  t3 in T3_RANGE, e^mu in [0.005, 3] durations, sigma in SIGMA_BOUNDS, angles and start free.
- Greedy: a component is added at the largest residual speed peak while SNR < target, K < k_max
  and the addition gains at least MIN_GAIN_DB.

SNR is on velocity: 10 log10(sum |v|^2 / sum |v - v_hat|^2), in dB, over the N - 1 intervals.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np
from scipy.interpolate import make_interp_spline
from scipy.linalg import cholesky_banded
from scipy.ndimage import gaussian_filter1d
from scipy.special import ndtr

from quill import lognormal as lgn
from quill.blas import one_blas_thread
from quill.trust_region import trf

__all__ = [
    "SNR_TARGET_DB",
    "K_MAX",
    "MIN_POINTS",
    "MIN_SNR_DB",
    "SIGMA_BOUNDS",
    "SIGMA_DEFAULT",
    "D_MAX",
    "TURN_MAX",
    "THETA_MID_MAX",
    "T3_RANGE",
    "MU_RANGE",
    "PEAK_FRACTION",
    "PEAK_PROMINENCE",
    "FLAT_SPEED",
    "EDGE_FRACTION",
    "SPEED_SMOOTH",
    "PEAK_SEARCH",
    "POSITION_WEIGHT",
    "LENGTH_SLACK",
    "LENGTH_WEIGHT",
    "GREEDY_TRIES",
    "MIN_GAIN_DB",
    "MAX_NFEV",
    "TOL",
    "Fit",
    "extract",
    "snr_db",
    "lognormal_from_points",
    "refit",
]

SNR_TARGET_DB = 25.0
K_MAX = 10
MIN_POINTS = 8
MIN_SNR_DB = 10.0  # a finished fit below this is returned with ok=False, reason "low_snr"
SIGMA_BOUNDS = (0.02, 1.5)
SIGMA_DEFAULT = 0.3  # used when only one side of a peak is observed
D_MAX = 5.0  # longest component, in bounding-box sides
TURN_MAX = 2 * np.pi  # largest |theta_e - theta_s| of one component
# largest |theta_mid| of a component: with x_scale="jac" the angle of a component of tiny D
# has a near-zero Jacobian column and an enormous step scale; unbounded, a solve once sent it
# to 1.9e81 (a fit at 22 dB whose angle no float32 sine can evaluate). Canonical angles start
# within [-pi, pi] plus K_MAX turns, far inside this.
THETA_MID_MAX = 64 * np.pi
T3_RANGE = (-0.25, 1.25)  # speed-peak times, in durations from the first sample
MU_RANGE = (np.log(5e-3), np.log(3.0))  # e^mu in durations
PEAK_FRACTION = 1.0 / 12.0  # initial peaks must reach v_max / 12
PEAK_PROMINENCE = 0.03  # of max speed, for initial and residual peaks
FLAT_SPEED = 0.05  # speed range below this share of its max: "no_speed_peak"
EDGE_FRACTION = 0.01  # t1 / t5: speed below 1% of the peak
SPEED_SMOOTH = 1.0  # Gaussian sigma (samples) of the speed used for peak detection
PEAK_SEARCH = 3  # samples a peak may move once the other components are removed
POSITION_WEIGHT = 1.0  # weight of the position residual (unit box, tau in [0, 1]); > 0
LENGTH_SLACK = 1.2  # sum_j D_j may exceed the path length L by this factor at no cost
LENGTH_WEIGHT = 1.0  # beyond it, an excess of x L costs (LENGTH_WEIGHT x)^2 of sum |v|^2

GREEDY_TRIES = 3  # residual maxima tried, largest first, until one gains MIN_GAIN_DB
MIN_GAIN_DB = 0.1  # a greedy addition must improve the SNR by at least this much
MAX_NFEV = 50  # per least-squares call
TOL = 1e-4  # ftol = xtol = gtol of the least-squares calls


@dataclass(frozen=True)
class Fit:
    """Extraction result: params (K, 6) in the caller's time base and length unit, start (2,).

    ok=False comes with a short `reason`; params and start are finite all the same (params
    possibly empty, then snr_db = 0). `n_iter` counts residual evaluations over all solves.
    """

    params: np.ndarray
    start: np.ndarray
    snr_db: float
    ok: bool
    reason: str = ""
    n_iter: int = 0

    @property
    def n_components(self) -> int:
        return len(self.params)


def extract(
    xy: np.ndarray,
    t: np.ndarray | None = None,
    *,
    snr_target_db: float = SNR_TARGET_DB,
    k_max: int = K_MAX,
    min_snr_db: float = MIN_SNR_DB,
) -> Fit:
    """Fit sigma-lognormal components to one stroke xy (N, 2) sampled at t (N,) or the phase grid.

    params (K, 6) are in the units of xy and t (t0 absolute in that time base, mu the log of
    its unit), sorted by peak time; start is the fitted zeta_0. Bad data never raises (only
    wrongly shaped arrays do) and never yields non-finite numbers: see `Fit`.
    """
    sig = _signal(xy, t)
    if isinstance(sig, str):
        return _failed(xy, sig)
    comps = _initial_components(sig, k_max)
    if isinstance(comps, str):
        return _failed(xy, comps)
    try:
        with one_blas_thread():
            state = _greedy(sig, comps, snr_target_db, k_max)
    except (ValueError, np.linalg.LinAlgError) as exc:  # solver breakdown on degenerate data
        return _failed(xy, f"solver_error: {exc}")
    params, start = _to_caller(sig, state)
    if not (np.isfinite(params).all() and np.isfinite(start).all() and np.isfinite(state.snr_db)):
        return _failed(xy, "non_finite_fit", state.nfev)
    ok = state.snr_db >= min_snr_db
    return Fit(params, start, float(state.snr_db), ok, "" if ok else "low_snr", state.nfev)


def snr_db(v: np.ndarray, v_hat: np.ndarray) -> float:
    """10 log10(sum |v|^2 / sum |v - v_hat|^2) in dB (inf for a perfect fit)."""
    v = np.asarray(v, dtype=float)
    err = float(np.sum((v - v_hat) ** 2))
    sig = float(np.sum(v**2))
    if err <= 0.0:
        return float("inf")
    return 10.0 * np.log10(sig / err) if sig > 0 else float("-inf")


def lognormal_from_points(times: np.ndarray, speeds: np.ndarray) -> np.ndarray:
    """Candidates (D, t0, mu, sigma) from speeds (v2, v3, v4) at t2 < t3 < t4; shape (m, 4).

    sigma^2 = -2 - 2 ln b - 1/(2 ln b) for b = v2/v3 and b = v4/v3 (only 0 < b < 1), and
    sigma^2 = 2 sqrt(1 + ln^2(v4/v2)) - 2 (only v4 != v2); then for each pair (i, j):
    mu = ln((t_i - t_j)/(e^{-a_i} - e^{-a_j})), t0 = t_i - e^{mu - a_i},
    D = sqrt(2 pi) sigma v3 e^{mu - sigma^2/2}. Branches that are not finite are dropped.
    """
    t2, t3, t4 = (float(x) for x in times)
    v2, v3, v4 = (float(x) for x in speeds)
    sig2 = []
    if v3 > 0:
        for b in (v2 / v3, v4 / v3):
            if 0.0 < b < 1.0:
                lb = np.log(b)
                sig2.append(-2.0 - 2.0 * lb - 1.0 / (2.0 * lb))
    if v2 > 0 and v4 > 0 and v2 != v4:
        sig2.append(2.0 * np.sqrt(1.0 + np.log(v4 / v2) ** 2) - 2.0)
    sigmas = [float(np.sqrt(s)) for s in sig2 if np.isfinite(s) and s > 0]
    pairs = ((0, 1), (1, 2), (0, 2)) if t2 < t3 < t4 else ()
    return _candidates(np.array([t2, t3, t4]), v3, sigmas, pairs, (1, 2, 3))


def _candidates(t: np.ndarray, v3: float, sigmas, pairs, slots: tuple[int, ...]) -> np.ndarray:
    """(D, t0, mu, sigma) for every sigma and pair; t[k] is characteristic point slots[k]+1."""
    out = []
    for s in sigmas:
        a = lgn.characteristic_offsets(s)[list(slots)]
        for i, j in pairs:
            den = np.exp(-a[i]) - np.exp(-a[j])
            ratio = (t[i] - t[j]) / den if den != 0 else np.nan
            if not ratio > 0:
                continue
            mu = np.log(ratio)
            d = np.sqrt(2 * np.pi) * s * v3 * np.exp(mu - 0.5 * s * s)
            out.append((d, t[i] - np.exp(mu - a[i]), mu, s))
    return np.array(out, dtype=float).reshape(-1, 4)


# --- the stroke in the internal frame -------------------------------------------------------


@dataclass(frozen=True)
class _Signal:
    """A stroke on a uniform tau grid in [0, 1], positions in a unit box, observed velocity."""

    tau: np.ndarray  # (n,)
    xy: np.ndarray  # (n, 2)
    tm: np.ndarray  # (n-1,) interval midpoints
    vel: np.ndarray  # (n-1, 2) interval-average velocity
    whiten: tuple[np.ndarray, np.ndarray]  # banded U with U^T U = A^T A (see _residuals)
    t_offset: float  # caller time = t_offset + t_scale tau
    t_scale: float
    origin: np.ndarray  # caller position = origin + length * internal position
    length: float
    path: float  # path length L in the unit box
    energy: float  # sum |v|^2 of the observed velocity

    @property
    def dtau(self) -> float:
        return float(self.tau[1] - self.tau[0])

    @cached_property
    def whiten_ones(self) -> np.ndarray:
        """U 1 (n,): the whitened derivative of the residual by the start point's x or y."""
        return _apply_whitener(self, np.ones((len(self.tau), 1)))[:, 0]


def _signal(xy: np.ndarray, t: np.ndarray | None) -> _Signal | str:
    """Validate a stroke and move it into the internal frame; a reason string on failure."""
    xy = np.asarray(xy, dtype=float)
    if xy.ndim != 2 or xy.shape[1] != 2:
        raise ValueError(f"xy must be (N, 2), got {xy.shape}")
    t = np.arange(len(xy)) * 0.01 if t is None else np.asarray(t, dtype=float)
    if t.shape != (len(xy),):
        raise ValueError(f"t must be (N,) = ({len(xy)},), got {t.shape}")
    if len(xy) < MIN_POINTS:
        return "too_short"
    if not (np.isfinite(xy).all() and np.isfinite(t).all()):
        return "non_finite_input"
    keep = np.concatenate([[True], np.diff(t) > 0])
    t, xy = t[keep], xy[keep]
    if len(t) < MIN_POINTS or np.any(np.diff(t) <= 0):
        return "bad_time_stamps"
    step = float(np.median(np.diff(t)))
    if np.max(np.abs(np.diff(t) - step)) > 1e-3 * step:
        n = int(np.clip(round((t[-1] - t[0]) / step) + 1, MIN_POINTS, 1000))
        grid = np.linspace(t[0], t[-1], n)
        xy, t = make_interp_spline(t, xy, k=3)(grid), grid
    length = float(np.max(np.ptp(xy, axis=0)))
    if not length > 0:
        return "no_motion"
    span = float(t[-1] - t[0])
    tau = np.linspace(0.0, 1.0, len(t))  # uniform to within 1e-3 of a step: exactly uniform
    pos = (xy - xy[0]) / length
    vel = np.diff(pos, axis=0) / (tau[1] - tau[0])
    tm = 0.5 * (tau[1:] + tau[:-1])
    return _Signal(
        tau,
        pos,
        tm,
        vel,
        _whitener(len(tau), tau[1] - tau[0]),
        float(t[0]),
        span,
        xy[0].copy(),
        length,
        max(float(np.linalg.norm(np.diff(pos, axis=0), axis=1).sum()), 1e-12),
        float(np.sum(vel**2)),
    )


def _whitener(n: int, dtau: float) -> tuple[np.ndarray, np.ndarray]:
    """Diagonal and superdiagonal of U, U^T U = Dif^T Dif / dtau^2 + w^2 I (tridiagonal, SPD)."""
    a = 1.0 / dtau**2
    ab = np.zeros((2, n))
    ab[0, 1:] = -a
    ab[1] = 2 * a + POSITION_WEIGHT**2
    ab[1, [0, -1]] = a + POSITION_WEIGHT**2
    u = cholesky_banded(ab, lower=False)
    return u[1], u[0, 1:]


def _apply_whitener(sig: _Signal, e: np.ndarray) -> np.ndarray:
    """U e along axis -2 of e (..., n, m): (U e)_i = d_i e_i + o_i e_{i+1}."""
    d, o = sig.whiten
    out = d[:, None] * e
    out[..., :-1, :] += o[:, None] * e[..., 1:, :]
    return out


# --- initialization --------------------------------------------------------------------------


def _smooth_speed(vel: np.ndarray) -> np.ndarray:
    """Speed |v| lightly Gaussian-smoothed for peak and characteristic-point detection."""
    return gaussian_filter1d(np.hypot(vel[:, 0], vel[:, 1]), SPEED_SMOOTH, mode="nearest")


def _peaks(s: np.ndarray, floor: float) -> np.ndarray:
    """Interior local maxima of s above `floor` with prominence >= PEAK_PROMINENCE max(s).

    `scipy.signal.find_peaks(s, height=floor, prominence=PEAK_PROMINENCE * max(s))`, exactly
    (a plateau's peak at its middle, rounded down; the prominence over the whole signal),
    without importing scipy.signal (0.3-1 s at a learner's first extraction).
    """
    s = np.asarray(s, dtype=float)
    n = len(s)
    if n < 3:
        return np.zeros(0, dtype=int)
    start = np.flatnonzero(np.concatenate([[True], s[1:] != s[:-1]]))  # runs of equal values
    end = np.append(start[1:], n) - 1
    v = s[start]
    top = np.flatnonzero((v[1:-1] > v[:-2]) & (v[1:-1] > v[2:])) + 1
    peaks = (start[top] + end[top]) // 2
    peaks = peaks[s[peaks] >= floor]
    if len(peaks) == 0:
        return peaks
    idx = np.arange(n)
    h = s[peaks, None]
    higher = s > h  # (P, n)
    before, after = idx < peaks[:, None], idx > peaks[:, None]
    lo = np.where(higher & before, idx, -1).max(axis=1, keepdims=True)
    hi = np.where(higher & after, idx, n).min(axis=1, keepdims=True)
    left = np.where((idx > lo) & ~after, s, np.inf).min(axis=1)
    right = np.where((idx < hi) & ~before, s, np.inf).min(axis=1)
    prominence = s[peaks] - np.maximum(left, right)
    return peaks[prominence >= PEAK_PROMINENCE * float(s.max())]


def _zero_crossing(dd: np.ndarray, lo: int, hi: int, backwards: bool) -> float | None:
    """Sub-sample index nearest the peak where dd (second difference, < 0 there) turns >= 0."""
    idx = np.arange(lo, hi + 1)
    pos = idx[dd[idx] >= 0]
    if len(pos) == 0:
        return None
    i = int(pos.max()) if backwards else int(pos.min())
    j = i + 1 if backwards else i - 1  # neighbour toward the peak, where dd < 0
    if not 0 <= j < len(dd):
        return float(i)
    return i + (j - i) * dd[i] / (dd[i] - dd[j])


def _characteristic_points(s: np.ndarray, p: int) -> tuple[float, ...]:
    """Float sample positions (t1, t2, t3, t4, t5) around peak index p; t2/t4 NaN if unseen.

    t3: parabolic peak; t1/t5: nearest local minimum or < 1% of the peak (else the ends);
    t2/t4: nearest sign change of the second difference before/after the peak.
    """
    m = len(s)
    t3 = float(p)
    if 0 < p < m - 1:
        den = s[p - 1] - 2 * s[p] + s[p + 1]
        if den < 0:
            t3 += float(np.clip(0.5 * (s[p - 1] - s[p + 1]) / den, -0.5, 0.5))
    is_min = np.zeros(m, dtype=bool)
    is_min[1:-1] = (s[1:-1] <= s[:-2]) & (s[1:-1] <= s[2:])
    low = (s < EDGE_FRACTION * s[p]) | is_min
    before = np.flatnonzero(low[:p])
    after = np.flatnonzero(low[p + 1 :]) + p + 1
    i1 = int(before.max()) if len(before) else 0
    i5 = int(after.min()) if len(after) else m - 1
    dd = np.full(m, -1.0)  # the ends are not inflections: a clipped side stays unseen
    dd[1:-1] = s[:-2] - 2 * s[1:-1] + s[2:]
    t2 = _zero_crossing(dd, i1, p - 1, backwards=True) if p > i1 else None
    t4 = _zero_crossing(dd, p + 1, i5, backwards=False) if p < i5 else None
    nan = float("nan")
    return float(i1), nan if t2 is None else t2, t3, nan if t4 is None else t4, float(i5)


def _init_component(tm: np.ndarray, s: np.ndarray, vel: np.ndarray, p: int) -> np.ndarray | None:
    """One component (6,) from speed s and velocity vel (at tm) around peak index p."""
    idx = np.array(_characteristic_points(s, p))
    times = tm[0] + (tm[1] - tm[0]) * idx  # NaN stays NaN
    speeds = np.interp(idx, np.arange(len(s)), s)
    if not speeds[2] > 0:
        return None
    cand = np.zeros((0, 4))
    if np.isfinite(times[[1, 3]]).all():
        cand = lognormal_from_points(times[1:4], speeds[1:4])
    if len(cand) == 0:
        cand = _one_sided_candidates(times, float(speeds[2]))
    lo, hi = int(idx[0]), int(idx[4]) + 1
    best = _best_candidate(cand, tm[lo:hi], s[lo:hi])
    return None if best is None else _with_angles(best, tm, vel, times[1:4])


def _one_sided_candidates(times: np.ndarray, v3: float) -> np.ndarray:
    """sigma = SIGMA_DEFAULT and one observed pair: (t2, t3), else (t3, t4), else (t1, t3)."""
    t1, t2, t3, t4, _ = times
    if np.isfinite(t2):
        return _candidates(np.array([t2, t3]), v3, [SIGMA_DEFAULT], [(0, 1)], (1, 2))
    if np.isfinite(t4):
        return _candidates(np.array([t3, t4]), v3, [SIGMA_DEFAULT], [(0, 1)], (2, 3))
    return _candidates(np.array([t1, t3]), v3, [SIGMA_DEFAULT], [(0, 1)], (0, 2))


def _best_candidate(cand: np.ndarray, t: np.ndarray, s: np.ndarray) -> np.ndarray | None:
    """The candidate (D, t0, mu, sigma), clipped into the bounds, whose speed best fits s on t."""
    cand = cand[np.isfinite(cand).all(axis=1) & (cand[:, 0] > 0)]
    if len(cand) == 0:
        return None
    full = np.zeros((len(cand), 6))
    full[:, :4] = cand
    lo, hi = _component_bounds()
    full = _from_solver(np.clip(_to_solver(full), lo, hi))
    err = ((lgn.speed(full, t) - s) ** 2).sum(axis=1)
    return full[int(np.argmin(err)), :4]


def _with_angles(dtms: np.ndarray, tm: np.ndarray, vel: np.ndarray, times) -> np.ndarray:
    """Append (theta_s, theta_e): direction at t3, turning rate per unit length from t2 to t4."""
    d, _, _, sigma = dtms
    phi = np.unwrap(np.arctan2(vel[:, 1], vel[:, 0]))
    frac = ndtr(-lgn.characteristic_offsets(sigma)[1:4] / sigma)  # share of D at t2, t3, t4
    t2, t3, t4 = times
    phi3 = float(np.interp(t3, tm, phi))
    rate = 0.0
    if np.isfinite(t2) and np.isfinite(t4):
        turn = np.angle(np.exp(1j * (np.interp(t4, tm, phi) - np.interp(t2, tm, phi))))
        rate = turn / (d * (frac[2] - frac[0]))
    return np.array([*dtms, phi3 - rate * d * frac[1], phi3 + rate * d * (1 - frac[1])])


def _initial_components(sig: _Signal, k_max: int) -> np.ndarray | str:
    """Components at the significant speed peaks (the k_max largest), or at a boundary maximum.

    XZERO-style: in time order each peak is initialized on the velocity left after removing
    the components before it, then each is re-initialized with all the others removed.
    """
    s = _smooth_speed(sig.vel)
    if np.ptp(s) < FLAT_SPEED * s.max():
        return "no_speed_peak"
    idx = _peaks(s, PEAK_FRACTION * float(s.max()))
    if len(idx) == 0:  # monotone speed: the stroke is clipped; start from its boundary max
        idx = np.array([int(np.argmax(s))])
    idx = np.sort(idx[np.argsort(s[idx])[::-1][:k_max]])
    comps: list[np.ndarray] = []
    for p in idx:
        c = _init_on_residual(sig, comps, int(p))
        if c is not None:
            comps.append(c)
    for j in range(len(comps)):
        c = _init_on_residual(sig, comps[:j] + comps[j + 1 :], _peak_index(sig, comps[j]))
        if c is not None:
            comps[j] = c
    return np.array(comps).reshape(-1, 6) if comps else "no_speed_peak"


def _peak_index(sig: _Signal, comp: np.ndarray) -> int:
    """Nearest interval index of a component's speed peak t3, clipped to the stroke."""
    t3 = lgn.characteristic_times(comp[None])[0, 2]
    return int(np.clip(round((t3 - sig.tm[0]) / sig.dtau), 0, len(sig.tm) - 1))


def _init_on_residual(sig: _Signal, others: list[np.ndarray], p: int) -> np.ndarray | None:
    """Initialize a component near index p on the velocity minus the `others`' velocity."""
    resid = sig.vel - lgn.velocity(np.array(others), sig.tm) if others else sig.vel
    s = _smooth_speed(resid)
    lo, hi = max(p - PEAK_SEARCH, 0), min(p + PEAK_SEARCH + 1, len(s))
    return _init_component(sig.tm, s, resid, lo + int(np.argmax(s[lo:hi])))


def _residual_components(sig: _Signal, state: _State, n: int) -> list[np.ndarray]:
    """Up to n new components at the largest residual speed maxima (global one first)."""
    resid = sig.vel - _model_velocity(sig, state.params, state.start)
    s = _smooth_speed(resid)
    idx = _peaks(s, 0.0)
    idx = [int(np.argmax(s))] + [int(i) for i in idx[np.argsort(s[idx])[::-1]]]
    idx = list(dict.fromkeys(idx))[:n]
    comps = [_init_component(sig.tm, s, resid, p) for p in idx]
    return [c for c in comps if c is not None]


# --- refinement ------------------------------------------------------------------------------


def _component_bounds() -> tuple[np.ndarray, np.ndarray]:
    """Bounds of one component in solver variables (D, t3, mu, sigma, theta_mid, turn)."""
    lo = np.array([1e-6, T3_RANGE[0], MU_RANGE[0], SIGMA_BOUNDS[0], -THETA_MID_MAX, -TURN_MAX])
    hi = np.array([D_MAX, T3_RANGE[1], MU_RANGE[1], SIGMA_BOUNDS[1], THETA_MID_MAX, TURN_MAX])
    return lo, hi


def _to_solver(p: np.ndarray) -> np.ndarray:
    """Params (K, 6) -> solver variables (D, t3, mu, sigma, theta_mid, turn).

    t3 = t0 + e^{mu - sigma^2} (peak time), theta_mid = (theta_s + theta_e)/2 and
    turn = theta_e - theta_s: far better conditioned than t0 and the two angles.
    """
    q = np.array(p, dtype=float)
    q[:, lgn.T0] += np.exp(q[:, lgn.MU] - q[:, lgn.SIGMA] ** 2)
    q[:, 4] = 0.5 * (p[:, lgn.THETA_S] + p[:, lgn.THETA_E])
    q[:, 5] = p[:, lgn.THETA_E] - p[:, lgn.THETA_S]
    return q


def _from_solver(q: np.ndarray) -> np.ndarray:
    """Solver variables (K, 6) -> params (inverse of `_to_solver`)."""
    p = np.array(q, dtype=float)
    p[:, lgn.T0] -= np.exp(p[:, lgn.MU] - p[:, lgn.SIGMA] ** 2)
    p[:, lgn.THETA_S] = q[:, 4] - 0.5 * q[:, 5]
    p[:, lgn.THETA_E] = q[:, 4] + 0.5 * q[:, 5]
    return p


def _model_velocity(sig: _Signal, params: np.ndarray, start: np.ndarray) -> np.ndarray:
    """Interval-average model velocity (zeta(tau_{i+1}) - zeta(tau_i)) / dtau, like the data's."""
    return np.diff(lgn.positions(params, start, sig.tau), axis=0) / sig.dtau


def _residuals(x: np.ndarray, sig: _Signal) -> np.ndarray:
    """U e (x-block, y-block) for the position error e: |U e|^2 = |dv|^2 + w^2 |e|^2.

    dv = diff(e)/dtau is the velocity residual; U (bidiagonal, `_whitener`) halves the rows.
    Then one row, `_length_excess`: components that cancel one another (sum D >> L at the same
    SNR, meaningless to deform) lose to a plain decomposition.
    """

    err = lgn.positions(_from_solver(x[2:].reshape(-1, 6)), x[:2], sig.tau) - sig.xy
    return np.concatenate([_apply_whitener(sig, err).T.ravel(), [_length_excess(x, sig)]])


def _length_excess(x: np.ndarray, sig: _Signal) -> float:
    """LENGTH_WEIGHT sqrt(E) max(sum_j D_j / L - LENGTH_SLACK, 0), E = sum |v|^2."""
    ratio = float(x[2::6].sum()) / sig.path
    return LENGTH_WEIGHT * np.sqrt(sig.energy) * max(ratio - LENGTH_SLACK, 0.0)


def _jacobian(x: np.ndarray, sig: _Signal) -> np.ndarray:
    """Analytic Jacobian of `_residuals` w.r.t. [x0, y0, q_1..q_K]: the components' complex
    partials (quill.lognormal.position_partials) taken to the solver variables (chain rule
    through t3 and the two angles) and whitened along time before they are split into the
    x- and y-blocks (both steps are real and linear, so they commute with the split)."""
    q = x[2:].reshape(-1, 6)
    n, k = len(sig.tau), len(q)
    dz = lgn.position_partials(_from_solver(q), sig.tau)  # (K, 6, n) d arc / d params
    e = np.exp(q[:, lgn.MU] - q[:, lgn.SIGMA] ** 2)[:, None]  # dt0/dmu = -e, dt0/dsigma = 2 s e
    dz[:, lgn.MU] -= e * dz[:, lgn.T0]
    dz[:, lgn.SIGMA] += (2 * q[:, lgn.SIGMA, None] * e) * dz[:, lgn.T0]
    ths, the = dz[:, lgn.THETA_S].copy(), dz[:, lgn.THETA_E]
    dz[:, 4] += the  # theta_mid
    dz[:, 5] = 0.5 * (the - ths)  # turn
    white = _apply_whitener(sig, dz.reshape(6 * k, n).T)  # (n, 6K) complex
    jac = np.zeros((2 * n + 1, len(x)))
    jac[:n, 0] = jac[n : 2 * n, 1] = sig.whiten_ones
    jac[:n, 2:] = white.real
    jac[n : 2 * n, 2:] = white.imag
    part = jac[: 2 * n, 2:]
    part[np.abs(part) < lgn.FLUSH] = 0.0  # no subnormals (see quill.lognormal._stack_xy)
    if _length_excess(x, sig) > 0:
        jac[-1, 2::6] = LENGTH_WEIGHT * np.sqrt(sig.energy) / sig.path
    return jac


@dataclass(frozen=True)
class _State:
    """A refined fit in the internal frame."""

    params: np.ndarray
    start: np.ndarray
    snr_db: float
    nfev: int


def _refine(sig: _Signal, params: np.ndarray, start: np.ndarray) -> _State:
    """Bounded TRF least squares of all components and the start point."""
    lo1, hi1 = _component_bounds()
    lo = np.concatenate([[-np.inf, -np.inf], np.tile(lo1, len(params))])
    hi = np.concatenate([[np.inf, np.inf], np.tile(hi1, len(params))])
    x0 = np.concatenate([start, _to_solver(params).ravel()])
    span = np.where(np.isfinite(hi - lo), hi - lo, 1.0)
    x0 = np.clip(x0, lo + 1e-9 * span, hi - 1e-9 * span)
    res = trf(
        lambda x: _residuals(x, sig),
        lambda x: _jacobian(x, sig),
        x0,
        lo,
        hi,
        ftol=TOL,
        xtol=TOL,
        gtol=TOL,
        max_nfev=MAX_NFEV,
    )
    p = _from_solver(res.x[2:].reshape(-1, 6))
    snr = snr_db(sig.vel, _model_velocity(sig, p, res.x[:2]))
    return _State(p, res.x[:2], snr, int(res.nfev))


def _greedy(sig: _Signal, comps: np.ndarray, target: float, k_max: int) -> _State:
    """Refine the initial components, then add one at the residual peak while it pays off."""
    state = _refine(sig, comps, np.zeros(2))
    nfev = state.nfev
    while state.snr_db < target and len(state.params) < k_max:
        best = None
        for c in _residual_components(sig, state, GREEDY_TRIES):
            cand = _refine(sig, np.vstack([state.params, c]), state.start)
            nfev += cand.nfev
            if cand.snr_db >= state.snr_db + MIN_GAIN_DB:
                best = cand
                break
        if best is None:
            break
        state = best
    return _State(state.params, state.start, state.snr_db, nfev)


# --- results ---------------------------------------------------------------------------------


def _canonical(params: np.ndarray) -> np.ndarray:
    """Sort by peak time; shift each component's angles by 2 pi n (same arc) so the first
    theta_s is in [-pi, pi] and every theta_s is nearest the previous theta_e."""
    p = params[np.argsort(lgn.characteristic_times(params)[:, 2], kind="stable")].copy()
    ref = 0.0
    for row in p:
        row[4:] -= 2 * np.pi * np.round((row[4] - ref) / (2 * np.pi))
        ref = row[5]
    return p


def _to_caller(sig: _Signal, state: _State) -> tuple[np.ndarray, np.ndarray]:
    """Internal (tau, unit box) parameters -> the caller's time base and length unit."""
    p = lgn.to_real_time(_canonical(state.params), sig.t_scale)
    p[:, lgn.T0] += sig.t_offset
    p[:, lgn.D] *= sig.length
    return p, sig.origin + sig.length * state.start


def _failed(xy: np.ndarray, reason: str, n_iter: int = 0) -> Fit:
    """A Fit with no components (zero model, 0 dB) and a finite start point."""
    xy = np.asarray(xy, dtype=float)
    ok_start = xy.ndim == 2 and len(xy) > 0 and np.isfinite(xy[0]).all()
    start = np.array(xy[0], dtype=float) if ok_start else np.zeros(2)
    return Fit(np.zeros((0, 6)), start, 0.0, False, reason, n_iter)


def refit(
    xy: np.ndarray, init: Fit, t: np.ndarray | None = None, *, min_snr_db: float = MIN_SNR_DB
) -> Fit:
    """Refine an earlier fit (e.g. of a similar stroke) on this stroke: one bounded solve, same K.

    A warm start for strokes that differ little (leaf means sharing members): no peak search,
    no greedy additions. The caller falls back to `extract` when the SNR is not good enough.
    """
    sig = _signal(xy, t)
    if isinstance(sig, str):
        return _failed(xy, sig)
    if init.n_components == 0:
        return _failed(xy, "no_initial_fit")
    p = init.params.copy()
    p[:, lgn.T0] -= sig.t_offset
    p[:, lgn.D] /= sig.length
    p = lgn.to_phase(p, sig.t_scale)
    start = (np.asarray(init.start, dtype=float) - sig.origin) / sig.length
    try:
        with one_blas_thread():
            state = _refine(sig, p, start)
    except (ValueError, np.linalg.LinAlgError) as exc:
        return _failed(xy, f"solver_error: {exc}")
    params, start = _to_caller(sig, state)
    if not (np.isfinite(params).all() and np.isfinite(start).all() and np.isfinite(state.snr_db)):
        return _failed(xy, "non_finite_fit", state.nfev)
    ok = state.snr_db >= min_snr_db
    return Fit(params, start, float(state.snr_db), ok, "" if ok else "low_snr", state.nfev)

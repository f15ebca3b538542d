"""Sigma-lognormal extraction: characteristic-point initialization, bounded least squares, greedy K.

`extract(xy, t)` fits K lognormal components (see `shared.lognormal`) to one stroke:

1. time base: t=None means the phase grid z_i = 0.01 i (a 100-point stroke spans [0, 0.99]);
   real time stamps (seconds) are used as given, after dropping repeated stamps and, if the
   spacing is not uniform, cubic-spline resampling to a uniform grid of the median step;
2. internally time is mapped to [0, 1] and lengths to unit size (exact, via the time-rescaling
   identity), the observed velocity is the finite difference dxy/dt at interval midpoints;
3. initialization (RXZERO, O'Reilly & Plamondon 2009, with the reference's bugs fixed): speed
   peaks of the lightly smoothed speed, characteristic points t1..t5 with sub-sample precision,
   the nine (sigma, pair) candidates for (D, t0, mu, sigma), angles from unwrapped directions;
4. `scipy.optimize.least_squares(method="trf")` on stacked velocity residuals plus a weighted
   position residual, with analytic Jacobians and bounds; then greedy addition of a component
   at the largest residual speed peak while SNR < target and K < k_max.

SNR is on velocity: 10 log10(sum |v|^2 / sum |v - v_hat|^2) in dB over the interval midpoints.
"""

from __future__ import annotations

import contextlib
import functools
from dataclasses import dataclass

import numpy as np
from scipy.interpolate import make_interp_spline
from scipy.ndimage import gaussian_filter1d
from scipy.optimize import least_squares
from scipy.signal import find_peaks
from scipy.special import ndtr

from shared import lognormal as lgn

SNR_TARGET_DB = 25.0
K_MAX = 10
MIN_POINTS = 8
MIN_SNR_DB = 10.0  # below this a finished fit is returned with ok=False, reason "low_snr"
SIGMA_BOUNDS = (0.02, 1.5)
SIGMA_DEFAULT = 0.3  # used when only one side of a peak is observed
PEAK_FRACTION = 1.0 / 12.0  # keep initial peaks >= v_max / 12
PEAK_PROMINENCE = 0.03  # of v_max, for initial and residual peaks
EDGE_FRACTION = 0.01  # t1 / t5: speed below 1% of the peak
SPEED_SMOOTH = 1.0  # Gaussian sigma (samples) of the speed used for peak detection
POSITION_WEIGHT = 1.0  # position residual weight in the internal unit frame
MIN_GAIN_DB = 0.1  # a greedy addition must improve the SNR by at least this much
MAX_NFEV = 200  # per least-squares call
T0_MIN = -1.0  # earliest t0, in stroke durations before the first sample
MU_MAX = np.log(3.0)  # longest e^mu, in stroke durations
D_MAX = 5.0  # longest component, in stroke sizes (bounding-box side)
REINIT = True  # second XZERO pass: re-initialize each component with the others removed
PEAK_SEARCH = 3  # samples: a peak may move this far once earlier components are removed
PEAK_PARAM = True  # solve for the peak time t3 instead of t0 (better conditioned)
T3_RANGE = (-0.25, 1.25)  # peak times, in stroke durations from the first sample
TOL = 1e-6  # ftol = xtol = gtol of the least-squares calls


@dataclass(frozen=True)
class Fit:
    """Extraction result: params (K, 6) in the caller's time base and length unit, start (2,).

    `ok` is False with a short `reason` when no usable fit exists; params and start are then
    finite (params possibly empty). `n_iter` counts residual evaluations over all solver calls.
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


@dataclass(frozen=True)
class _Signal:
    """A stroke in the internal frame: uniform tau in [0, 1], unit-size positions, velocities."""

    tau: np.ndarray  # (n,)
    xy: np.ndarray  # (n, 2)
    tm: np.ndarray  # (n-1,) interval midpoints
    vel: np.ndarray  # (n-1, 2) observed velocity at tm
    t_offset: float  # caller time = t_offset + t_scale tau
    t_scale: float
    origin: np.ndarray  # caller position = origin + length * internal position
    length: float

    @property
    def dtau(self) -> float:
        return float(self.tau[1] - self.tau[0])


@functools.cache
def _blas_controller():
    """threadpoolctl's controller (a scikit-learn dependency), or None when unavailable."""
    try:
        from threadpoolctl import ThreadpoolController
    except ImportError:
        return None
    return ThreadpoolController()


def _one_blas_thread() -> contextlib.AbstractContextManager:
    """Limit BLAS to one thread: the solver's tiny SVDs run 10-50x slower when threaded."""
    ctl = _blas_controller()
    return contextlib.nullcontext() if ctl is None else ctl.limit(limits=1, user_api="blas")


def snr_db(v: np.ndarray, v_hat: np.ndarray) -> float:
    """10 log10(sum |v|^2 / sum |v - v_hat|^2) in dB (inf for a perfect fit)."""
    err = float(np.sum((np.asarray(v) - v_hat) ** 2))
    sig = float(np.sum(np.asarray(v) ** 2))
    if err <= 0.0:
        return float("inf")
    return 10.0 * np.log10(sig / err) if sig > 0 else float("-inf")


def lognormal_from_points(times: np.ndarray, speeds: np.ndarray) -> np.ndarray:
    """Candidates (D, t0, mu, sigma) from speeds (v2, v3, v4) at t2 < t3 < t4; shape (m, 4).

    sigma^2 = -2 - 2 ln b - 1/(2 ln b) for b = v2/v3 or v4/v3 (needs 0 < b < 1), and
    sigma^2 = 2 sqrt(1 + ln^2 b42) - 2; then for each pair (i, j) of points,
    mu = ln((t_i - t_j)/(e^{-a_i} - e^{-a_j})), t0 = t_i - e^{mu - a_i},
    D = sqrt(2 pi) sigma v3 e^{mu - sigma^2/2}. Invalid branches are dropped.
    """
    t2, t3, t4 = (float(x) for x in times)
    v2, v3, v4 = (float(x) for x in speeds)
    sig2 = []
    for b in (v2 / v3 if v3 > 0 else np.nan, v4 / v3 if v3 > 0 else np.nan):
        if 0.0 < b < 1.0:
            lb = np.log(b)
            sig2.append(-2.0 - 2.0 * lb - 1.0 / (2.0 * lb))
    if v2 > 0 and v4 > 0 and v2 != v4:
        sig2.append(2.0 * np.sqrt(1.0 + np.log(v4 / v2) ** 2) - 2.0)
    sigmas = [np.sqrt(s) for s in sig2 if np.isfinite(s) and s > 0]
    pairs = ((0, 1), (1, 2), (0, 2)) if t2 < t3 < t4 else ()
    return _candidates(np.array([t2, t3, t4]), v3, sigmas, pairs, (1, 2, 3))


def _candidates(t: np.ndarray, v3: float, sigmas, pairs, which: tuple[int, ...]) -> np.ndarray:
    """(D, t0, mu, sigma) for every sigma and pair of points; `which` maps t to a_2..a_4 slots."""
    out = []
    for s in sigmas:
        a = lgn.characteristic_offsets(s)[list(which)]
        for i, j in pairs:
            ratio = (t[i] - t[j]) / (np.exp(-a[i]) - np.exp(-a[j]))
            if not ratio > 0:
                continue
            mu = np.log(ratio)
            t0 = t[i] - np.exp(mu - a[i])
            d = np.sqrt(2 * np.pi) * s * v3 * np.exp(mu - 0.5 * s * s)
            out.append((d, t0, mu, s))
    return np.array(out, dtype=float).reshape(-1, 4)


def _signal(xy: np.ndarray, t: np.ndarray | None) -> _Signal | str:
    """Validate and move a stroke into the internal frame; a reason string on failure."""
    xy = np.asarray(xy, dtype=float)
    if xy.ndim != 2 or xy.shape[1] != 2:
        raise ValueError(f"xy must be (N, 2), got {xy.shape}")
    if len(xy) < MIN_POINTS:
        return "too_short"
    if t is None:
        t = np.arange(len(xy)) * 0.01
    t = np.asarray(t, dtype=float)
    if t.shape != (len(xy),):
        raise ValueError(f"t must be (N,) = ({len(xy)},), got {t.shape}")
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
    tau = (t - t[0]) / span
    pos = (xy - xy[0]) / length
    vel = np.diff(pos, axis=0) / np.diff(tau)[:, None]
    tm = 0.5 * (tau[1:] + tau[:-1])
    return _Signal(tau, pos, tm, vel, float(t[0]), span, xy[0].copy(), length)


def _smooth_speed(vel: np.ndarray) -> np.ndarray:
    """Speed |v| lightly Gaussian-smoothed for peak and characteristic-point detection."""
    return gaussian_filter1d(np.hypot(vel[:, 0], vel[:, 1]), SPEED_SMOOTH, mode="nearest")


def _peaks(s: np.ndarray, floor: float) -> np.ndarray:
    """Interior local maxima of s above `floor` with prominence >= PEAK_PROMINENCE max(s)."""
    idx, _ = find_peaks(s, height=floor, prominence=PEAK_PROMINENCE * float(s.max()))
    return idx


def _zero_crossing(dd: np.ndarray, lo: int, hi: int, backwards: bool) -> float | None:
    """Sub-sample index where dd (the second difference, < 0 at the peak) turns >= 0."""
    idx = np.arange(lo, hi + 1)
    if len(idx) == 0:
        return None
    pos = idx[dd[idx] >= 0]
    if len(pos) == 0:
        return None
    i = int(pos.max()) if backwards else int(pos.min())
    j = i + 1 if backwards else i - 1  # neighbour toward the peak, where dd < 0
    return i + (j - i) * dd[i] / (dd[i] - dd[j])


def _characteristic_points(s: np.ndarray, p: int) -> tuple[float, ...] | None:
    """Float sample positions (t1, t2, t3, t4, t5) around the peak index p; t2/t4 may be NaN."""
    m = len(s)
    v3 = s[p]
    if not v3 > 0:
        return None
    t3 = float(p)
    if 0 < p < m - 1:
        den = s[p - 1] - 2 * s[p] + s[p + 1]
        if den < 0:
            t3 += float(np.clip(0.5 * (s[p - 1] - s[p + 1]) / den, -0.5, 0.5))
    is_min = np.zeros(m, dtype=bool)
    is_min[1:-1] = (s[1:-1] <= s[:-2]) & (s[1:-1] <= s[2:])
    low = (s < EDGE_FRACTION * v3) | is_min
    before = np.flatnonzero(low[:p])
    after = np.flatnonzero(low[p + 1 :]) + p + 1
    i1 = int(before.max()) if len(before) else 0
    i5 = int(after.min()) if len(after) else m - 1
    dd = np.full(m, np.nan)
    dd[1:-1] = s[:-2] - 2 * s[1:-1] + s[2:]
    dd = np.nan_to_num(dd, nan=1.0)  # ends count as "past the inflection"
    t2 = _zero_crossing(dd, i1, p - 1, backwards=True) if p > 0 else None
    t4 = _zero_crossing(dd, p + 1, i5, backwards=False) if p < m - 1 else None
    nan = float("nan")
    return (
        float(i1),
        nan if t2 is None else t2,
        t3,
        nan if t4 is None else t4,
        float(i5),
    )


def _init_component(tm: np.ndarray, s: np.ndarray, vel: np.ndarray, p: int) -> np.ndarray | None:
    """One component (6,) from speed s and velocity vel (at tm) around peak index p."""
    pts = _characteristic_points(s, p)
    if pts is None:
        return None
    i1, i2, i3, i4, i5 = pts
    grid = np.arange(len(s), dtype=float)
    h = tm[1] - tm[0]
    t_at = lambda i: tm[0] + h * i  # noqa: E731
    v_at = lambda i: float(np.interp(i, grid, s))  # noqa: E731
    v3 = v_at(i3)
    if np.isfinite(i2) and np.isfinite(i4):
        cand = lognormal_from_points(
            np.array([t_at(i2), t_at(i3), t_at(i4)]), np.array([v_at(i2), v3, v_at(i4)])
        )
    else:
        known = [(i, slot) for i, slot in ((i2, 1), (i4, 3)) if np.isfinite(i)]
        if known:
            i, slot = known[0]
            pts2 = np.array([t_at(i), t_at(i3)]) if slot == 1 else np.array([t_at(i3), t_at(i)])
            which = (1, 2) if slot == 1 else (2, 3)
        else:  # no inflection seen: a width guess from t1/t5
            pts2 = np.array([t_at(i1), t_at(i3)])
            which = (0, 2)
        cand = _candidates(pts2, v3, [SIGMA_DEFAULT], [(0, 1)], which)
    lo, hi = int(np.floor(i1)), int(np.ceil(i5)) + 1
    best = _best_candidate(cand, tm[lo:hi], s[lo:hi])
    if not np.isfinite(best).all() and np.isfinite(i2) and np.isfinite(i4):
        pts3 = np.array([t_at(i2), t_at(i3), t_at(i4)])
        cand = _candidates(pts3, v3, [SIGMA_DEFAULT], [(0, 1), (1, 2), (0, 2)], (1, 2, 3))
        best = _best_candidate(cand, tm[lo:hi], s[lo:hi])
    return _with_angles(best, tm, vel, (t_at(i2), t_at(i3), t_at(i4)))


def _best_candidate(cand: np.ndarray, t: np.ndarray, s: np.ndarray) -> np.ndarray:
    """The in-bounds candidate (D, t0, mu, sigma) whose speed best matches s on t; NaN if none."""
    lo, hi = _component_bounds(False)
    ok = np.isfinite(cand).all(axis=1) & (cand[:, 0] > 0)
    ok &= np.all((cand[:, 1:4] >= lo[1:4]) & (cand[:, 1:4] <= hi[1:4]), axis=1)
    cand = cand[ok]
    if len(cand) == 0:
        return np.full(4, np.nan)
    full = np.zeros((len(cand), 6))
    full[:, :4] = cand
    err = ((lgn.speed(full, t) - s) ** 2).sum(axis=1)
    return full[int(np.argmin(err)), :4]


def _with_angles(dtms: np.ndarray, tm: np.ndarray, vel: np.ndarray, times) -> np.ndarray | None:
    """Add (theta_s, theta_e) from directions at t2, t3, t4: turning rate per unit length."""
    if not np.isfinite(dtms).all():
        return None
    d, _, _, sigma = dtms
    phi = np.unwrap(np.arctan2(vel[:, 1], vel[:, 0]))
    a = lgn.characteristic_offsets(sigma)[1:4]
    frac = ndtr(-a / sigma)  # share of D travelled at t2, t3, t4
    t2, t3, t4 = times
    phi3 = float(np.interp(t3, tm, phi))
    if np.isfinite(t2) and np.isfinite(t4):
        dphi = np.angle(np.exp(1j * (np.interp(t4, tm, phi) - np.interp(t2, tm, phi))))
        rate = dphi / (d * (frac[2] - frac[0]))
    else:
        rate = 0.0
    return np.array([*dtms, phi3 - rate * d * frac[1], phi3 + rate * d * (1 - frac[1])])


def _component_bounds(t0_before_start: bool) -> tuple[np.ndarray, np.ndarray]:
    """Bounds of one component (D, t0, mu, sigma, ths, the) in the internal frame.

    D in (0, 5] (the stroke's bounding box is 1), t0 in [-1, 0.98] (or <= 0: before the first
    sample), e^mu in [0.005, 3] stroke durations, sigma in SIGMA_BOUNDS, angles free.
    """
    t0_hi = 0.0 if t0_before_start else 0.98
    lo = np.array([1e-6, T0_MIN, np.log(5e-3), SIGMA_BOUNDS[0], -np.inf, -np.inf])
    hi = np.array([D_MAX, t0_hi, MU_MAX, SIGMA_BOUNDS[1], np.inf, np.inf])
    if PEAK_PARAM:
        lo[lgn.T0], hi[lgn.T0] = T3_RANGE
    return lo, hi


def _bounds(k: int, t0_before_start: bool) -> tuple[np.ndarray, np.ndarray]:
    """Bounds for [x0, y0, p_1..p_K] in the internal frame; the start point is free."""
    lo, hi = _component_bounds(t0_before_start)
    return (
        np.concatenate([[-np.inf, -np.inf], np.tile(lo, k)]),
        np.concatenate([[np.inf, np.inf], np.tile(hi, k)]),
    )


def _model_velocity(sig: _Signal, pos: np.ndarray) -> np.ndarray:
    """Interval-average model velocity (zeta(tau_{i+1}) - zeta(tau_i)) / dtau, like the data's."""
    return np.diff(pos, axis=-2) / sig.dtau


def _peak_to_onset(q: np.ndarray) -> np.ndarray:
    """Solver variables -> params: column 1 holds the peak time t3 = t0 + e^{mu - sigma^2}."""
    if not PEAK_PARAM:
        return q
    p = q.copy()
    p[:, lgn.T0] = q[:, lgn.T0] - np.exp(q[:, lgn.MU] - q[:, lgn.SIGMA] ** 2)
    return p


def _onset_to_peak(p: np.ndarray) -> np.ndarray:
    """Params -> solver variables (inverse of `_peak_to_onset`)."""
    if not PEAK_PARAM:
        return p
    q = p.copy()
    q[:, lgn.T0] = p[:, lgn.T0] + np.exp(p[:, lgn.MU] - p[:, lgn.SIGMA] ** 2)
    return q


def _chain_peak(jac: np.ndarray, q: np.ndarray) -> np.ndarray:
    """d r/d q from d r/d p for the columns [x0, y0, p_1..p_K]: t0 = t3 - e^{mu - sigma^2}."""
    if not PEAK_PARAM:
        return jac
    e = np.exp(q[:, lgn.MU] - q[:, lgn.SIGMA] ** 2)
    c = 2 + 6 * np.arange(len(q))
    jt0 = jac[:, c + lgn.T0]
    jac[:, c + lgn.MU] -= jt0 * e
    jac[:, c + lgn.SIGMA] += jt0 * (2 * q[:, lgn.SIGMA] * e)
    return jac


def _residuals(x: np.ndarray, sig: _Signal) -> np.ndarray:
    """[v_hat - v (x-block, y-block), w (zeta_hat - zeta) (x-block, y-block)]."""
    p = _peak_to_onset(x[2:].reshape(-1, 6))
    err = lgn.positions(p, x[:2], sig.tau) - sig.xy
    rv = _model_velocity(sig, err)
    return np.concatenate([rv.T.ravel(), POSITION_WEIGHT * err.T.ravel()])


def _jacobian(x: np.ndarray, sig: _Signal) -> np.ndarray:
    """Analytic Jacobian of `_residuals` w.r.t. the solver variables, from the position one."""
    q = x[2:].reshape(-1, 6)
    jp = lgn.position_jacobian(_peak_to_onset(q), sig.tau)
    n = len(sig.tau)
    jv = np.diff(jp.reshape(2, n, -1), axis=1) / sig.dtau
    return _chain_peak(np.vstack([jv.reshape(2 * (n - 1), -1), POSITION_WEIGHT * jp]), q)


@dataclass(frozen=True)
class _State:
    """A refined fit in the internal frame."""

    params: np.ndarray
    start: np.ndarray
    snr_db: float
    nfev: int


def _refine(sig: _Signal, params: np.ndarray, start: np.ndarray, t0_before: bool) -> _State:
    """Bounded TRF least squares of all components and the start point."""
    lo, hi = _bounds(len(params), t0_before)
    x0 = np.concatenate([start, _onset_to_peak(params).ravel()])
    span = np.where(np.isfinite(hi - lo), hi - lo, 1.0)
    x0 = np.clip(x0, lo + 1e-9 * span, hi - 1e-9 * span)
    res = least_squares(
        _residuals,
        x0,
        jac=_jacobian,
        bounds=(lo, hi),
        method="trf",
        x_scale="jac",
        max_nfev=MAX_NFEV,
        ftol=TOL,
        xtol=TOL,
        gtol=TOL,
        args=(sig,),
    )
    p = _peak_to_onset(res.x[2:].reshape(-1, 6))
    snr = snr_db(sig.vel, _model_velocity(sig, lgn.positions(p, res.x[:2], sig.tau)))
    return _State(p, res.x[:2], snr, int(res.nfev))


def _residual_component(sig: _Signal, state: _State) -> np.ndarray | None:
    """A new component initialized at the largest peak of the residual speed."""
    resid = sig.vel - _model_velocity(sig, lgn.positions(state.params, state.start, sig.tau))
    s = _smooth_speed(resid)
    idx = _peaks(s, 0.0)
    if len(idx) == 0:
        p = int(np.argmax(s))
        if 0 < p < len(s) - 1:
            return None
    else:
        p = int(idx[np.argmax(s[idx])])
    return _init_component(sig.tm, s, resid, p)


def _initial_components(sig: _Signal, k_max: int) -> np.ndarray:
    """Components at the significant speed peaks (largest k_max), or at a boundary maximum.

    XZERO-style: in time order, each peak is initialized on the velocity left after removing
    the components found before it; then each is re-initialized with all others removed.
    """
    s = _smooth_speed(sig.vel)
    idx = _peaks(s, PEAK_FRACTION * float(s.max()))
    if len(idx) == 0:
        p = int(np.argmax(s))
        idx = np.array([p]) if p in (0, len(s) - 1) else idx
    idx = np.sort(idx[np.argsort(s[idx])[::-1][:k_max]])
    comps: list[np.ndarray] = []
    for p in idx:
        c = _init_on_residual(sig, comps, int(p))
        if c is not None:
            comps.append(c)
    for j in range(len(comps) if REINIT else 0):
        p = int(round(_peak_index(sig, comps[j])))
        c = _init_on_residual(sig, comps[:j] + comps[j + 1 :], p)
        if c is not None:
            comps[j] = c
    return np.array(comps).reshape(-1, 6)


def _peak_index(sig: _Signal, comp: np.ndarray) -> float:
    """Float index (on tm) of a component's speed peak t3, clipped to the samples."""
    t3 = lgn.characteristic_times(comp[None])[0, 2]
    return float(np.clip((t3 - sig.tm[0]) / sig.dtau, 0, len(sig.tm) - 1))


def _init_on_residual(sig: _Signal, others: list[np.ndarray], p: int) -> np.ndarray | None:
    """Initialize a component near index p on vel minus the `others` components' velocity."""
    resid = sig.vel
    if others:
        resid = resid - lgn.velocity(np.array(others), sig.tm)
    s = _smooth_speed(resid)
    lo, hi = max(p - PEAK_SEARCH, 0), min(p + PEAK_SEARCH + 1, len(s))
    p = lo + int(np.argmax(s[lo:hi]))
    return _init_component(sig.tm, s, resid, p)


def _to_caller(sig: _Signal, state: _State) -> tuple[np.ndarray, np.ndarray]:
    """Internal (tau, unit size) parameters -> caller time base and length unit."""
    p = lgn.to_real_time(state.params, sig.t_scale)
    p[:, lgn.T0] += sig.t_offset
    p[:, lgn.D] *= sig.length
    return p, sig.origin + sig.length * state.start


def _failed(xy: np.ndarray, reason: str, n_iter: int = 0) -> Fit:
    """A Fit with no components: zero model, 0 dB, finite start."""
    xy = np.asarray(xy, dtype=float)
    start = xy[0] if len(xy) and np.isfinite(xy[0]).all() else np.zeros(2)
    return Fit(np.zeros((0, 6)), np.array(start, dtype=float), 0.0, False, reason, n_iter)


def extract(
    xy: np.ndarray,
    t: np.ndarray | None = None,
    *,
    snr_target_db: float = SNR_TARGET_DB,
    k_max: int = K_MAX,
    min_snr_db: float = MIN_SNR_DB,
    t0_before_start: bool = False,
) -> Fit:
    """Fit a sigma-lognormal model to one stroke xy (N, 2) sampled at t (N,) or the phase grid.

    Returns params (K, 6) in the units of xy and t (t0 absolute in that base; mu the log of
    its unit), the fitted start point, and the velocity SNR in dB. Never raises on bad data
    and never returns non-finite numbers: failures give ok=False and a `reason`.
    `t0_before_start` bounds every t0 below the first sample (otherwise t0 < the last one).
    """
    sig = _signal(xy, t)
    if isinstance(sig, str):
        return _failed(xy, sig)
    comps = _initial_components(sig, k_max)
    if len(comps) == 0:
        return _failed(xy, "no_speed_peak")
    try:
        with _one_blas_thread():
            state = _greedy(sig, comps, snr_target_db, k_max, t0_before_start)
    except (ValueError, np.linalg.LinAlgError) as exc:  # solver breakdown on degenerate data
        return _failed(xy, f"solver_error: {exc}")
    params, start = _to_caller(sig, state)
    if not (np.isfinite(params).all() and np.isfinite(start).all() and np.isfinite(state.snr_db)):
        return _failed(xy, "non_finite_fit", state.nfev)
    ok = state.snr_db >= min_snr_db
    return Fit(params, start, float(state.snr_db), ok, "" if ok else "low_snr", state.nfev)


def _greedy(sig: _Signal, comps: np.ndarray, target: float, k_max: int, t0_before: bool) -> _State:
    """Refine the initial components, then add one at the residual peak while it pays off."""
    state = _refine(sig, comps, np.zeros(2), t0_before)
    nfev = state.nfev
    while state.snr_db < target and len(state.params) < k_max:
        new = _residual_component(sig, state)
        if new is None:
            break
        cand = _refine(sig, np.vstack([state.params, new]), state.start, t0_before)
        nfev += cand.nfev
        if not cand.snr_db >= state.snr_db + MIN_GAIN_DB:
            break
        state = cand
    return _State(state.params, state.start, state.snr_db, nfev)

"""Sigma-lognormal kinematics (Plamondon form): speed, direction, velocity, position, Jacobians.

A component is one row p = (D, t0, mu, sigma, theta_s, theta_e) of a (K, 6) float array; a batch
of strokes is a (B, K, 6) array padded with D = 0 rows. With u = t - t0 > 0 and
w = (ln u - mu) / sigma:

    Lambda(t) = Phi(w) = (1 + erf(w / sqrt 2)) / 2          progress in [0, 1]
    |v|(t)    = D exp(-ln u - w^2 / 2) / (sigma sqrt(2 pi))  speed = D Lambda'(t)
    phi(t)    = theta_s + (theta_e - theta_s) Lambda(t)      direction
    v(t)      = sum_j |v_j| [cos phi_j, sin phi_j]            velocity
    zeta(t)   = zeta_0 + sum_j D_j / dtheta_j [sin phi_j - sin theta_sj, cos theta_sj - cos phi_j]

and everything is 0 (phi = theta_s) where u <= 0. Each component is a circular arc of length D
and curvature (theta_e - theta_s) / D. Units: t, t0 in the caller's time base (phase units on the
grid PHASE_GRID, or seconds); mu is the log of that unit; D in length units; angles in radians,
unwrapped. Stacked vectors are x-block then y-block: [x(t_1..t_N), y(t_1..t_N)].
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from scipy.special import ndtr

try:  # what np.einsum(..., optimize=False) calls, without its Python wrapper (~1 us a call)
    from numpy._core.multiarray import c_einsum as _einsum
except ImportError:  # pragma: no cover - another numpy layout
    _einsum = np.einsum

__all__ = [
    "N_PARAMS",
    "PHASE_GRID",
    "STRAIGHT_EPS",
    "SIGMA_MIN",
    "FLUSH",
    "progress",
    "speed",
    "direction",
    "velocity",
    "positions",
    "pad",
    "characteristic_times",
    "characteristic_offsets",
    "to_real_time",
    "to_phase",
    "curvature",
    "position_partials",
    "position_jacobian",
    "velocity_jacobian",
]

D, T0, MU, SIGMA, THETA_S, THETA_E = range(6)
N_PARAMS = 6
PHASE_GRID = np.arange(0.0, 1.0, 0.01)  # z_i = 0, 0.01, ..., 0.99 (N = 100)
STRAIGHT_EPS = 1e-4  # |theta_e - theta_s| below this: series around the straight-line limit
SIGMA_MIN = 1e-6
_U_MIN = 1e-300  # u <= _U_MIN counts as "not started" (keeps 1/u finite)
_SQRT_2PI = np.sqrt(2.0 * np.pi)
FLUSH = 1e-200  # Jacobian entries below this are set to 0 (no subnormals)
_CHUNK = 64  # strokes per block in batched `positions`


def _columns(params: np.ndarray) -> tuple[np.ndarray, ...]:
    """Split (..., K, 6) into six (..., K, 1) columns, sigma clipped to >= SIGMA_MIN."""
    p = np.asarray(params, dtype=float)
    if p.shape[-1] != N_PARAMS:
        raise ValueError(f"params must have 6 columns, got shape {p.shape}")
    cols = [p[..., i, None] for i in range(N_PARAMS)]
    cols[SIGMA] = np.maximum(cols[SIGMA], SIGMA_MIN)
    return tuple(cols)


def _log_time(t0: np.ndarray, mu: np.ndarray, sigma: np.ndarray, t: np.ndarray):
    """Mask u > 0, ln u (0 where masked) and w = (ln u - mu)/sigma, broadcast to (..., K, N)."""
    u = np.asarray(t, dtype=float) - t0
    mask = u > _U_MIN
    lu = np.log(np.where(mask, u, 1.0))
    return mask, lu, (lu - mu) / sigma


def progress(params: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Lambda_j(t) = Phi((ln(t - t0) - mu)/sigma), 0 for t <= t0; shape (..., K, N)."""
    _, t0, mu, sigma, _, _ = _columns(params)
    mask, _, w = _log_time(t0, mu, sigma, t)
    return np.where(mask, ndtr(w), 0.0)


def speed(params: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Component speeds |v_j|(t) = D exp(-ln u - w^2/2) / (sigma sqrt(2 pi)); shape (..., K, N)."""
    d, t0, mu, sigma, _, _ = _columns(params)
    mask, lu, w = _log_time(t0, mu, sigma, t)
    return np.where(mask, d / (sigma * _SQRT_2PI) * np.exp(-lu - 0.5 * w * w), 0.0)


def direction(params: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Component directions phi_j(t) = theta_s + (theta_e - theta_s) Lambda_j(t); (..., K, N)."""
    p = np.asarray(params, dtype=float)
    ths, the = p[..., THETA_S, None], p[..., THETA_E, None]
    return ths + (the - ths) * progress(p, t)


def velocity(params: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Velocity sum_j |v_j| [cos phi_j, sin phi_j]; shape (..., N, 2)."""
    d, t0, mu, sigma, ths, the = _columns(params)
    mask, lu, w = _log_time(t0, mu, sigma, t)
    sp = np.where(mask, d / (sigma * _SQRT_2PI) * np.exp(-lu - 0.5 * w * w), 0.0)
    phi = ths + (the - ths) * np.where(mask, ndtr(w), 0.0)
    return np.stack([(sp * np.cos(phi)).sum(-2), (sp * np.sin(phi)).sum(-2)], axis=-1)


def positions(
    params: np.ndarray,
    start: np.ndarray,
    t: np.ndarray = PHASE_GRID,
    trig_dtype: type = np.float64,
) -> np.ndarray:
    """zeta(t) = start + sum_j arc_j(t) in closed form; (..., K, 6), (..., 2) -> (..., N, 2).

    Batched: params (B, K, 6) padded with D = 0 rows (see `pad`), start (B, 2), t (N,) shared
    (or broadcastable to (B, K, N), e.g. (B, 1, N)). zeta(t) equals `start` exactly wherever
    no component has begun. The arc is evaluated without cancellation as
        arc_j = D Lambda sinc(y) e^{i (ths + y)},  y = dtheta Lambda / 2,  sinc(y) = sin(y) / y,
    and for |dtheta| < STRAIGHT_EPS by the series sinc(y) = 1 - y^2/6 (error < 1e-13 D), which
    at dtheta = 0 is the straight line D Lambda [cos theta_s, sin theta_s]. trig_dtype=float32
    evaluates the three sines/cosines in single precision (SIMD, ~10x faster; error < 1e-6 D).
    """
    p = np.asarray(params, dtype=float)
    start = np.asarray(start, dtype=float)
    if p.ndim != 3 or len(p) <= _CHUNK or np.ndim(t) != 1:
        return _positions(p, start, t, trig_dtype)
    start = np.broadcast_to(start, (len(p), 2))
    out = np.empty((len(p), np.shape(t)[-1], 2))
    for i in range(0, len(p), _CHUNK):  # cache-sized blocks of strokes: ~20% faster
        out[i : i + _CHUNK] = _positions(p[i : i + _CHUNK], start[i : i + _CHUNK], t, trig_dtype)
    return out


def _positions(params: np.ndarray, start: np.ndarray, t: np.ndarray, trig_dtype) -> np.ndarray:
    """`positions` for one block of strokes."""
    d, t0, mu, sigma, ths, the = _columns(params)
    lam = np.subtract(t, t0)  # u = t - t0, then Lambda in place
    started = lam > _U_MIN
    np.log(np.maximum(lam, _U_MIN, out=lam), out=lam)
    lam -= mu
    lam /= sigma
    ndtr(lam, out=lam)
    lam *= started
    half = 0.5 * (the - ths)
    y = np.multiply(half.astype(trig_dtype), lam, dtype=trig_dtype)
    phase = np.add(ths.astype(trig_dtype), y)
    amp = np.sin(y)
    if np.minimum.reduce(np.abs(half), None, initial=np.inf) >= 0.5 * STRAIGHT_EPS:  # sin(y) D/half
        amp *= (d / half).astype(trig_dtype)
    else:
        curved = np.abs(half) >= 0.5 * STRAIGHT_EPS
        amp *= np.where(curved, d / np.where(curved, half, 1.0), 0.0).astype(trig_dtype)
        line = np.where(curved, 0.0, d) * lam
        line *= 1.0 - y * y / 6.0
        amp += line.astype(trig_dtype)
    out = np.empty(lam.shape[:-2] + lam.shape[-1:] + (2,))
    out[..., 0] = _einsum("...kn,...kn->...n", amp, np.cos(phase))
    out[..., 1] = _einsum("...kn,...kn->...n", amp, np.sin(phase, out=phase))
    out += start[..., None, :]
    return out


def pad(params: Sequence[np.ndarray], k: int | None = None) -> np.ndarray:
    """Stack (K_i, 6) arrays into (B, K, 6) for batched `positions`: extra rows have D = 0."""
    k = max([len(p) for p in params] + [0]) if k is None else k
    out = np.zeros((len(params), k, N_PARAMS))
    out[..., SIGMA] = 1.0
    for i, p in enumerate(params):
        out[i, : len(p)] = p
    return out


def characteristic_times(params: np.ndarray) -> np.ndarray:
    """t_i = t0 + exp(mu - a_i), a = (3s, 1.5s^2 + s sqrt(s^2/4+1), s^2, 1.5s^2 - s sqrt(.), -3s).

    t1, t5: +-3 sigma in log-time; t2, t4: speed inflections; t3: speed peak. Shape (..., K, 5).
    """
    p = np.asarray(params, dtype=float)
    return p[..., T0, None] + np.exp(p[..., MU, None] - characteristic_offsets(p[..., SIGMA]))


def characteristic_offsets(sigma: np.ndarray | float) -> np.ndarray:
    """Log-time offsets a_1..a_5 of the characteristic points for spread sigma; shape (..., 5)."""
    s = np.asarray(sigma, dtype=float)[..., None]
    root = s * np.sqrt(s * s / 4.0 + 1.0)
    return np.concatenate([3 * s, 1.5 * s * s + root, s * s, 1.5 * s * s - root, -3 * s], axis=-1)


def to_real_time(params: np.ndarray, duration: float | np.ndarray) -> np.ndarray:
    """Phase -> real time for t = T z: (D, t0, mu, s, ths, the) -> (D, T t0, mu + ln T, ...)."""
    p = np.array(params, dtype=float)
    T = np.asarray(duration, dtype=float)[..., None]
    p[..., T0] *= T
    p[..., MU] += np.log(T)
    return p


def to_phase(params: np.ndarray, duration: float | np.ndarray) -> np.ndarray:
    """Real time -> phase, the inverse of `to_real_time`: (t0 / T, mu - ln T)."""
    p = np.array(params, dtype=float)
    T = np.asarray(duration, dtype=float)[..., None]
    p[..., T0] /= T
    p[..., MU] -= np.log(T)
    return p


def curvature(params: np.ndarray) -> np.ndarray:
    """Constant curvature of each component's arc, kappa = (theta_e - theta_s) / D; (..., K)."""
    p = np.asarray(params, dtype=float)
    return (p[..., THETA_E] - p[..., THETA_S]) / p[..., D]


def _arc_integrals(x: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """e^{ix}, h(x) = int_0^1 e^{ixl} dl and g(x) = int_0^1 l e^{ixl} dl (Taylor for |x| < 1e-2).

    In real arithmetic: h = (sin x + i (1 - cos x)) / x, g = (cos x + x sin x - 1 +
    i (sin x - x cos x)) / x^2, and their Taylor series to x^5 near 0.
    """
    c, s = np.cos(x), np.sin(x)
    small = np.abs(x) < 1e-2
    xs = np.where(small, 1.0, x)
    inv = 1.0 / xs
    x2 = x * x
    e, h, g = (np.empty(x.shape, dtype=complex) for _ in range(3))
    e.real, e.imag = c, s
    h.real = np.where(small, 1 + x2 * (-1 / 6 + x2 / 120), s * inv)
    h.imag = np.where(small, x * (1 / 2 + x2 * (-1 / 24 + x2 / 720)), (1.0 - c) * inv)
    inv2 = inv * inv
    g.real = np.where(small, 1 / 2 + x2 * (-1 / 8 + x2 / 144), (c + x * s - 1.0) * inv2)
    g.imag = np.where(small, x * (1 / 3 + x2 * (-1 / 30 + x2 / 840)), (s - x * c) * inv2)
    return e, h, g


def _pdf_terms(params: np.ndarray, t: np.ndarray):
    """Shared pieces for the Jacobians, all (K, N): mask, u (1 where masked), w, pdf(w), Lambda."""
    _, t0, mu, sigma, _, _ = _columns(params)
    mask, lu, w = _log_time(t0, mu, sigma, t)
    pdf = np.where(mask, np.exp(-0.5 * w * w) / _SQRT_2PI, 0.0)
    lam = np.where(mask, ndtr(w), 0.0)
    return mask, np.exp(lu), w, pdf, lam


def _stack_xy(dz: np.ndarray) -> np.ndarray:
    """Complex partials (K, 6, N) -> real Jacobian (2N, 6K), x-block then y-block.

    Entries below 1e-200 are flushed to 0: subnormal numbers slow LAPACK down by orders.
    """
    k, _, n = dz.shape
    flat = dz.transpose(2, 0, 1).reshape(n, 6 * k)
    out = np.concatenate([flat.real, flat.imag], axis=0)
    out[np.abs(out) < FLUSH] = 0.0
    return out


def position_partials(params: np.ndarray, t: np.ndarray = PHASE_GRID) -> np.ndarray:
    """(K, 6, N) complex d(arc_j)/d p_j, arc_j = x_j + i y_j: each component's partials.

    With P_j = D Lambda e^{i ths} h(dth Lambda): dP/dLambda = D e^{i phi}, dP/dthe =
    i D Lambda^2 e^{i ths} g(dth Lambda), dP/dths = i P - dP/dthe, dP/dt0 = -v_j.
    Not flushed (see `position_jacobian`).
    """
    p = np.asarray(params, dtype=float).reshape(-1, N_PARAMS)
    d, t0, mu, sigma, ths, the = _columns(p)
    u = np.subtract(t, t0)
    mask = u > _U_MIN
    u = np.where(mask, u, 1.0)
    w = np.log(u)
    w -= mu
    w /= sigma
    lam = ndtr(w)
    lam *= mask
    q = np.exp(-0.5 * w * w)  # q = -pdf / sigma
    q *= mask * (-1.0 / _SQRT_2PI) / sigma
    ex, h, g = _arc_integrals((the - ths) * lam)
    rot0 = np.exp(1j * ths)
    drot = d * rot0
    out = np.empty((len(p), N_PARAMS, lam.shape[-1]), dtype=complex)
    np.multiply(lam * rot0, h, out=out[:, D])
    dp_dlam = np.multiply(drot, ex, out=out[:, MU])
    np.multiply(dp_dlam, q / u, out=out[:, T0])
    np.multiply(dp_dlam, q * w, out=out[:, SIGMA])
    dp_dlam *= q
    dp_dthe = np.multiply(1j * drot * (lam * lam), g, out=out[:, THETA_E])
    np.multiply(1j * d, out[:, D], out=out[:, THETA_S])
    out[:, THETA_S] -= dp_dthe
    return out


def position_jacobian(params: np.ndarray, t: np.ndarray = PHASE_GRID) -> np.ndarray:
    """d[x(t_1..t_N), y(t_1..t_N)] / d[x0, y0, p_1..p_K]; shape (2N, 6K + 2) (see
    `position_partials`)."""
    p = np.asarray(params, dtype=float).reshape(-1, N_PARAMS)
    n = np.asarray(t).shape[-1]
    jac = np.zeros((2 * n, 6 * len(p) + 2))
    jac[:n, 0] = 1.0
    jac[n:, 1] = 1.0
    jac[:, 2:] = _stack_xy(position_partials(p, t))
    return jac


def velocity_jacobian(params: np.ndarray, t: np.ndarray) -> np.ndarray:
    """d[vx(t_1..t_N), vy(t_1..t_N)] / d[p_1..p_K]; shape (2N, 6K).

    With v_j = |v_j| e^{i phi_j}: d ln|v|/d(t0, mu, sigma) = ((1 + w/sigma)/u, w/sigma,
    (w^2 - 1)/sigma) and dphi/d(t0, mu, sigma) = dth (-pdf/(sigma u), -pdf/sigma, -w pdf/sigma).
    """
    p = np.asarray(params, dtype=float).reshape(-1, N_PARAMS)
    mask, u, w, pdf, lam = _pdf_terms(p, t)
    d, _, _, sigma, ths, the = _columns(p)
    dth = the - ths
    unit = np.exp(1j * (ths + dth * lam)) * pdf / (sigma * u)  # velocity per unit D
    v = d * unit
    dz = np.stack(
        [
            unit,
            v * ((1.0 + w / sigma) / u - 1j * dth * pdf / (sigma * u)),
            v * (w / sigma - 1j * dth * pdf / sigma),
            v * ((w * w - 1.0) / sigma - 1j * dth * w * pdf / sigma),
            1j * v * (1.0 - lam),
            1j * v * lam,
        ],
        axis=1,
    )
    return _stack_xy(np.where(mask[:, None, :], dz, 0.0))

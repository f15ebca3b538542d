"""Sigma-lognormal forward model: closed forms, characteristic times, time rescaling, Jacobians."""

from __future__ import annotations

import numpy as np
import pytest
from quill import lognormal as lgn
from scipy.integrate import cumulative_trapezoid
from scipy.special import ndtr

# (D, t0, mu, sigma, theta_s, theta_e): curved, turning the other way, straight, late start.
PARAMS = np.array(
    [
        [1.0, -0.05, np.log(0.3), 0.30, 0.2, 1.5],
        [0.8, 0.30, np.log(0.25), 0.25, 1.5, -0.5],
        [0.5, 0.45, np.log(0.20), 0.35, -0.5, -0.5],
        [0.3, 0.60, np.log(0.10), 0.20, 3.0, 3.0 + 1e-7],
    ]
)
START = np.array([0.3, -0.2])
FP_ERRORS = {"divide": "raise", "over": "raise", "invalid": "raise"}


def central_differences(fun, x: np.ndarray, h: float = 1e-6) -> np.ndarray:
    """d fun / d x by central differences; columns follow x."""
    cols = []
    for i in range(len(x)):
        e = np.zeros_like(x)
        e[i] = h
        cols.append((fun(x + e) - fun(x - e)) / (2 * h))
    return np.stack(cols, axis=1)


def test_closed_form_position_matches_fine_integration():
    t = np.arange(0.0, 0.99 + 5e-6, 1e-5)
    with np.errstate(**FP_ERRORS):
        v = lgn.velocity(PARAMS, t)
        closed = lgn.positions(PARAMS, START, t)
    numeric = START + cumulative_trapezoid(v, t, axis=0, initial=0.0)
    assert np.abs(closed - numeric).max() < 1e-4
    late = lgn.positions(PARAMS[1:], START, t[t <= 0.3])
    assert np.array_equal(late, np.broadcast_to(START, late.shape))  # exactly zeta_0


def test_curvature_is_constant_along_a_component():
    t = np.linspace(0.0, 1.5, 20001)
    for p in PARAMS[:2]:
        v = lgn.velocity(p[None], t)
        a = np.gradient(v, t, axis=0)
        sp = np.hypot(v[:, 0], v[:, 1])
        body = sp > 0.05 * sp.max()
        kappa = (v[body, 0] * a[body, 1] - v[body, 1] * a[body, 0]) / sp[body] ** 3
        expected = lgn.curvature(p[None])[0]
        assert np.allclose(kappa, expected, rtol=1e-4)
        assert np.std(kappa) / abs(expected) < 1e-5


def test_arc_length_and_straight_limit():
    p = PARAMS[2].copy()  # theta_s == theta_e
    t = np.linspace(0.0, 5.0, 2001)
    pos = lgn.positions(p[None], START, t)
    direction = np.array([np.cos(p[4]), np.sin(p[4])])
    lam = lgn.progress(p[None], t)[0]
    assert np.allclose(pos, START + p[0] * lam[:, None] * direction, atol=1e-12)
    curved = PARAMS[0]
    end = lgn.positions(curved[None], START, np.array([50.0]))[0]
    chord = 2 * curved[0] / abs(curved[5] - curved[4]) * np.sin(abs(curved[5] - curved[4]) / 2)
    assert np.linalg.norm(end - START) == pytest.approx(chord, rel=1e-9)


def test_straight_threshold_is_continuous():
    base = PARAMS[0].copy()
    z = lgn.PHASE_GRID
    for turn in (0.0, 1e-9, 0.999 * lgn.STRAIGHT_EPS, 1.001 * lgn.STRAIGHT_EPS, 1e-2):
        p = base.copy()
        p[5] = p[4] + turn
        lam = lgn.progress(p[None], z)[0]
        x = turn * lam  # chord form: D Lambda sinc(x/2) e^{i(theta_s + x/2)}
        ref = START + (p[0] * lam * np.sinc(x / (2 * np.pi)))[:, None] * np.column_stack(
            [np.cos(p[4] + x / 2), np.sin(p[4] + x / 2)]
        )
        assert np.abs(lgn.positions(p[None], START, z) - ref).max() < 1e-12


def test_characteristic_times_meaning():
    p = PARAMS[:3]
    ct = lgn.characteristic_times(p)
    assert ct.shape == (3, 5)
    assert np.all(np.diff(ct, axis=1) > 0)
    frac = np.array([lgn.progress(p[i : i + 1], ct[i])[0] for i in range(3)])
    expected = ndtr(-lgn.characteristic_offsets(p[:, 3]) / p[:, 3, None])
    assert np.allclose(frac, expected, atol=1e-12)
    assert np.allclose(frac[2], [0.0013, 0.062, 0.363, 0.688, 0.9987], atol=1e-3)  # sigma 0.35
    for i in range(3):
        h = 1e-5
        t3 = ct[i, 2]
        s = lgn.speed(p[i : i + 1], np.array([t3 - h, t3, t3 + h]))[0]
        assert abs(s[2] - s[0]) / (2 * h) < 1e-6 * s[1] / h  # peak: first derivative ~ 0
        for t_inf in ct[i, [1, 3]]:
            s = lgn.speed(p[i : i + 1], np.array([t_inf - h, t_inf, t_inf + h]))[0]
            second = (s[0] - 2 * s[1] + s[2]) / h**2
            assert abs(second) < 1e-4 * s[1] / np.exp(2 * p[i, 2])  # inflection


def test_time_rescaling_identity():
    T = 0.73
    z = lgn.PHASE_GRID
    real = lgn.to_real_time(PARAMS, T)
    assert np.allclose(lgn.positions(real, START, T * z), lgn.positions(PARAMS, START, z))
    assert np.allclose(lgn.velocity(real, T * z), lgn.velocity(PARAMS, z) / T)
    assert np.allclose(lgn.characteristic_times(real), T * lgn.characteristic_times(PARAMS))
    assert np.allclose(lgn.to_phase(real, T), PARAMS)
    assert np.array_equal(real[:, [0, 3, 4, 5]], PARAMS[:, [0, 3, 4, 5]])


def test_position_jacobian_matches_central_differences():
    z = lgn.PHASE_GRID
    f = np.concatenate([START, PARAMS.ravel()])

    def stacked(f):
        return lgn.positions(f[2:].reshape(-1, 6), f[:2], z).T.ravel()

    jac = lgn.position_jacobian(PARAMS, z)
    assert jac.shape == (2 * len(z), 6 * len(PARAMS) + 2)
    num = central_differences(stacked, f)
    assert np.abs(jac - num).max() < 1e-6 * max(1.0, np.abs(jac).max())


def test_velocity_jacobian_matches_central_differences():
    t = np.linspace(0.0, 1.2, 150)

    def stacked(p):
        return lgn.velocity(p.reshape(-1, 6), t).T.ravel()

    jac = lgn.velocity_jacobian(PARAMS, t)
    assert jac.shape == (2 * len(t), 6 * len(PARAMS))
    num = central_differences(stacked, PARAMS.ravel())
    assert np.abs(jac - num).max() < 1e-6 * np.abs(jac).max()


def test_batched_positions_and_padding():
    rng = np.random.default_rng(0)
    B, K = 200, 5
    batch = np.zeros((B, K, 6))
    ks = rng.integers(1, K + 1, B)
    for b, k in enumerate(ks):
        batch[b, :k] = PARAMS[rng.integers(0, len(PARAMS), k)]
        batch[b, :k, 0] *= rng.uniform(0.5, 1.5, k)
    starts = rng.normal(size=(B, 2))
    out = lgn.positions(batch, starts)
    assert out.shape == (B, 100, 2)
    for b in range(0, B, 37):
        assert np.allclose(out[b], lgn.positions(batch[b, : ks[b]], starts[b]), atol=1e-14)
    padded = lgn.pad([PARAMS[:1], PARAMS[:3]])
    assert padded.shape == (2, 3, 6) and np.all(padded[0, 1:, 0] == 0)
    assert np.allclose(lgn.positions(padded, START)[0], lgn.positions(PARAMS[:1], START))


def test_single_precision_trig_stays_within_1e_6_of_the_length():
    rng = np.random.default_rng(3)
    batch = lgn.pad([PARAMS[rng.permutation(4)[: 1 + b % 4]] for b in range(150)])
    batch[..., 0] *= rng.uniform(0.5, 2.0, batch.shape[:2])
    starts = rng.normal(size=(150, 2))
    exact = lgn.positions(batch, starts)
    fast = lgn.positions(batch, starts, lgn.PHASE_GRID, np.float32)
    err = np.abs(fast - exact).max(axis=(1, 2))
    assert np.all(err <= 1e-6 * batch[..., 0].sum(axis=1))
    assert np.all(err > 0)  # really evaluated in single precision


def test_masked_evaluation_has_no_warnings_or_nans():

    p = PARAMS.copy()
    p[:, 1] = 2.0  # no component has started on the grid
    t = np.concatenate([lgn.PHASE_GRID, [2.0, 2.0 + 1e-320]])
    with np.errstate(**FP_ERRORS):
        assert np.all(lgn.speed(p, t)[:, :-2] == 0)
        assert np.all(lgn.progress(p, t)[:, :-2] == 0)
        assert np.array_equal(lgn.direction(p, t)[:, 0], p[:, 4])
        assert np.all(lgn.positions(p, START, t)[:-2] == START)
        jp = lgn.position_jacobian(p, t)
        jv = lgn.velocity_jacobian(p, t)
    assert np.isfinite(jp).all() and np.isfinite(jv).all()

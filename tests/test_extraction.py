"""Sigma-lognormal extraction: analytic initial guess, synthetic recovery, time bases, fail-soft."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from quill import extraction as ex
from quill import lognormal as lgn

# Well separated components (peaks about 0.2 phase units apart), phase units.
SEPARATED = np.array(
    [
        [0.9, 0.02, np.log(0.12), 0.25, 0.3, 1.4],
        [0.7, 0.28, np.log(0.14), 0.22, 2.4, 1.2],
        [0.8, 0.52, np.log(0.13), 0.28, -1.0, -0.2],
    ]
)
START = np.array([0.4, -0.3])
TOL = {"D": 0.02, "t0": 0.01, "mu": 0.05, "sigma": 0.02, "theta": 0.05}  # D relative


def _assert_recovered(fit: ex.Fit, truth: np.ndarray) -> None:
    assert fit.ok and fit.n_components == len(truth)
    got = fit.params[np.argsort(lgn.characteristic_times(fit.params)[:, 2])]
    assert np.all(np.abs(got[:, 0] / truth[:, 0] - 1) < TOL["D"])
    assert np.all(np.abs(got[:, 1] - truth[:, 1]) < TOL["t0"])
    assert np.all(np.abs(got[:, 2] - truth[:, 2]) < TOL["mu"])
    assert np.all(np.abs(got[:, 3] - truth[:, 3]) < TOL["sigma"])
    assert np.all(np.abs(got[:, 4:] - truth[:, 4:]) < TOL["theta"])  # unwrapped, no 2 pi jumps


@pytest.mark.parametrize("sigma", [0.05, 0.15, 0.3, 0.6, 1.0])
@pytest.mark.parametrize(("t0", "mu"), [(-0.1, np.log(0.3)), (0.4, np.log(0.05)), (0.0, 0.5)])
def test_characteristic_points_recover_parameters_exactly(sigma, t0, mu):
    p = np.array([[1.7, t0, mu, sigma, 0.0, 0.0]])
    times = lgn.characteristic_times(p)[0, 1:4]
    speeds = lgn.speed(p, times)[0]
    cand = ex.lognormal_from_points(times, speeds)
    assert cand.shape == (9, 4)  # 3 sigma formulas x 3 point pairs
    assert np.allclose(cand, p[0, :4], rtol=1e-9, atol=1e-9)


def test_characteristic_points_guard_bad_ratios():
    times = np.array([0.2, 0.3, 0.4])
    for speeds in ([1.0, 1.0, 0.5], [1.2, 1.0, 0.5], [0.5, 1.0, 0.5], [0.0, 1.0, 0.0], [1, 0, 1]):
        cand = ex.lognormal_from_points(times, np.array(speeds, dtype=float))
        assert np.isfinite(cand).all()
    assert len(ex.lognormal_from_points(times, np.array([1.0, 1.0, 1.0]))) == 0


@pytest.mark.parametrize("k", [1, 2, 3])
def test_separated_components_are_recovered(k):
    truth = SEPARATED[:k]
    fit = ex.extract(lgn.positions(truth, START))
    assert fit.snr_db >= 25
    _assert_recovered(fit, truth)
    assert np.allclose(fit.start, START, atol=1e-3)


def test_random_overlapping_strokes_reach_25_db():
    rng = np.random.default_rng(7)
    for trial in range(12):
        k = 1 + trial % 3
        peaks = np.sort(rng.uniform(0.15, 0.8, k))
        sigma = rng.uniform(0.15, 0.4, k)
        mu = np.log(rng.uniform(0.08, 0.3, k))
        ths = rng.uniform(-np.pi, np.pi, k)
        p = np.column_stack(
            [
                rng.uniform(0.3, 1.2, k),
                peaks - np.exp(mu - sigma**2),
                mu,
                sigma,
                ths,
                ths + rng.uniform(-2, 2, k),
            ]
        )
        fit = ex.extract(lgn.positions(p, rng.normal(size=2)))
        assert fit.ok and fit.snr_db >= 25, (trial, fit.snr_db, p.tolist())
        assert 1 <= fit.n_components <= ex.K_MAX


def test_real_time_stamps_and_units():
    """A timed stroke in mm and s (non-uniform stamps) gives real-time parameters in mm."""
    truth = SEPARATED[:2]
    T, scale = 0.8, 40.0  # seconds per phase unit, mm per unit
    rng = np.random.default_rng(3)
    t = np.sort(rng.uniform(0.0, 0.99 * T, 140))
    t[0], t[-1] = 0.0, 0.99 * T
    real = lgn.to_real_time(truth, T)
    real[:, 0] *= scale
    xy = lgn.positions(real, scale * START, t)
    fit = ex.extract(xy, t)
    assert fit.snr_db >= 25
    _assert_recovered(dataclasses.replace(fit, params=_to_unit(fit.params, T, scale)), truth)
    assert np.allclose(fit.start, scale * START, atol=scale * 1e-3)
    offset = ex.extract(xy, t + 5.0)  # t0 follows the caller's time origin
    assert np.allclose(offset.params[:, 1], fit.params[:, 1] + 5.0, atol=1e-3)


def _to_unit(params: np.ndarray, T: float, scale: float) -> np.ndarray:
    p = lgn.to_phase(params, T)
    p[:, 0] /= scale
    return p


def test_untimed_grid_is_phase_grid():
    truth = SEPARATED[:1]
    fit = ex.extract(lgn.positions(truth, START, lgn.PHASE_GRID), None)
    same = ex.extract(lgn.positions(truth, START, lgn.PHASE_GRID), lgn.PHASE_GRID)
    assert np.allclose(fit.params, same.params, atol=1e-9)
    assert fit.snr_db > 60  # noise-free input is fitted exactly


def test_k_max_is_respected():
    z = lgn.PHASE_GRID
    wavy = np.column_stack([z + 0.05 * np.sin(40 * z), 0.05 * np.cos(40 * z)])
    fit = ex.extract(wavy, k_max=3)
    assert fit.n_components <= 3


def _finite(fit: ex.Fit) -> bool:
    return bool(
        np.isfinite(fit.params).all() and np.isfinite(fit.start).all() and np.isfinite(fit.snr_db)
    )


z = lgn.PHASE_GRID
FAIL_SOFT = {
    "constant_speed_line": np.column_stack([z, 0.5 * z]),
    "constant_speed_circle": np.column_stack([np.cos(3 * z), np.sin(3 * z)]),
    "clipped_at_speed": np.column_stack([np.sin(2 * z), np.sin(2 * z) ** 2]),
    "straight_bell": np.column_stack([0.5 - 0.5 * np.cos(np.pi * z / 0.99), 0 * z]),
    "monotone_speed": np.column_stack([z**2, z**2]),
    "angle_wraps": np.column_stack([np.cos(20 * z**2), np.sin(20 * z**2)]),
    "noise": np.random.default_rng(0).normal(size=(100, 2)),
    "still": np.ones((100, 2)),
    "nan": np.where(z[:, None] > 0.5, np.nan, 1.0) * np.ones((100, 2)),
    "short": np.ones((5, 2)),
}


@pytest.mark.parametrize("name", list(FAIL_SOFT))
def test_fail_soft(name):
    fit = ex.extract(FAIL_SOFT[name])
    assert _finite(fit)
    assert fit.params.shape == (fit.n_components, 6)
    if fit.ok:
        assert fit.reason == "" and fit.snr_db >= ex.MIN_SNR_DB and fit.n_components >= 1
        assert np.all(fit.params[:, 0] > 0) and np.all(fit.params[:, 3] > 0)
    else:
        assert fit.reason


def test_fail_soft_reasons():
    assert ex.extract(FAIL_SOFT["constant_speed_line"]).reason == "no_speed_peak"
    assert ex.extract(FAIL_SOFT["still"]).reason == "no_motion"
    assert ex.extract(FAIL_SOFT["nan"]).reason == "non_finite_input"
    assert ex.extract(FAIL_SOFT["short"]).reason == "too_short"
    assert ex.extract(FAIL_SOFT["noise"]).reason == "low_snr"
    assert ex.extract(FAIL_SOFT["straight_bell"]).ok
    assert ex.extract(FAIL_SOFT["clipped_at_speed"]).ok
    bad_t = np.zeros(100)
    assert ex.extract(FAIL_SOFT["straight_bell"], bad_t).reason == "bad_time_stamps"


def test_fit_is_frozen():
    fit = ex.extract(lgn.positions(SEPARATED[:1], START))
    with pytest.raises(dataclasses.FrozenInstanceError):
        fit.ok = False  # type: ignore[misc]


def test_real_uji_strokes(uji_v1):
    from quill.preprocessing import prepare_all, stroke_points

    prepared, _ = prepare_all(uji_v1.samples[:40:8])
    strokes = [stroke_points(v) for p in prepared for v in p.strokes][:5]
    assert strokes
    for xy in strokes:
        fit = ex.extract(xy)
        assert fit.ok and fit.snr_db >= 15
        assert np.allclose(lgn.positions(fit.params, fit.start)[-1], xy[-1], atol=0.05)


def test_components_do_not_cancel_on_real_strokes(uji_v1):
    """sum D stays near the path length: no pair of long arcs that undo each other."""
    from quill.preprocessing import prepare_all, stroke_points

    prepared, _ = prepare_all([s for s in uji_v1.samples if s.char in "aegs"][:24])
    ratios = []
    for xy in (stroke_points(v) for p in prepared for v in p.strokes[:1]):
        fit = ex.extract(xy)
        length = np.linalg.norm(np.diff(xy, axis=0), axis=1).sum()
        ratios.append(fit.params[:, 0].sum() / length)
    assert np.median(ratios) < 1.6 and np.max(ratios) < 3.0, np.round(ratios, 2)


def test_refit_warm_starts_from_a_neighbour_fit():
    """A fit of one stroke, refined on a nearby stroke, keeps K and reaches a good SNR."""
    from quill.extraction import refit

    p = np.array(
        [[1.0, -0.05, np.log(0.25), 0.3, 0.2, 1.4], [0.8, 0.35, np.log(0.3), 0.25, 1.6, 3.0]]
    )
    base = ex.extract(lgn.positions(p, np.zeros(2), lgn.PHASE_GRID))
    q = p.copy()
    q[:, lgn.D] *= 1.08
    q[:, lgn.THETA_E] += 0.1
    near = lgn.positions(q, np.array([0.05, -0.02]), lgn.PHASE_GRID)
    fit = refit(near, base)
    assert fit.ok and fit.n_components == base.n_components and fit.snr_db >= 25
    assert np.allclose(fit.params[:, lgn.D], q[:, lgn.D], rtol=0.1)
    assert not refit(near[:3], base).ok  # too short: fails soft, never raises


def test_angles_stay_bounded_when_a_component_is_nearly_empty():
    # a component of tiny D has a near-zero angle column in the Jacobian (x_scale "jac" then
    # scales its steps up without limit); its angle must stay where a float32 sine is exact
    assert np.isfinite(ex._component_bounds()[0]).all()
    assert np.isfinite(ex._component_bounds()[1]).all()
    rng = np.random.default_rng(11)
    for trial in range(8):
        p = np.array(
            [
                [1.0, 0.05, np.log(0.2), 0.25, 0.3, 1.4],
                [1e-3, 0.3, np.log(0.15), 0.2, 2.0, 2.1],
                [0.8, 0.4, np.log(0.2), 0.3, -1.0 + trial, -2.5 + trial],
            ]
        )
        xy = lgn.positions(p, np.zeros(2)) + 1e-4 * rng.normal(size=(100, 2))
        fit = ex.refit(xy, ex.extract(xy))
        angles = fit.params[:, [lgn.THETA_S, lgn.THETA_E]]
        assert np.isfinite(angles).all()
        assert np.abs(angles).max() <= ex.THETA_MID_MAX + ex.TURN_MAX


def test_peaks_equal_scipy_find_peaks_without_importing_it():
    """`_peaks` is find_peaks(height, prominence) exactly, plateaus included; training no
    longer imports scipy.signal (0.3-1 s)."""
    import subprocess
    import sys

    from scipy.signal import find_peaks

    rng = np.random.default_rng(0)
    for trial in range(3000):
        s = rng.normal(size=rng.integers(1, 60))
        if trial % 3 == 0:
            s = np.round(s * 2) / 2  # plateaus and ties
        if trial % 5 == 0:
            s = np.abs(s)
        floor = 0.0 if trial % 2 else float(rng.normal())
        ref, _ = find_peaks(s, height=floor, prominence=ex.PEAK_PROMINENCE * float(s.max()))
        assert np.array_equal(ex._peaks(s, floor), ref), (s, floor)
    code = "import sys, quill.extraction; print('scipy.signal' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"


def test_solver_jacobian_matches_central_differences_of_the_residuals():
    """The fused Jacobian (partials, chain rule, whitening in complex form) is the derivative
    of `_residuals` in the solver's variables, length row included."""
    sig = ex._signal(lgn.positions(SEPARATED, START), None)
    params = lgn.to_phase(SEPARATED, sig.t_scale)
    params[:, lgn.D] *= 3.0 / sig.length  # long enough to switch the length row on
    x = np.concatenate([[0.01, -0.02], ex._to_solver(params).ravel()])
    assert ex._length_excess(x, sig) > 0
    jac = ex._jacobian(x, sig)
    h = 1e-6
    num = np.stack(
        [
            (ex._residuals(x + h * e, sig) - ex._residuals(x - h * e, sig)) / (2 * h)
            for e in np.eye(len(x))
        ],
        axis=1,
    )
    assert jac.shape == num.shape
    assert np.abs(jac - num).max() < 1e-6 * np.abs(jac).max()


def test_trust_region_runs_scipys_trf_bit_for_bit(uji_v1):
    """quill.trust_region.trf gives least_squares(method="trf", x_scale="jac")'s end point and
    nfev exactly, on warm refits of real strokes (a neighbour's fit moved onto a stroke: the
    solves of a kinematic fit) and on a fresh extraction's first solve."""
    from quill.preprocessing import prepare_all
    from quill.trust_region import HAVE_STEPS, trf
    from scipy.optimize import least_squares

    assert HAVE_STEPS
    items, _ = prepare_all([s for s in uji_v1.samples if s.char == "a"][:12])
    strokes = [p.strokes[0].reshape(2, -1).T for p in items]
    lo1, hi1 = ex._component_bounds()
    checked = 0
    for a, b in zip(strokes[:-1], strokes[1:], strict=True):
        init = ex.extract(a)
        sig = ex._signal(b, None)
        if not init.ok or isinstance(sig, str):
            continue
        p = init.params.copy()
        p[:, lgn.T0] -= sig.t_offset
        p[:, lgn.D] /= sig.length
        p = lgn.to_phase(p, sig.t_scale)
        lo = np.concatenate([[-np.inf, -np.inf], np.tile(lo1, len(p))])
        hi = np.concatenate([[np.inf, np.inf], np.tile(hi1, len(p))])
        span = np.where(np.isfinite(hi - lo), hi - lo, 1.0)
        x0 = np.concatenate([(init.start - sig.origin) / sig.length, ex._to_solver(p).ravel()])
        x0 = np.clip(x0, lo + 1e-9 * span, hi - 1e-9 * span)
        for max_nfev in (5, ex.MAX_NFEV):
            ref = least_squares(
                ex._residuals, x0, jac=ex._jacobian, bounds=(lo, hi), method="trf",
                x_scale="jac", max_nfev=max_nfev, ftol=ex.TOL, xtol=ex.TOL, gtol=ex.TOL,
                args=(sig,),
            )  # fmt: skip
            got = trf(
                lambda x, s=sig: ex._residuals(x, s),
                lambda x, s=sig: ex._jacobian(x, s),
                x0, lo, hi, ex.TOL, ex.TOL, ex.TOL, max_nfev,
            )  # fmt: skip
            assert np.array_equal(got.x, ref.x) and got.nfev == ref.nfev
        checked += 1
    assert checked >= 8
    with pytest.raises(ValueError, match="outside"):
        trf(lambda x: x, lambda x: np.eye(len(x)), np.array([2.0]), np.zeros(1), np.ones(1),
            1e-4, 1e-4, 1e-4, 10)  # fmt: skip

"""Per-leaf kinematic model (paper Algorithm 2, Eq. 8 read as a push-forward; algorithms.md §4).

For every distinct leaf k of a stroke model we extract sigma-lognormal parameters from the leaf's
mean trajectory on the phase grid, f_k = [x0, y0, p_1..p_K] (6K + 2), and push the leaf's
position covariance forward to parameter space:
    Sigma_f = (J^+ F)(J^+ F)^T,   J = d zeta / d f at f_k (analytic),  J^+ = (J^T J + rho I)^-1 J^T
with F the factor of the leaf members' own covariance (Sigma_zeta = F F^T, without the shrinkage
toward the pooled covariance that the cost uses: that pooled spread mixes writing styles and
the linearization does not hold across them).
We use the push-forward, not Eq. 8's information form G^T Sigma_zeta^-1 G: with N_k << 200 the
leaf covariance is singular and the information form measures the ridge, not the data (§4.1).
We keep the low-rank factor G_k = J^+ F (P x r), so Sigma_f = G G^T is full and sampling is
f = f_k + sqrt(s) G eps. Leaves whose extraction fails keep position-space sampling.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from shared.extraction import Fit, extract, refit
from shared.gaussian import LowRankGaussian
from shared.lognormal import PHASE_GRID, position_jacobian
from shared.preprocessing import stroke_points

MAX_FACTOR_RANK = 32  # leading directions of a leaf's spread kept for the push-forward
WARM_ACCEPT_DB = 20.0  # a warm refit this good is kept; below it the leaf is extracted afresh
JACOBIAN_RIDGE = 1e-2  # rho, relative to the largest eigenvalue of J^T J (see push_forward)


@dataclass(frozen=True)
class StrokeKinematics:
    """Padded per-leaf arrays for one (S, j) stroke model, L leaves, at most K components.

    mean (L, 6K + 2) = [x0, y0, p_1..p_K] with padded components at D = 0; factor (L, 6K + 2, r);
    n_components (L,); ok (L,) False where extraction failed; snr_db (L,).
    """

    mean: np.ndarray
    factor: np.ndarray
    n_components: np.ndarray
    ok: np.ndarray
    snr_db: np.ndarray

    @property
    def k_max(self) -> int:
        return (self.mean.shape[1] - 2) // 6

    def arrays(self) -> dict[str, np.ndarray]:
        return {
            "kin_mean": self.mean,
            "kin_factor": self.factor,
            "kin_k": self.n_components,
            "kin_ok": self.ok,
            "kin_snr": self.snr_db,
        }

    @classmethod
    def from_arrays(cls, a: dict[str, np.ndarray]) -> StrokeKinematics:
        kin = cls(
            a["kin_mean"],
            a["kin_factor"],
            a["kin_k"].astype(int),
            a["kin_ok"].astype(bool),
            a["kin_snr"],
        )
        L, P = kin.mean.shape
        if kin.factor.shape[:2] != (L, P) or (P - 2) % 6 or len(kin.ok) != L:
            raise ValueError("kinematic arrays have inconsistent shapes")
        return kin


def push_forward(params: np.ndarray, start: np.ndarray, factor: np.ndarray) -> np.ndarray:
    """G = J^+ F: parameter-space factor of the position covariance F F^T (ridge pseudo-inverse).

    The ridge rho = 1e-2 max eig(J^T J) damps the ill-conditioned directions (overlapping
    components trade t0, mu, sigma and D): with a tiny ridge a full-spread draw leaves the range
    where the linearization holds and letters break up.
    """
    J = position_jacobian(params, PHASE_GRID)
    JtJ = J.T @ J
    rho = JACOBIAN_RIDGE * max(float(np.linalg.eigvalsh(JtJ)[-1]), 1e-12)
    return np.linalg.solve(JtJ + rho * np.eye(len(JtJ)), J.T @ factor)


def leaf_fits(means: np.ndarray) -> list[Fit]:
    """Lognormal fits of every leaf mean (L, 200): warm-started from the nearest fitted leaf.

    Leaves of different trees share most members, so their means are close: a refit from a
    neighbour's parameters (one bounded solve) replaces the full extraction when it reaches
    WARM_ACCEPT_DB; otherwise the leaf is extracted from scratch.
    """
    fits: list[Fit | None] = [None] * len(means)
    done: list[int] = []
    for i in np.argsort(-np.linalg.norm(means - means.mean(0), axis=1))[::-1]:
        xy = stroke_points(means[i])
        fit = None
        if done:
            j = done[int(np.argmin(np.linalg.norm(means[done] - means[i], axis=1)))]
            if fits[j].ok:
                fit = refit(xy, fits[j])
                if fit.snr_db < WARM_ACCEPT_DB:
                    fit = None
        fits[i] = fit if fit is not None else extract(xy)
        done.append(int(i))
    return fits  # type: ignore[return-value]


def fit_leaf(fit: Fit, factor: np.ndarray):
    """(f, G, K, ok, snr) for one leaf's fit and covariance factor (200, r)."""
    if not fit.ok or fit.n_components == 0:
        return None, None, 0, False, fit.snr_db
    f = np.concatenate([fit.start, fit.params.reshape(-1)])
    return f, push_forward(fit.params, fit.start, factor), fit.n_components, True, fit.snr_db


def fit_kinematics(leaves) -> StrokeKinematics:
    """Extract and push forward every leaf (LowRankGaussians of the members, unshrunk).

    Each leaf's covariance factor keeps its MAX_FACTOR_RANK leading directions (singular values
    come sorted), which bounds the snapshot size for leaves of thousands of members.
    """
    leaves = [
        LowRankGaussian(g.mean, g.basis[:, :MAX_FACTOR_RANK], g.spread[:MAX_FACTOR_RANK])
        for g in leaves
    ]
    fits = [
        fit_leaf(fit, g.factor)
        for fit, g in zip(leaf_fits(np.array([g.mean for g in leaves])), leaves, strict=True)
    ]
    k_max = max([k for _, _, k, _, _ in fits] + [1])
    r_max = max([g.factor.shape[1] for g in leaves] + [1])
    P = 6 * k_max + 2
    mean = np.zeros((len(leaves), P))
    fac = np.zeros((len(leaves), P, r_max))
    for i, (f, G, _k, ok, _) in enumerate(fits):
        if ok:
            mean[i, : len(f)] = f
            fac[i, : len(f), : G.shape[1]] = G
    ks = np.array([k for _, _, k, _, _ in fits])
    ok = np.array([o for _, _, _, o, _ in fits], dtype=bool)
    snr = np.array([s for _, _, _, _, s in fits], dtype=float)
    return StrokeKinematics(mean, fac, ks, ok, snr)

"""In-plane stiffness from the learned covariance (paper Eq. 3 read as a precision).

Per point i: W_i = (Σ_i + εI)⁻¹ with Σ_i the 2x2 position covariance in paper mm².
Normalization: one scalar per letter, s = k_nominal / median(eig(W_i) over all i), so
K_i = s·W_i keeps the *relative* precision along the letter and its median eigenvalue is
k_nominal N/m; the eigenvalues are then clipped to [k_min, k_max] and K is smoothed in time
(a Gaussian on the entries, a convex combination, so the bounds still hold).
Matrices are stored as rows [kxx, kxy, kyy].

A fair fixed baseline for a letter is `matched_fixed`: the isotropic k·I whose k is the median
of the learned profile's eigenvalues as the controller applies it (after clipping and
smoothing), pooled over both eigenvalues and every 1 kHz writing sample — so both modes have
the same median stiffness and differ only in where the stiffness goes.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.ndimage import gaussian_filter1d


@dataclass(frozen=True)
class StiffnessParams:
    """Nominal and bounding in-plane stiffness, covariance regularization, smoothing."""

    nominal: float = 600.0  # N/m: median eigenvalue after normalization; also the fixed value
    k_min: float = 100.0  # N/m
    k_max: float = 1500.0  # N/m
    eps_mm2: float = 0.01  # ε (mm²): caps the precision of near-deterministic points
    smooth_s: float = 0.03  # Gaussian σ (s) of the temporal smoothing
    fixed: float | None = None  # N/m of the fixed mode while writing (None: nominal)

    @property
    def fixed_k(self) -> float:
        return self.nominal if self.fixed is None else self.fixed


def _eig2(k: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Eigen-decomposition of symmetric 2x2 rows [a, b, c]: (λ_big, λ_small, angle of λ_big)."""
    a, b, c = k[..., 0], k[..., 1], k[..., 2]
    m, r = 0.5 * (a + c), np.hypot(0.5 * (a - c), b)
    return m + r, m - r, 0.5 * np.arctan2(2.0 * b, a - c)


def _compose2(l1: np.ndarray, l2: np.ndarray, theta: np.ndarray) -> np.ndarray:
    """Rows [kxx, kxy, kyy] of R(θ) diag(l1, l2) R(θ)ᵀ."""
    c, s = np.cos(theta), np.sin(theta)
    return np.stack([l1 * c * c + l2 * s * s, (l1 - l2) * c * s, l1 * s * s + l2 * c * c], -1)


def precision(cov_mm2: np.ndarray, eps_mm2: float) -> np.ndarray:
    """W = (Σ + εI)⁻¹ for rows Σ = [sxx, sxy, syy] (mm²); rows of W in 1/mm²."""
    sxx, sxy, syy = (cov_mm2[:, i] + (eps_mm2 if i != 1 else 0.0) for i in range(3))
    det = sxx * syy - sxy * sxy
    if np.any(det <= 0.0):
        raise ValueError("a covariance is not positive definite (sxx·syy <= sxy²)")
    return np.column_stack([syy / det, -sxy / det, sxx / det])


def clip_eigenvalues(k: np.ndarray, k_min: float, k_max: float) -> np.ndarray:
    """Rows of K with eigenvalues clipped to [k_min, k_max], eigenvectors kept."""
    l1, l2, th = _eig2(k)
    return _compose2(np.clip(l1, k_min, k_max), np.clip(l2, k_min, k_max), th)


def learned_stiffness(cov_mm2: np.ndarray, p: StiffnessParams) -> np.ndarray:
    """K_i = clip(s·W_i) with s = nominal / median eig(W) (module docstring); N/m rows."""
    w = precision(np.asarray(cov_mm2, dtype=float), p.eps_mm2)
    l1, l2, _ = _eig2(w)
    s = p.nominal / float(np.median(np.concatenate([l1, l2])))
    return clip_eigenvalues(s * w, p.k_min, p.k_max)


def fixed_stiffness(n: int, k: float) -> np.ndarray:
    """n rows of the isotropic stiffness k·I."""
    out = np.zeros((n, 3))
    out[:, 0] = out[:, 2] = k
    return out


def smooth(k: np.ndarray, dt: float, sigma_s: float) -> np.ndarray:
    """Gaussian smoothing of the rows over time (σ in s, samples dt apart, edges held)."""
    if sigma_s <= 0.0 or len(k) < 2:
        return k
    return gaussian_filter1d(k, sigma_s / dt, axis=0, mode="nearest")


def eigen_axes(k: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(λ_big, λ_small, angle rad of the stiff axis) per row, for plots and checks."""
    return _eig2(np.asarray(k, dtype=float))


def matched_fixed(k: np.ndarray) -> float:
    """median(λ₁, λ₂ over the rows) of a stiffness profile: the comparable isotropic k, N/m."""
    l1, l2, _ = _eig2(np.asarray(k, dtype=float))
    return float(np.median(np.concatenate([l1, l2])))

"""Per-unit kinematic model (paper Algorithm 2, Eq. 8 read as a push-forward; algorithms.md §4).

A unit k is one stroke of an anchor (quill.anchors: a single-style neighbourhood inside a leaf;
the paper uses the leaf itself). For every unit we extract sigma-lognormal parameters from its
centre trajectory on the phase grid, f_k = [x0, y0, p_1..p_K] (6K + 2), and push the leaf's
position covariance forward to parameter space:
    Sigma_f = (J^+ F)(J^+ F)^T,   J = d zeta / d f at f_k (analytic),  J^+ = (J^T J + rho I)^-1 J^T
with F the factor of the leaf members' own covariance (Sigma_zeta = F F^T, without the shrinkage
toward the pooled covariance that the cost uses: that pooled spread mixes writing styles and
the linearization does not hold across them).
We use the push-forward, not Eq. 8's information form G^T Sigma_zeta^-1 G: with N_k << 200 the
leaf covariance is singular and the information form measures the ridge, not the data (§4.1).
We keep the low-rank factor G_k = J^+ F (P x r), so Sigma_f = G G^T is full and sampling is
f = f_k + sqrt(s) G eps. Units whose extraction fails are never drawn (a letter with none left
is drawn in position space).

What the lognormal draw misses is kept in position space, from the members' own trajectories:
    offset    o_k = mu_k - g(f_k)                     (the fit's error on the leaf mean)
    residual  R_k = F - J S G,  S = diag(1, .., sqrt(RESIDUAL_TIMING) on t0, mu, sigma, ..)
so a draw g(f_k + sqrt(s) S G eps) + o_k + sqrt(s) R_k eps has, to first order, exactly the
leaf's mean and spread F eps. R_k is smooth (built from real strokes) and carries the timing
part of the spread linearly: drawing (t0, mu, sigma) of each component independently through
g makes speed profiles jerkier than human ones. R_k keeps RESIDUAL_RANK leading directions
(R_k ~ U_q (V_q^T eps)), which bounds the snapshot.
"""

from __future__ import annotations

import threading
from collections import OrderedDict
from dataclasses import dataclass
from functools import cached_property
from typing import TYPE_CHECKING

import numpy as np

from quill.lognormal import PHASE_GRID, position_jacobian, positions
from quill.preprocessing import stroke_points

if TYPE_CHECKING:  # extraction (scipy.optimize, scipy.signal) is for fitting, not for loading
    from quill.extraction import Fit

__all__ = [
    "N_GRID",
    "MAX_FACTOR_RANK",
    "WARM_ACCEPT_DB",
    "JACOBIAN_RIDGE",
    "RESIDUAL_TIMING",
    "RESIDUAL_RANK",
    "StrokeKinematics",
    "push_forward",
    "timing_scale",
    "residual_factor",
    "ExtractionCache",
    "EXTRACTIONS",
    "leaf_fits",
    "LeafKinematics",
    "fit_leaf",
    "fit_kinematics",
    "derive",
]

N_GRID = len(PHASE_GRID)
MAX_FACTOR_RANK = 32  # leading directions of a leaf's spread kept for the push-forward
WARM_ACCEPT_DB = 20.0  # a warm refit this good is kept; below it the leaf is extracted afresh
JACOBIAN_RIDGE = 1e-2  # rho, relative to the largest eigenvalue of J^T J (see push_forward)
RESIDUAL_TIMING = 0.0  # share of the timing spread drawn through g (= synthesis.TIMING_NOISE)
RESIDUAL_RANK = 8  # leading directions of the position-space residual kept per leaf


@dataclass(frozen=True)
class StrokeKinematics:
    """Padded per-leaf arrays for one (S, j) stroke model, L leaves, at most K components.

    mean (L, 6K + 2) = [x0, y0, p_1..p_K] with padded components at D = 0; factor (L, 6K + 2, r);
    n_components (L,); ok (L,) False where extraction failed; snr_db (L,). Position-space
    terms on the phase grid (None in snapshots from before them): offset (L, 100, 2),
    residual (L, 100, 2, q) and residual_map (L, q, r), the residual being
    residual @ (residual_map @ eps) for the eps of the factor.
    """

    mean: np.ndarray
    factor: np.ndarray
    n_components: np.ndarray
    ok: np.ndarray
    snr_db: np.ndarray
    offset: np.ndarray | None = None
    residual: np.ndarray | None = None
    residual_map: np.ndarray | None = None

    @property
    def k_max(self) -> int:
        return (self.mean.shape[1] - 2) // 6

    @cached_property
    def sigma(self) -> np.ndarray:
        """(L, K) every unit's sigma of each component (0 for padding)."""
        return self.mean[:, 2:].reshape(len(self.mean), self.k_max, 6)[..., 3]

    def arrays(self) -> dict[str, np.ndarray]:
        out = {
            "kin_mean": self.mean,
            "kin_factor": self.factor,
            "kin_k": self.n_components,
            "kin_ok": self.ok,
            "kin_snr": self.snr_db,
        }
        if self.offset is not None:
            out.update(
                kin_offset=self.offset,
                kin_residual=self.residual,
                kin_residual_map=self.residual_map,
            )
        return out

    def served(self, keep: np.ndarray) -> dict[str, np.ndarray]:
        """The arrays a snapshot holds for the units `keep`: parameters, component counts, SNR
        and offset (float32); `derive` rebuilds the rest from them and the units' position
        factors (quill.anchors)."""
        if self.offset is None:
            raise ValueError("kinematics without position-space residuals cannot be served")
        mean = self.mean[keep].astype(np.float32)
        J = _unit_jacobians(mean.astype(float), self.n_components[keep])
        return {
            "kin_rho": _ridge(_gram(J)),
            "kin_mean": mean,
            "kin_k": self.n_components[keep],
            "kin_snr": self.snr_db[keep],
            "kin_offset": self.offset[keep].astype(np.float32),
        }

    @classmethod
    def from_arrays(cls, a: dict[str, np.ndarray]) -> StrokeKinematics:
        kin = cls(
            a["kin_mean"],
            a["kin_factor"],
            a["kin_k"].astype(int),
            a["kin_ok"].astype(bool),
            a["kin_snr"],
            a.get("kin_offset"),
            a.get("kin_residual"),
            a.get("kin_residual_map"),
        )
        L, P = kin.mean.shape
        if kin.factor.shape[:2] != (L, P) or (P - 2) % 6 or len(kin.ok) != L:
            raise ValueError("kinematic arrays have inconsistent shapes")
        if kin.offset is not None and not _residual_shapes_ok(kin):
            raise ValueError("kinematic residual arrays have inconsistent shapes")
        return kin


def _residual_shapes_ok(kin: StrokeKinematics) -> bool:
    L, _, r = kin.factor.shape
    if kin.residual is None or kin.residual_map is None:
        return False
    q = kin.residual.shape[-1]
    return (
        kin.offset.shape == (L, N_GRID, 2)
        and kin.residual.shape == (L, N_GRID, 2, q)
        and kin.residual_map.shape == (L, q, r)
    )


def push_forward(params: np.ndarray, start: np.ndarray, factor: np.ndarray) -> np.ndarray:
    """G = J^+ F: parameter-space factor of the position covariance F F^T (ridge pseudo-inverse).

    The ridge rho = 1e-2 max eig(J^T J) damps the ill-conditioned directions (overlapping
    components trade t0, mu, sigma and D): with a tiny ridge a full-spread draw leaves the range
    where the linearization holds and letters break up.
    """
    return _push_forward(position_jacobian(params, PHASE_GRID), factor)


def _push_forward(J: np.ndarray, factor: np.ndarray) -> np.ndarray:
    """(J^T J + rho I)^-1 J^T F for a Jacobian J (200, P)."""
    Jt = np.ascontiguousarray(J.T)  # see _gram: J.T @ J of the view is ~300x slower at P = 50
    JtJ = Jt @ J
    rho = JACOBIAN_RIDGE * max(float(np.linalg.eigvalsh(JtJ)[-1]), 1e-12)
    return np.linalg.solve(JtJ + rho * np.eye(len(JtJ)), Jt @ factor)


def timing_scale(n_components: int, timing: float = RESIDUAL_TIMING) -> np.ndarray:
    """S = diag(1, 1, [1, sqrt(timing) x 3, 1, 1] per component): the drawn share of G."""
    comp = np.array([1.0, *[np.sqrt(timing)] * 3, 1.0, 1.0])
    return np.concatenate([[1.0, 1.0], np.tile(comp, n_components)])


def residual_factor(
    J: np.ndarray, factor: np.ndarray, G: np.ndarray, rank: int = RESIDUAL_RANK
) -> tuple[np.ndarray, np.ndarray]:
    """(U (200, q), V^T (q, r)) with R = F - J S G ~ U V^T: the spread g's draw misses."""
    K = (J.shape[1] - 2) // 6
    R = factor - J @ (timing_scale(K)[:, None] * G)
    if R.shape[1] == 0:
        return R, np.zeros((0, 0))
    U, s, Vt = np.linalg.svd(R, full_matrices=False)
    q = min(rank, len(s))
    return U[:, :q] * s[:q], Vt[:q]


class ExtractionCache:
    """Memo of the two pure steps of `leaf_fits`: `extract(xy)` keyed by the stroke's bytes,
    `refit(xy, init)` by the stroke's and the initial fit's parameters. A retrain after one
    more demonstration finds most anchors (their centres, bit for bit) and most warm starts
    unchanged; their fits come from here, exactly what the solver would return again (both
    steps are deterministic functions of these inputs). Least recently used entries go first
    beyond `max_entries`; thread-safe. `hits` and `misses` count look-ups."""

    def __init__(self, max_entries: int = 4096) -> None:
        self.max_entries = max_entries
        self.hits = 0
        self.misses = 0
        self._entries: OrderedDict[tuple, Fit] = OrderedDict()
        self._lock = threading.Lock()

    def __len__(self) -> int:
        return len(self._entries)

    def clear(self) -> None:
        with self._lock:
            self._entries.clear()
            self.hits = self.misses = 0

    def _get(self, key: tuple, compute) -> Fit:
        with self._lock:
            got = self._entries.get(key)
            if got is not None:
                self._entries.move_to_end(key)
                self.hits += 1
                return got
            self.misses += 1
        fit = compute()
        for a in (fit.params, fit.start):
            a.flags.writeable = False  # shared between callers: nobody may change it
        with self._lock:
            self._entries[key] = fit
            while len(self._entries) > self.max_entries:
                self._entries.popitem(last=False)
        return fit

    def extract(self, xy: np.ndarray) -> Fit:
        from quill.extraction import extract

        key = np.ascontiguousarray(xy, dtype=float)
        return self._get(("extract", key.shape, key.tobytes()), lambda: extract(xy))

    def refit(self, xy: np.ndarray, init: Fit) -> Fit:
        from quill.extraction import refit

        c = np.ascontiguousarray(xy, dtype=float)
        p = np.ascontiguousarray(init.params, dtype=float)
        s = np.ascontiguousarray(init.start, dtype=float)
        key = ("refit", c.shape, c.tobytes(), p.shape, p.tobytes(), s.tobytes())
        return self._get(key, lambda: refit(xy, init))


EXTRACTIONS = ExtractionCache()  # this process's memo (the learner's retrains share it)


def leaf_fits(means: np.ndarray, cache: ExtractionCache | None = None) -> list[Fit]:
    """Lognormal fits of every leaf mean (L, 200): warm-started from the nearest fitted leaf.

    Leaves of different trees share most members, so their means are close: a refit from a
    neighbour's parameters (one bounded solve) replaces the full extraction when it reaches
    WARM_ACCEPT_DB; otherwise the leaf is extracted from scratch. Both go through `cache`
    (default EXTRACTIONS), which returns what they would compute again.
    """
    cache = EXTRACTIONS if cache is None else cache
    fits: list[Fit | None] = [None] * len(means)
    done: list[int] = []
    for i in np.argsort(-np.linalg.norm(means - means.mean(0), axis=1))[::-1]:
        xy = stroke_points(means[i])
        fit = None
        if done:
            j = done[int(np.argmin(np.linalg.norm(means[done] - means[i], axis=1)))]
            if fits[j].ok:
                fit = cache.refit(xy, fits[j])
                if fit.snr_db < WARM_ACCEPT_DB:
                    fit = None
        fits[i] = fit if fit is not None else cache.extract(xy)
        done.append(int(i))
    return fits  # type: ignore[return-value]


@dataclass(frozen=True)
class LeafKinematics:
    """One leaf's parameters f (6K + 2), factor G (6K + 2, r), offset (200,) and residual."""

    f: np.ndarray | None
    G: np.ndarray | None
    k: int
    ok: bool
    snr_db: float
    offset: np.ndarray | None = None
    residual: tuple[np.ndarray, np.ndarray] | None = None


def fit_leaf(fit: Fit, factor: np.ndarray, mean: np.ndarray | None = None) -> LeafKinematics:
    """Parameters, push-forward and position-space residual of one leaf's fit (mean (200,),
    covariance factor (200, r)); offset and residual only with the mean."""
    if not fit.ok or fit.n_components == 0:
        return LeafKinematics(None, None, 0, False, fit.snr_db)
    f = np.concatenate([fit.start, fit.params.reshape(-1)])
    J = position_jacobian(fit.params, PHASE_GRID)
    G = _push_forward(J, factor)
    if mean is None:
        return LeafKinematics(f, G, fit.n_components, True, fit.snr_db)
    g_k = positions(fit.params, fit.start, PHASE_GRID)  # (100, 2)
    offset = mean - g_k.T.reshape(-1)
    res = residual_factor(J, factor, G)
    return LeafKinematics(f, G, fit.n_components, True, fit.snr_db, offset, res)


def _unit_jacobians(mean: np.ndarray, ks: np.ndarray) -> np.ndarray:
    """(A, 200, P) position Jacobians of A units' parameters (A, P) with ks (A,) components
    each (padded columns 0), from one Jacobian call for all their components."""
    A, P = mean.shape
    K = (P - 2) // 6
    real = np.arange(K) < ks[:, None]  # (A, K)
    unit, comp = np.nonzero(real)
    cols = position_jacobian(mean[:, 2:].reshape(A, K, 6)[real], PHASE_GRID)[:, 2:]
    J = np.zeros((A, 2 * N_GRID, P))
    J[:, :N_GRID, 0] = 1.0
    J[:, N_GRID:, 1] = 1.0
    at = 2 + 6 * comp[:, None] + np.arange(6)  # (n, 6): each component's columns in its unit
    J[unit[:, None], :, at] = cols.reshape(2 * N_GRID, len(unit), 6).transpose(1, 2, 0)
    return J


def _gram(J: np.ndarray) -> np.ndarray:
    """(A, P, P) J^T J of a stack (A, 200, P). Through a contiguous copy of J^T (the same
    numbers): NumPy's matmul of the transposed view takes ~25x longer (0.4 s for 20 units;
    its A^T A path is slow here from P ~ 50)."""
    return np.ascontiguousarray(J.transpose(0, 2, 1)) @ J


def _ridge(JtJ: np.ndarray) -> np.ndarray:
    """rho of `_push_forward` for a stack of J^T J (A, P, P)."""
    return JACOBIAN_RIDGE * np.maximum(np.linalg.eigvalsh(JtJ)[:, -1], 1e-12)


def derive(a: dict[str, np.ndarray], factors: np.ndarray) -> StrokeKinematics:
    """The StrokeKinematics of served arrays `a` (`StrokeKinematics.served`: every unit
    usable) and the units' position factors (A, 200, r): G = J^+ F and the residual
    F - J S G recomputed as `fit_leaf` computes them, batched over the units."""
    mean = np.asarray(a["kin_mean"], dtype=float)
    ks = np.asarray(a["kin_k"]).astype(int)
    offset = np.asarray(a["kin_offset"], dtype=float)
    rho = np.asarray(a["kin_rho"], dtype=float)
    A, P = mean.shape
    K = (P - 2) // 6
    F = np.asarray(factors, dtype=float)[:, :, :MAX_FACTOR_RANK]
    if (P - 2) % 6 or ks.shape != (A,) or rho.shape != (A,) or len(F) != A:
        raise ValueError("kinematic arrays have inconsistent shapes")
    if offset.shape != (A, N_GRID, 2) or F.shape[1] != 2 * N_GRID:
        raise ValueError("kinematic arrays have inconsistent shapes")
    if A == 0 or ks.min() < 1 or ks.max() > K or not np.all(rho > 0):
        raise ValueError("kinematic units must have 1..K components and a positive ridge")
    J = _unit_jacobians(mean, ks)
    Jt = np.ascontiguousarray(J.transpose(0, 2, 1))  # see _gram
    G = np.linalg.solve(Jt @ J + rho[:, None, None] * np.eye(P), Jt @ F)
    R = F - J @ (timing_scale(K)[:, None] * G)
    r = F.shape[2]
    if r <= RESIDUAL_RANK:  # R itself: what fit_leaf's U_q V_q^T equals when nothing is cut
        res, res_map = R, np.broadcast_to(np.eye(r), (A, r, r))
    else:
        U, sv, Vt = np.linalg.svd(R, full_matrices=False)
        res, res_map = U[:, :, :RESIDUAL_RANK] * sv[:, None, :RESIDUAL_RANK], Vt[:, :RESIDUAL_RANK]
    q = res.shape[2]
    res_pts = res.reshape(A, 2, N_GRID, q).transpose(0, 2, 1, 3)
    return StrokeKinematics(
        mean,
        G,
        ks,
        np.ones(A, dtype=bool),
        np.asarray(a["kin_snr"], dtype=float),
        offset,
        np.ascontiguousarray(res_pts),
        np.ascontiguousarray(res_map),
    )


def fit_kinematics(means: np.ndarray, factors: np.ndarray) -> StrokeKinematics:
    """Extract, push forward and take the residual of every anchor (or leaf): means (L, 200),
    spread factors (L, 200, r) with Sigma_k = F_k F_k^T (zero columns are padding).

    Each factor keeps its MAX_FACTOR_RANK leading columns, which bounds the snapshot size.
    """
    factors = factors[:, :, :MAX_FACTOR_RANK]
    fits = [
        fit_leaf(fit, F, mu) for fit, F, mu in zip(leaf_fits(means), factors, means, strict=True)
    ]
    k_max = max([lk.k for lk in fits] + [1])
    r_max = max(factors.shape[2], 1)
    q_max = max([lk.residual[0].shape[1] for lk in fits if lk.ok] + [1])
    L, P = len(means), 6 * k_max + 2
    mean, fac = np.zeros((L, P)), np.zeros((L, P, r_max))
    offset, res = np.zeros((L, 2 * N_GRID)), np.zeros((L, 2 * N_GRID, q_max))
    res_map = np.zeros((L, q_max, r_max))
    for i, lk in enumerate(fits):
        if lk.ok:
            n, r = len(lk.f), lk.G.shape[1]
            mean[i, :n], fac[i, :n, :r], offset[i] = lk.f, lk.G, lk.offset
            U, Vt = lk.residual
            res[i, :, : U.shape[1]], res_map[i, : Vt.shape[0], : Vt.shape[1]] = U, Vt
    ks = np.array([lk.k for lk in fits])
    ok = np.array([lk.ok for lk in fits], dtype=bool)
    snr = np.array([lk.snr_db for lk in fits], dtype=float)
    res_pts = res.reshape(L, 2, N_GRID, q_max).transpose(0, 2, 1, 3)  # (L, 100, 2, q)
    offset_pts = np.ascontiguousarray(stroke_points(offset))
    res_pts = np.ascontiguousarray(res_pts)
    return StrokeKinematics(mean, fac, ks, ok, snr, offset_pts, res_pts, res_map)

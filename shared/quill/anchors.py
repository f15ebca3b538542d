"""Style anchors: where synthesis starts a letter, each in one writing style.

A leaf of the ensemble holds |D_k| whole letters (all S strokes, one joint vector), and its mean
is a blend of them: letters written in different ways (an 'a' started at the top or at the
bowl, a 'k' with two or three strokes placed differently) average to a shape nobody writes, and
the blend is narrower and smoother than any member. Synthesis therefore starts from an anchor
inside a leaf instead of from the leaf mean:

- anchor a belongs to member i (members uniform: a tree uniform, then the leaf of i in it, is
  Eq. 4's leaf probability |D_k| / |D|);
- its neighbourhood N_a: the members nearest to i (Euclidean in joint position space, i
  included, a letter present twice in the data counted once) within the smallest leaf of the
  ensemble that holds i, at most n_neighbours and none further than radius x the distance d_1
  from i to its nearest other member: one style (with few letters, the nth nearest is already
  another way of writing it: an 'x' begun with the other diagonal, whose blend is no letter);
  but never fewer than MIN_DISTINCT = 3 distinct letters (the nearest beyond the radius then
  join), so that no anchor gives one person's letter back (a centre of one or two letters and
  the spread of two are that letter, or that pair, again);
- its centre: the mean of the max(anchor_size, MIN_DISTINCT) members of N_a nearest to i
  (never one person's letter);
- its spread: the factor F_a = (Z_N - mean_N)^T / sqrt(|N_a| - 1) of the neighbourhood's joint
  covariance, so that all strokes move together under one draw eps (stroke j takes rows
  200 j .. 200 j + 199 of F_a);
- its durations: the mean and the standard deviation over N_a of every stroke's duration;
- its size: the mean millimetres per normalized unit of the centre's members (writers write
  letters of very different sizes; one median size for all is a tell).

Members the ensemble finds least likely (the outlier_share of lowest Eq. 4 log-density: a
letter cut from a word, a slip, another character) anchor nothing; with more members left than
max_anchors, a seeded uniform subset of them anchors.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np

__all__ = ["MIN_DISTINCT", "N_POINTS", "STROKE_DIM", "Anchors", "smallest_leaves", "find_anchors"]

N_POINTS = 100
STROKE_DIM = 2 * N_POINTS
MIN_DISTINCT = 3  # distinct letters in every anchor's centre and neighbourhood, at least
_SAME = 1e-9  # rows closer than this are the same letter


@dataclass(frozen=True)
class Anchors:
    """A anchors of one stroke count S: centres (A, 200 S), factors (A, 200 S, r) zero-padded,
    member (A,) index of each anchor's training letter, duration mean and sd (A, S), scale
    (A,) mm per normalized unit, and weight (A,): how often synthesis starts from each anchor
    relative to the others (None: all alike; set by the legibility guard, quill.guard).

    A model loaded from a snapshot holds no member and no centre (None): synthesis needs
    neither (the centre is in the kinematic parameters and offset, quill.kinematic_model)."""

    member: np.ndarray | None
    centre: np.ndarray | None
    factor: np.ndarray
    duration_mean: np.ndarray
    duration_sd: np.ndarray
    scale: np.ndarray
    weight: np.ndarray | None = None

    def __len__(self) -> int:
        return len(self.scale)

    @property
    def n_strokes(self) -> int:
        return self.factor.shape[1] // STROKE_DIM

    def stroke(self, j: int) -> tuple[np.ndarray, np.ndarray]:
        """(centres (A, 200), factors (A, 200, r)) of stroke j (a fitted model only)."""
        if self.centre is None:
            raise ValueError("anchors loaded from a snapshot keep no centres")
        blk = slice(STROKE_DIM * j, STROKE_DIM * (j + 1))
        return self.centre[:, blk], self.factor[:, blk]

    def stroke_factor(self, j: int) -> np.ndarray:
        """(A, 200, r) spread factors of stroke j."""
        return self.factor[:, STROKE_DIM * j : STROKE_DIM * (j + 1)]

    def point_covariances(self, j: int) -> np.ndarray:
        """(A, 100, 2, 2) marginal x-y covariance of stroke j at each grid point."""
        return self._point_covariances[j]

    @cached_property
    def _point_covariances(self) -> list[np.ndarray]:
        F = self.factor.reshape(len(self), self.n_strokes, 2, N_POINTS, -1)
        return list(np.einsum("ksanr,ksbnr->sknab", F, F))

    def drawable(self, usable: np.ndarray) -> np.ndarray:
        """The anchors among `usable` that synthesis can start from: all of them, or those of
        positive weight when the guard weighed them (and did not rule out every one)."""
        if self.weight is None or not self.weight[usable].sum() > 0:
            return usable
        return usable[self.weight[usable] > 0]

    def served(self, keep: np.ndarray) -> Anchors:
        """The anchors `keep` as a snapshot holds them: no member, no centre, factors float32."""
        return Anchors(
            None,
            None,
            self.factor[keep].astype(np.float32),
            self.duration_mean[keep],
            self.duration_sd[keep],
            self.scale[keep],
            None if self.weight is None else self.weight[keep],
        )

    def arrays(self) -> dict[str, np.ndarray]:
        out = {
            "anchor_factor": self.factor,
            "anchor_duration_mean": self.duration_mean,
            "anchor_duration_sd": self.duration_sd,
            "anchor_scale": self.scale,
        }
        if self.member is not None:
            out["anchor_member"] = self.member
        if self.centre is not None:
            out["anchor_centre"] = self.centre
        if self.weight is not None:
            out["anchor_weight"] = self.weight
        return out

    @classmethod
    def from_arrays(cls, a: dict[str, np.ndarray]) -> Anchors:
        member, centre = a.get("anchor_member"), a.get("anchor_centre")
        out = cls(
            None if member is None else member.astype(int),
            None if centre is None else np.asarray(centre, dtype=float),
            np.asarray(a["anchor_factor"], dtype=float),
            np.asarray(a["anchor_duration_mean"], dtype=float),
            np.asarray(a["anchor_duration_sd"], dtype=float),
            np.asarray(a["anchor_scale"], dtype=float),
            None if a.get("anchor_weight") is None else np.asarray(a["anchor_weight"], float),
        )
        A, d = out.factor.shape[:2]
        S = d // STROKE_DIM
        if (
            d % STROKE_DIM
            or out.factor.ndim != 3
            or (out.centre is not None and out.centre.shape != (A, d))
            or (out.member is not None and out.member.shape != (A,))
            or out.duration_mean.shape != (A, S)
            or out.duration_sd.shape != (A, S)
            or out.scale.shape != (A,)
            or (out.weight is not None and out.weight.shape != (A,))
            or (out.weight is not None and not np.all(out.weight >= 0))
        ):
            raise ValueError("anchor arrays have inconsistent shapes")
        return out


def smallest_leaves(leaf_of: np.ndarray, leaf_sizes: np.ndarray) -> np.ndarray:
    """(n,) for every member the id of the smallest leaf (over all trees) that holds it."""
    sizes = leaf_sizes[leaf_of]  # (n, M)
    return leaf_of[np.arange(len(leaf_of)), np.argmin(sizes, axis=1)]


def find_anchors(
    X: np.ndarray,
    durations: np.ndarray,
    scales: np.ndarray,
    leaf_members: list[np.ndarray],
    leaf_of: np.ndarray | None,
    *,
    log_density: np.ndarray | None = None,
    outlier_share: float = 0.0,
    max_anchors: int,
    anchor_size: int,
    n_neighbours: int,
    radius: float = 1.5,
    random_state: int | None = 0,
) -> Anchors:
    """Anchors of the letters X (n, 200 S) with durations (n, S) and mm scales (n,) (see the
    module docstring).

    leaf_members / leaf_of: the fitted ensemble's leaves and each member's leaf per tree
    (leaf_of None: one leaf holding everything, as for the single-Gaussian baseline);
    log_density (n,): the model's log-density of each member, for outlier_share.
    """
    n = len(X)
    rng = np.random.default_rng(random_state)
    members = np.arange(n)
    if log_density is not None and outlier_share > 0 and n >= 10:
        members = np.sort(np.argsort(log_density)[int(outlier_share * n) :])
    if len(members) > max_anchors:
        members = np.sort(rng.choice(members, max_anchors, replace=False))
    if leaf_of is None:
        home = np.zeros(n, dtype=int)
        leaf_members = [np.arange(n)]
    else:
        sizes = np.array([len(m) for m in leaf_members])
        home = smallest_leaves(leaf_of, sizes)
    r = max(1, min(n_neighbours, n) - 1)
    A, d, S = len(members), X.shape[1], durations.shape[1]
    centre, factor = np.empty((A, d)), np.zeros((A, d, r))
    d_mean, d_sd, scale = np.empty((A, S)), np.empty((A, S)), np.empty(A)
    for a, i in enumerate(members.tolist()):
        pool = leaf_members[home[i]]
        dist = np.linalg.norm(X[pool] - X[i], axis=1)
        rank = np.argsort(dist, kind="stable")
        order = _private(X, pool[rank], dist[rank], radius)
        near = order[:n_neighbours]
        own = order[: max(anchor_size, MIN_DISTINCT)]
        centre[a] = X[own].mean(axis=0)
        if len(near) > 1:
            Z = X[near]
            factor[a, :, : len(near) - 1] = _span_factor(Z)
        d_mean[a] = durations[own].mean(axis=0)
        d_sd[a] = durations[near].std(axis=0)
        scale[a] = scales[own].mean()
    return Anchors(members, centre, factor, d_mean, d_sd, scale)


def _private(X: np.ndarray, order: np.ndarray, dist: np.ndarray, radius: float) -> np.ndarray:
    """The neighbourhood of order[0] (members by distance `dist`): distinct rows only (a
    duplicated letter counts once), those within radius x the nearest other one, and never
    fewer than MIN_DISTINCT (the nearest distinct ones beyond the radius when needed), so
    neither the centre nor the spread of an anchor gives one person's letter back."""
    keep = np.ones(len(order), dtype=bool)
    tie = np.flatnonzero(np.diff(dist) <= _SAME) + 1  # equal rows are equally far
    if len(tie):
        keep[tie] = np.linalg.norm(X[order[tie]] - X[order[tie - 1]], axis=1) > _SAME
    keep[1:] &= dist[1:] > _SAME  # copies of the anchor's own letter
    order, dist = order[keep], dist[keep]
    d1 = dist[min(1, len(dist) - 1)]
    within = int(np.count_nonzero(dist <= radius * d1 + 1e-12))
    return order[: max(within, min(MIN_DISTINCT, len(order)))]


def _span_factor(Z: np.ndarray) -> np.ndarray:
    """(d, m - 1) factor F with F F^T the unbiased covariance of the m rows of Z: the data-span
    factor (Z - mean)^T / sqrt(m - 1) turned into its m - 1 independent directions."""
    C = (Z - Z.mean(axis=0)).T / np.sqrt(len(Z) - 1)
    U, s, _ = np.linalg.svd(C, full_matrices=False)
    return U[:, : len(Z) - 1] * s[: len(Z) - 1]

"""Style anchors: where synthesis starts a letter, each in one writing style.

A leaf of the ensemble holds |D_k| whole letters (all S strokes, one joint vector), and its mean
is a blend of them: letters written in different ways (an 'a' started at the top or at the
bowl, a 'k' with two or three strokes placed differently) average to a shape nobody writes, and
the blend is narrower and smoother than any member. Synthesis therefore starts from an anchor
inside a leaf instead of from the leaf mean:

- anchor a belongs to member i (members uniform: a tree uniform, then the leaf of i in it, is
  Eq. 4's leaf probability |D_k| / |D|);
- its neighbourhood N_a: the members nearest to i (Euclidean in joint position space, i
  included) within the smallest leaf of the ensemble that holds i, at most n_neighbours and
  none further than radius x the distance d_1 from i to its nearest other member: one style
  (with few letters, the nth nearest is already another way of writing it: an 'x' begun with
  the other diagonal, whose blend is no letter);
- its centre: the mean of the anchor_size members of N_a nearest to i (1 = the member itself;
  larger sizes keep one person's letter out of a snapshot where a close neighbour exists);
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

__all__ = ["N_POINTS", "STROKE_DIM", "Anchors", "smallest_leaves", "find_anchors"]

N_POINTS = 100
STROKE_DIM = 2 * N_POINTS


@dataclass(frozen=True)
class Anchors:
    """A anchors of one stroke count S: centres (A, 200 S), factors (A, 200 S, r) zero-padded,
    member (A,) index of each anchor's training letter, duration mean and sd (A, S), scale
    (A,) mm per normalized unit, and weight (A,): how often synthesis starts from each anchor
    relative to the others (None: all alike; set by the legibility guard, quill.guard)."""

    member: np.ndarray
    centre: np.ndarray
    factor: np.ndarray
    duration_mean: np.ndarray
    duration_sd: np.ndarray
    scale: np.ndarray
    weight: np.ndarray | None = None

    @property
    def n_strokes(self) -> int:
        return self.centre.shape[1] // STROKE_DIM

    def stroke(self, j: int) -> tuple[np.ndarray, np.ndarray]:
        """(centres (A, 200), factors (A, 200, r)) of stroke j."""
        blk = slice(STROKE_DIM * j, STROKE_DIM * (j + 1))
        return self.centre[:, blk], self.factor[:, blk]

    def point_covariances(self, j: int) -> np.ndarray:
        """(A, 100, 2, 2) marginal x-y covariance of stroke j at each grid point."""
        return self._point_covariances[j]

    @cached_property
    def _point_covariances(self) -> list[np.ndarray]:
        F = self.factor.reshape(len(self.member), self.n_strokes, 2, N_POINTS, -1)
        return list(np.einsum("ksanr,ksbnr->sknab", F, F))

    def arrays(self) -> dict[str, np.ndarray]:
        return {
            "anchor_member": self.member,
            "anchor_centre": self.centre,
            "anchor_factor": self.factor,
            "anchor_duration_mean": self.duration_mean,
            "anchor_duration_sd": self.duration_sd,
            "anchor_scale": self.scale,
            **({} if self.weight is None else {"anchor_weight": self.weight}),
        }

    @classmethod
    def from_arrays(cls, a: dict[str, np.ndarray]) -> Anchors:
        out = cls(
            a["anchor_member"].astype(int),
            a["anchor_centre"],
            a["anchor_factor"],
            a["anchor_duration_mean"],
            a["anchor_duration_sd"],
            a["anchor_scale"],
            a.get("anchor_weight"),
        )
        A, d = out.centre.shape
        S = d // STROKE_DIM
        if (
            d % STROKE_DIM
            or out.factor.shape[:2] != (A, d)
            or out.member.shape != (A,)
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
        within = dist[rank] <= radius * dist[rank[min(1, len(rank) - 1)]] + 1e-12
        order = pool[rank[within]]
        near = order[:n_neighbours]
        centre[a] = X[order[:anchor_size]].mean(axis=0)
        if len(near) > 1:
            Z = X[near]
            factor[a, :, : len(near) - 1] = _span_factor(Z)
        d_mean[a] = durations[order[:anchor_size]].mean(axis=0)
        d_sd[a] = durations[near].std(axis=0)
        scale[a] = scales[order[:anchor_size]].mean()
    return Anchors(members, centre, factor, d_mean, d_sd, scale)


def _span_factor(Z: np.ndarray) -> np.ndarray:
    """(d, m - 1) factor F with F F^T the unbiased covariance of the m rows of Z: the data-span
    factor (Z - mean)^T / sqrt(m - 1) turned into its m - 1 independent directions."""
    C = (Z - Z.mean(axis=0)).T / np.sqrt(len(Z) - 1)
    U, s, _ = np.linalg.svd(C, full_matrices=False)
    return U[:, : len(Z) - 1] * s[: len(Z) - 1]

"""Named, controllable deformities on sigma-lognormal parameters (algorithms.md §4.4).

Every kind takes an `amount` (0 = natural) and an optional `target` (a component index for the
component kinds, a stroke index for `placement`). Mappings, on p = (D, t0, mu, sigma, ths, the)
and stroke starts (x0, y0), in normalized units:

  proportion  D_c *= 2**a                        one component too long (a > 0) or short (a < 0)
  alignment   ths_c, the_c += a * 45 deg         one component rotated (misaligned part)
  slant       ths, the += -a * 30 deg for all,   the whole letter leans right (a > 0), a rigid
              starts rotated about their centroid rotation of every stroke and of their layout
  curvature   dtheta *= 2**(1.5 a) about the     too curly (a > 0) or too straight (a < 0)
              midpoint of (ths, the), all comps
  continuity  t0_j += a * 0.12 * rank_j,         halting, jerky motion: speed drops between
              sigma *= 1 - 0.4 a                 successive components (rank_j by the time of
                                                 their speed peaks, t0 + exp(mu - sigma^2))

  placement   start of stroke target (default    strokes that do not meet: shifted by
              last) += a * 0.35 along others'    a * 0.35 letter units
              centroid -> its centroid
  size        D *= 2**a, starts scaled about     the letter too large or small
              their centroid by 2**a

  order       strokes written in another order   the child's wrong stroke order: with no
              (a >= 0.5; none below)             target the strokes go last to first, with a
                                                 target that stroke is written first
  direction   strokes traced backwards           the child's wrong direction: every stroke
              (a >= 0.5; none below)             (no target) or stroke `target` only

D stays > 0 and sigma > 0 for any amount (multiplicative maps, sigma factor >= 0.6). Amounts
are in [0, 1]; kinds with two directions (proportion, curvature, size) also take [-1, 0).
Deformities compose in the order of KINDS. `order` and `direction` (DISCRETE_KINDS) act on
the finished strokes (their points and covariances, after the style map), so a letter keeps
its shape and only the way the pen goes changes; a reversed stroke has no lognormal parameters
left (its speed profile runs backwards), and a one-stroke letter has no other order.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from dataclasses import dataclass

import numpy as np

from quill.messages.synth import DEFORMITY_KINDS as KINDS
from quill.messages.synth import DISCRETE_KINDS, check_deformity

__all__ = [
    "SLANT_MAX",
    "ALIGN_MAX",
    "CONTINUITY_DELAY",
    "PLACEMENT_MAX",
    "Deformity",
    "LetterDeformity",
    "parse",
    "normalize",
    "apply_component",
    "extra_time",
    "linear_map",
    "apply_letter",
    "apply_placement",
    "rearrangement",
    "applied",
    "COMPONENT_KINDS",
    "DISCRETE_KINDS",
    "DISCRETE_AT",
]

DISCRETE_AT = 0.5  # order and direction apply from this amount on

SLANT_MAX = np.deg2rad(30.0)
ALIGN_MAX = np.deg2rad(45.0)
CONTINUITY_DELAY = 0.12  # phase units per component rank at amount 1
PLACEMENT_MAX = 0.35  # letter units
D_COL, T0_COL, MU_COL, SIGMA_COL, THS_COL, THE_COL = range(6)


@dataclass(frozen=True)
class Deformity:
    kind: str
    amount: float
    target: int | None = None

    def __post_init__(self) -> None:
        check_deformity(self.kind, self.amount, self.target)


@dataclass(frozen=True)
class LetterDeformity:
    """A deformity of one letter of a word (`index` from 0), or of every letter (None)."""

    deformity: Deformity
    index: int | None = None


def parse(text: str) -> Deformity:
    """'slant=0.6', 'slant:0.6' or 'proportion=0.5@1' (target 1) -> Deformity."""
    sep = "=" if "=" in text else ":"
    kind, _, rest = text.partition(sep)
    value, _, target = rest.partition("@")
    try:
        amount = float(value)
        tgt = int(target) if target else None
    except ValueError:
        raise ValueError(f"bad deformity {text!r}; write KIND=AMOUNT, e.g. slant=0.6") from None
    return Deformity(kind.strip(), amount, tgt)


def normalize(deform: Mapping[str, float] | Iterable[Deformity | str] | None) -> list[Deformity]:
    """Accept {'slant': 0.6}, ['slant=0.6'] or Deformity objects; drop zero amounts."""
    if not deform:
        return []
    if isinstance(deform, Mapping):
        items = [Deformity(k, float(v)) for k, v in deform.items()]
    else:
        items = [d if isinstance(d, Deformity) else parse(d) for d in deform]
    return sorted((d for d in items if d.amount != 0.0), key=lambda d: KINDS.index(d.kind))


def _target_component(params: np.ndarray, target: int | None) -> np.ndarray:
    """(B,) component index: the given one (clipped to each sample's K) or the longest."""
    valid = params[..., D_COL] > 0
    if target is None:
        return np.argmax(params[..., D_COL], axis=-1)
    last = np.maximum(valid.sum(-1) - 1, 0)
    return np.minimum(target, last)


def apply_component(params: np.ndarray, d: Deformity) -> np.ndarray:
    """One component-level deformity on a (B, K, 6) batch (padded rows D = 0 untouched)."""
    p = params.copy()
    valid = p[..., D_COL] > 0
    b = np.arange(len(p))
    a = d.amount
    if d.kind == "proportion":
        c = _target_component(p, d.target)
        p[b, c, D_COL] *= 2.0**a
    elif d.kind == "alignment":
        c = _target_component(p, d.target)
        p[b, c, THS_COL] += a * ALIGN_MAX
        p[b, c, THE_COL] += a * ALIGN_MAX
    elif d.kind == "curvature":
        mid = 0.5 * (p[..., THS_COL] + p[..., THE_COL])
        half = 0.5 * (p[..., THE_COL] - p[..., THS_COL]) * 2.0 ** (1.5 * a)
        sel = valid if d.target is None else valid & (np.arange(p.shape[1]) == d.target)
        p[..., THS_COL] = np.where(sel, mid - half, p[..., THS_COL])
        p[..., THE_COL] = np.where(sel, mid + half, p[..., THE_COL])
    elif d.kind == "continuity":
        peak = p[..., T0_COL] + np.exp(p[..., MU_COL] - p[..., SIGMA_COL] ** 2)
        order = np.argsort(np.where(valid, peak, np.inf), axis=-1)

        rank = np.argsort(order, axis=-1)
        p[..., T0_COL] += np.where(valid, a * CONTINUITY_DELAY * rank, 0.0)
        p[..., SIGMA_COL] *= np.where(valid, 1.0 - 0.4 * a, 1.0)
    return p


def extra_time(specs: list[Deformity], k_max: int) -> float:
    """Phase time to add to the grid so delayed components finish (continuity)."""
    return sum(
        CONTINUITY_DELAY * d.amount * max(k_max - 1, 0) for d in specs if d.kind == "continuity"
    )


def linear_map(d: Deformity) -> np.ndarray:
    """M (2, 2) on column vectors: slant rotates by -amount SLANT_MAX, size scales by 2**a."""
    if d.kind == "slant":
        c, s = np.cos(-d.amount * SLANT_MAX), np.sin(-d.amount * SLANT_MAX)
        return np.array([[c, -s], [s, c]])
    if d.kind == "size":
        return 2.0**d.amount * np.eye(2)
    raise ValueError(f"{d.kind} has no linear map (only slant and size)")


def apply_letter(params: list[np.ndarray], starts: list[np.ndarray], d: Deformity) -> None:
    """One letter-level deformity in place on per-stroke (B, K, 6) params and (B, 2) starts.

    Starts move by `linear_map(d)` about their centroid; components turn or grow with it."""
    centre = np.mean(starts, axis=0)  # (B, 2) centroid of the stroke starts
    M = linear_map(d)
    for p, s in zip(params, starts, strict=True):
        if d.kind == "slant":
            angle = -d.amount * SLANT_MAX
            p[..., THS_COL] += np.where(p[..., D_COL] > 0, angle, 0.0)
            p[..., THE_COL] += np.where(p[..., D_COL] > 0, angle, 0.0)
        else:
            p[..., D_COL] *= 2.0**d.amount
        s[:] = centre + (s - centre) @ M.T


def apply_placement(points: list[np.ndarray], d: Deformity) -> None:
    """Shift stroke `target` (default last) of (B, N, 2) point sets away from the others.

    The shift is a translation of the stroke's start (x0, y0) by amount * PLACEMENT_MAX along
    the direction from the other strokes' centroid to this stroke's centroid.
    """
    if len(points) < 2:
        return  # one stroke: nothing to misplace
    j = len(points) - 1 if d.target is None else min(d.target, len(points) - 1)
    others = np.mean([p.mean(axis=1) for i, p in enumerate(points) if i != j], axis=0)
    away = points[j].mean(axis=1) - others
    norm = np.linalg.norm(away, axis=-1, keepdims=True)
    away = np.where(norm > 1e-9, away / np.maximum(norm, 1e-9), [0.0, 1.0])
    points[j] += d.amount * PLACEMENT_MAX * away[:, None, :]


def rearrangement(specs: list[Deformity], S: int) -> tuple[list[int], list[bool]] | None:
    """(order, reversed) the `order` and `direction` deformities ask of S strokes: the i-th
    stroke written is natural stroke order[i], traced backwards where reversed[i]; None
    when they change nothing (amounts below DISCRETE_AT, or one stroke and no direction)."""
    order, flips = list(range(S)), [False] * S
    for d in specs:
        if d.kind not in DISCRETE_KINDS or d.amount < DISCRETE_AT:
            continue
        if d.kind == "order" and S > 1:
            if d.target is None:
                order = order[::-1]
            else:
                j = min(d.target, S - 1)
                order = [j] + [i for i in order if i != j]
        elif d.kind == "direction":
            flips = [d.target is None or i == min(d.target, S - 1) for i in range(S)]
    if order == list(range(S)) and not any(flips):
        return None
    return order, [flips[j] for j in order]


def applied(kind: str, amount: float) -> float:
    """How much of `kind` a letter gets at `amount`: the amount itself, except for the
    DISCRETE_KINDS, which are a switch (1 from DISCRETE_AT on, else 0; see `rearrangement`)."""
    if kind in DISCRETE_KINDS:
        return float(amount >= DISCRETE_AT)
    return float(amount)


COMPONENT_KINDS = {"proportion", "alignment", "curvature", "continuity"}

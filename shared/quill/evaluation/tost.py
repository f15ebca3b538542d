"""Equivalence to chance: binomial intervals and the paper's two one-sided tests (TOST).

The paper (Yin et al. 2016, Sec. 5) takes chance c = 0.2 in a 5-choice test and the margin
delta = sqrt(c (1 - c) / 20) ~= 0.089, the standard deviation of one participant's accuracy over
20 items under chance. Accuracy is equivalent to chance when both one-sided nulls
(accuracy <= c - delta, accuracy >= c + delta) are rejected.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

from scipy import stats

__all__ = [
    "CHANCE_5AFC",
    "PAPER_ITEMS",
    "paper_delta",
    "wilson_interval",
    "clopper_pearson",
    "Tost",
    "tost_t",
    "tost_binomial",
]

CHANCE_5AFC = 0.2
PAPER_ITEMS = 20


def paper_delta(chance: float = CHANCE_5AFC, n_items: int = PAPER_ITEMS) -> float:
    """delta = sqrt(c (1 - c) / n_items): the paper's equivalence margin (0.0894 for c = 0.2)."""
    return math.sqrt(chance * (1.0 - chance) / n_items)


def wilson_interval(k: int, n: int, alpha: float = 0.05) -> tuple[float, float]:
    """Wilson score interval for a binomial proportion k / n at level 1 - alpha."""
    if n <= 0:
        return (0.0, 1.0)
    z = float(stats.norm.ppf(1 - alpha / 2))
    p = k / n
    centre = (p + z * z / (2 * n)) / (1 + z * z / n)
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / (1 + z * z / n)
    return (max(0.0, centre - half), min(1.0, centre + half))


def clopper_pearson(k: int, n: int, alpha: float = 0.05) -> tuple[float, float]:
    """Exact (Clopper-Pearson) binomial interval at level 1 - alpha."""
    if n <= 0:
        return (0.0, 1.0)
    lo = 0.0 if k == 0 else float(stats.beta.ppf(alpha / 2, k, n - k + 1))
    hi = 1.0 if k == n else float(stats.beta.ppf(1 - alpha / 2, k + 1, n - k))
    return (lo, hi)


@dataclass(frozen=True)
class Tost:
    """Two one-sided tests of |accuracy - chance| < delta.

    `stat_lower` tests H0: acc <= c - delta, `stat_upper` H0: acc >= c + delta; `equivalent`
    when both p-values are below alpha.
    """

    estimate: float
    chance: float
    delta: float
    stat_lower: float
    stat_upper: float
    p_lower: float
    p_upper: float
    alpha: float
    method: str
    df: int | None = None

    @property
    def p_value(self) -> float:
        return max(self.p_lower, self.p_upper)

    @property
    def equivalent(self) -> bool:
        return self.p_value < self.alpha

    def to_dict(self) -> dict:
        return {**asdict(self), "p_value": self.p_value, "equivalent": self.equivalent}


def tost_t(
    mean: float,
    sd: float,
    n: int,
    chance: float = CHANCE_5AFC,
    delta: float | None = None,
    alpha: float = 0.05,
) -> Tost:
    """The paper's t-based TOST on per-participant accuracies (mean, sd over n participants).

    t_lower = (mean - (c - delta)) / (sd / sqrt n), t_upper = ((c + delta) - mean) / (sd / sqrt n),
    each one-sided with n - 1 degrees of freedom.
    """
    delta = paper_delta(chance) if delta is None else delta
    se = sd / math.sqrt(n) if sd > 0 else 1e-12
    t_lo = (mean - (chance - delta)) / se
    t_hi = ((chance + delta) - mean) / se
    df = n - 1
    return Tost(
        mean,
        chance,
        delta,
        t_lo,
        t_hi,
        float(stats.t.sf(t_lo, df)),
        float(stats.t.sf(t_hi, df)),
        alpha,
        "t",
        df,
    )


def tost_binomial(
    k: int, n: int, chance: float = CHANCE_5AFC, delta: float | None = None, alpha: float = 0.05
) -> Tost:
    """Exact binomial TOST on pooled trials: p_lower = P(X >= k | c - delta), p_upper =
    P(X <= k | c + delta); the statistics are the matching z-scores."""
    delta = paper_delta(chance) if delta is None else delta
    lo, hi = max(chance - delta, 1e-12), min(chance + delta, 1 - 1e-12)
    p_lo = float(stats.binom.sf(k - 1, n, lo))
    p_hi = float(stats.binom.cdf(k, n, hi))
    est = k / n if n else float("nan")
    z_lo = (k - n * lo) / math.sqrt(n * lo * (1 - lo)) if n else float("nan")
    z_hi = (n * hi - k) / math.sqrt(n * hi * (1 - hi)) if n else float("nan")
    return Tost(est, chance, delta, z_lo, z_hi, p_lo, p_hi, alpha, "binomial")

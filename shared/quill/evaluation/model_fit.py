"""Model fit: held-out cost (Eq. 4 negative log-likelihood) of the ensemble against baselines.

Each estimator is a `CharacterModel` fitted on the training writers of a character and scored
on the held-out writers' instances whose stroke count it has seen; lower is better.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np

from quill.character_model import CharacterModel, make_estimator
from quill.preprocessing import Prepared

__all__ = ["BASELINES", "BASELINE_PARAMS", "heldout_nll", "compare_estimators", "summarize"]

BASELINES = ("single", "gmm")
BASELINE_PARAMS = {"gmm": {"max_components": 4}}


def heldout_nll(model: CharacterModel, test: Sequence[Prepared]) -> float | None:
    """Mean -log p of the test instances with a known stroke count (None if there are none)."""
    known = set(model.stroke_counts_.tolist())
    items = [p for p in test if p.n_strokes in known]
    return float(-model.score_samples(items).mean()) if items else None


def compare_estimators(
    train: Sequence[Prepared],
    test: Sequence[Prepared],
    ensemble: CharacterModel,
    baselines: Sequence[str] = BASELINES,
    random_state: int | None = 0,
) -> dict[str, float] | None:
    """Held-out NLL of the fitted ensemble and of each baseline fitted on `train`."""
    out = {"ensemble": heldout_nll(ensemble, test)}
    if out["ensemble"] is None:
        return None
    for kind in baselines:
        estimator = make_estimator(kind, BASELINE_PARAMS.get(kind))
        try:
            model = CharacterModel(estimator, random_state=random_state).fit(train)
        except ValueError:
            return None
        out[kind] = heldout_nll(model, test)
    return out if all(v is not None for v in out.values()) else None


def summarize(per_char: Mapping[str, Mapping[str, float]]) -> dict[str, float]:
    """Median NLL per estimator and the share of characters where the ensemble is lower."""
    if not per_char:
        return {}
    kinds = list(next(iter(per_char.values())))
    out = {f"nll_median_{k}": float(np.median([v[k] for v in per_char.values()])) for k in kinds}
    for k in kinds:
        if k != "ensemble":
            beats = [v["ensemble"] < v[k] for v in per_char.values()]
            out[f"ensemble_beats_{k}_share"] = float(np.mean(beats))
    out["n_chars"] = len(per_char)
    return out

"""Letters for the controller benchmark: synthesized by quill's learned models, 40 mm high.

Models are trained on the given data (UJI v1 by default) without the lognormal stage (position
space is enough here), and every letter carries the learned per-point covariance that the
learned-stiffness mode turns into stiffness.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from quill.datasets import load_paths
from quill.messages.trajectory import Trajectory
from quill.preprocessing import prepare_all
from quill.synthesis import synthesize
from quill.training import by_char, train_prepared


def bench_letters(
    data_root: str | Path, count: int = 20, height_mm: float = 40.0, seed: int = 0
) -> list[Trajectory]:
    """`count` synthesized letters (a-z, A-Z), one per randomly drawn character, reproducibly."""
    samples = [s for s in load_paths([data_root]).samples if s.char.isalpha()]
    if not samples:
        raise FileNotFoundError(f"no letters in the data under {data_root}")
    rng = np.random.default_rng(seed)
    chars = sorted({s.char for s in samples})
    pick = [chars[i] for i in rng.choice(len(chars), size=min(count, len(chars)), replace=False)]
    groups = by_char(prepare_all([s for s in samples if s.char in pick])[0])
    models = train_prepared(groups, {"n_estimators": 10}, progress=False).models
    return [
        synthesize(models[c], 1, int(rng.integers(1 << 31)), height_mm=height_mm)[0]
        for c in pick
        if c in models
    ]

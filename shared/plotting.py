"""Pictures of letters (matplotlib, Agg): grids of trajectories, real beside synthesized."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from shared.messages.trajectory import Trajectory  # noqa: E402
from shared.samples import Sample  # noqa: E402

INK = "#1b2a49"


def _draw_strokes(ax, strokes: Sequence[np.ndarray], color: str = INK, lw: float = 1.8) -> None:
    for xy in strokes:
        ax.plot(xy[:, 0], xy[:, 1], color=color, lw=lw, solid_capstyle="round")
        ax.plot(xy[0, 0], xy[0, 1], "o", color=color, ms=2.5, alpha=0.6)
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xticks([])
    ax.set_yticks([])
    for s in ax.spines.values():
        s.set_visible(False)


def trajectory_xy(traj: Trajectory) -> list[np.ndarray]:
    return [np.column_stack([s.x, s.y]) for s in traj.strokes]


def sample_xy(sample: Sample) -> list[np.ndarray]:
    return [s.xy for s in sample.strokes]


def grid(
    rows: Sequence[tuple[str, Sequence[list[np.ndarray]]]],
    path: Path,
    title: str | None = None,
    colors: Sequence[str] | None = None,
) -> Path:
    """One row per (label, list of characters); each character a list of (n, 2) strokes."""
    n_cols = max(len(items) for _, items in rows)
    fig, axes = plt.subplots(
        len(rows), n_cols, figsize=(1.3 * n_cols + 0.8, 1.4 * len(rows)), squeeze=False
    )
    for r, (label, items) in enumerate(rows):
        for c in range(n_cols):
            ax = axes[r, c]
            if c < len(items):
                _draw_strokes(ax, items[c], color=(colors[r] if colors else INK))
            else:
                ax.axis("off")
        axes[r, 0].set_ylabel(label, rotation=0, ha="right", va="center", fontsize=9)
    if title:
        fig.suptitle(title, fontsize=11)
    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110, format=path.suffix.lstrip(".") or "png")
    plt.close(fig)
    return path

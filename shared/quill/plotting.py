"""Pictures of letters (matplotlib, Agg): grids of trajectories, real beside synthesized."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from quill.messages.trajectory import Trajectory  # noqa: E402
from quill.samples import Sample  # noqa: E402

__all__ = ["INK", "trajectory_xy", "sample_xy", "grid", "speed_overlay"]

INK = "#1b2a49"


def _draw_strokes(ax, strokes: Sequence[np.ndarray], color: str = INK, lw: float = 1.8) -> None:
    for xy in strokes:
        ax.plot(xy[:, 0], xy[:, 1], color=color, lw=lw, solid_capstyle="round")
        ax.plot(xy[0, 0], xy[0, 1], "o", color=color, ms=2.5, alpha=0.6)
    ax.set_aspect("equal", adjustable="box")
    ax.set_xticks([])
    ax.set_yticks([])
    for s in ax.spines.values():
        s.set_visible(False)


def trajectory_xy(traj: Trajectory) -> list[np.ndarray]:
    return [np.column_stack([s.x, s.y]) for s in traj.strokes]


def sample_xy(sample: Sample) -> list[np.ndarray]:
    return [s.xy for s in sample.strokes]


def _row_half_width(items: Sequence[list[np.ndarray]]) -> float:
    """Half the largest extent in a row, so every cell of a row shares one scale."""
    spans = [np.ptp(np.concatenate(strokes), axis=0).max() for strokes in items]
    return 0.55 * max(spans + [1e-6])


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
        half = _row_half_width(items)
        for c in range(n_cols):
            ax = axes[r, c]
            if c < len(items):
                _draw_strokes(ax, items[c], color=(colors[r] if colors else INK))
                pts = np.concatenate(items[c])
                centre = 0.5 * (pts.min(axis=0) + pts.max(axis=0))
                ax.set_xlim(centre[0] - half, centre[0] + half)
                ax.set_ylim(centre[1] - half, centre[1] + half)
            else:
                ax.axis("off")
        axes[r, 0].set_ylabel(label, rotation=0, ha="right", va="center", fontsize=9)
    if title:
        fig.suptitle(title, fontsize=11)
    fig.tight_layout()
    return _save(fig, path)


def speed_overlay(
    letters: Sequence[tuple[list[np.ndarray], list[np.ndarray | None], np.ndarray]],
    path: Path,
    title: str | None = None,
) -> Path:
    """Per letter: the trace (top) and its speed profile with each lognormal component (bottom).

    letters: (strokes (N, 2) normalized, params (K, 6) phase-domain or None, durations (S,)).
    """
    from quill import lognormal as lgn

    fig, axes = plt.subplots(
        2,
        len(letters),
        figsize=(2.6 * len(letters), 4.2),
        squeeze=False,
        gridspec_kw={"height_ratios": [3, 2]},
    )
    for c, (strokes, params, durs) in enumerate(letters):
        _draw_strokes(axes[0, c], strokes)
        ax, t_off = axes[1, c], 0.0
        for xy, p, T in zip(strokes, params, durs, strict=True):
            z = np.linspace(0.0, 1.0, len(xy)) * (len(xy) - 1) * 0.01
            t = t_off + z * T / max(z[-1], 1e-9)
            v = np.linalg.norm(np.gradient(xy, t, axis=0), axis=1)
            ax.plot(t, v, color=INK, lw=1.6)
            if p is not None:
                comps = lgn.speed(p, z) * z[-1] / T  # phase units -> per second
                for k in range(len(p)):
                    ax.plot(t, comps[k], lw=0.9, ls="--", alpha=0.8)
            t_off = t[-1] + 0.1
        ax.set_xlabel("t (s)", fontsize=8)
        ax.set_ylabel("speed (units/s)", fontsize=8)
        ax.tick_params(labelsize=7)
    if title:
        fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    return _save(fig, path)


def _save(fig, path: Path) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110, format=path.suffix.lstrip(".") or "png")
    plt.close(fig)
    return path

"""Pictures of a write: ink vs command, contact force, stiffness ellipses.

Figures are built with `matplotlib.figure.Figure` (Agg canvas, no pyplot state), so this works
headless and from threads.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from matplotlib.figure import Figure
from matplotlib.patches import Ellipse

from quill_services.controller.stiffness import eigen_axes
from quill_services.controller.writer import WriteOutcome


def _title(out: WriteOutcome, what: str) -> str:
    status = "ok" if out.ok else f"fault: {out.fault}"
    return f"{what} — {out.char!r} with {out.stiffness} stiffness ({status})"


def ink_figure(out: WriteOutcome) -> Figure:
    """Commanded pen-down path (blue) under the ink (black), paper mm."""
    fig = Figure(figsize=(5, 5))
    ax = fig.subplots()
    if out.plan is not None:
        for i, c in enumerate(out.plan.commanded_strokes_mm()):
            ax.plot(
                c[:, 0],
                c[:, 1],
                color="tab:blue",
                lw=3,
                alpha=0.35,
                label="commanded" if i == 0 else None,
            )
    for i, s in enumerate(out.ink_strokes_mm):
        ax.plot(s[:, 0], s[:, 1], color="black", lw=1.0, label="ink" if i == 0 else None)
    m = out.metrics
    if m.ink_rms_mm is not None:
        ax.text(
            0.02,
            0.02,
            f"ink RMS {m.ink_rms_mm:.3f} mm, max {m.ink_max_mm:.3f} mm",
            transform=ax.transAxes,
            fontsize=8,
        )
    ax.set_aspect("equal")
    ax.set_xlabel("x on paper (mm)")
    ax.set_ylabel("y on paper (mm)")
    ax.set_title(_title(out, "ink"), fontsize=9)
    ax.legend(loc="upper right", fontsize=8)
    fig.tight_layout()
    return fig


def force_figure(out: WriteOutcome) -> Figure:
    """Normal contact force over time, the target and its ±25 % band, writing periods shaded."""
    fig = Figure(figsize=(8, 3))
    ax = fig.subplots()
    if out.sim is not None:
        log, target = out.sim.log, out.target_force_n
        ax.fill_between(
            log.t,
            0,
            1,
            where=log.force_on,
            transform=ax.get_xaxis_transform(),
            color="tab:green",
            alpha=0.1,
            label="force regulated",
        )
        ax.axhspan(
            0.75 * target, 1.25 * target, color="tab:orange", alpha=0.2, label="target ±25 %"
        )
        ax.axhline(target, color="tab:orange", lw=1)
        ax.plot(log.t, log.force, color="black", lw=0.8, label="contact force")
        if out.sim.fault_t is not None:
            ax.axvline(out.sim.fault_t, color="red", ls="--", label=f"fault {out.fault}")
    ax.set_xlabel("time (s)")
    ax.set_ylabel("normal force (N)")
    ax.set_title(_title(out, "pen force"), fontsize=9)
    ax.legend(loc="upper right", fontsize=7)
    fig.tight_layout()
    return fig


def stiffness_figure(out: WriteOutcome, n_ellipses: int = 40) -> Figure:
    """Stiffness ellipses evenly spaced along the commanded path: semi-axes ∝ eig(K_t)."""
    fig = Figure(figsize=(5, 5))
    ax = fig.subplots()
    plan = out.plan
    if plan is not None:
        sel = np.flatnonzero(plan.force_on & (plan.stroke >= 0))
        xy = plan.pos[:, :2] * 1e3
        for c in plan.commanded_strokes_mm():
            ax.plot(c[:, 0], c[:, 1], color="0.6", lw=1)
        if len(sel):
            arc = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(xy[sel], axis=0).T))])
            marks = np.linspace(0.0, arc[-1], min(n_ellipses, len(sel)))
            pick = sel[np.unique(np.searchsorted(arc, marks).clip(0, len(sel) - 1))]
            l1, l2, ang = eigen_axes(plan.stiffness[pick])
            span = float(np.ptp(xy[sel], axis=0).max()) or 1.0
            unit = 0.06 * span / max(float(l1.max()), 1e-9)  # mm per N/m
            for j, i in enumerate(pick):
                ax.add_patch(
                    Ellipse(
                        xy[i],
                        2 * unit * l1[j],
                        2 * unit * l2[j],
                        angle=np.degrees(ang[j]),
                        fill=False,
                        color="tab:red",
                        lw=0.8,
                    )
                )
            ax.text(
                0.02,
                0.02,
                f"k from {l2.min():.0f} to {l1.max():.0f} N/m",
                transform=ax.transAxes,
                fontsize=8,
            )
    ax.set_aspect("equal")
    ax.set_xlabel("x on paper (mm)")
    ax.set_ylabel("y on paper (mm)")
    ax.set_title(_title(out, "stiffness"), fontsize=9)
    fig.tight_layout()
    return fig


def save_plots(out: WriteOutcome, out_dir: str | Path, stem: str = "write") -> list[Path]:
    """Write <stem>_ink.png, <stem>_force.png, <stem>_stiffness.png; return the paths."""
    d = Path(out_dir)
    d.mkdir(parents=True, exist_ok=True)
    paths = []
    for name, make in (
        ("ink", ink_figure),
        ("force", force_figure),
        ("stiffness", stiffness_figure),
    ):
        fig = make(out)
        path = d / f"{stem}_{name}.png"
        fig.savefig(path, dpi=120)
        paths.append(path)
    return paths

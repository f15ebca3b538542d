"""`quill bench controller`: 20 letters 40 mm high written with learned and fixed stiffness.

Letters come from `letters.bench_letters` (synthesized by the learned models, with their
learned covariance), placed on a 4 x 2 grid over the sheet. Per
stiffness mode (extra key "mode"): real-time factor and time per 1 ms step, on the wall clock
(`rtf`, `step_us`) and on this process's CPU time (`rtf_cpu`, `step_us_cpu`, which a busy
machine disturbs less),
ink-to-command RMS (pooled over all ink points) and max, share of regulated pen-down time with
the force within ±25 % of the target (pooled), ink laid while the pen should be up (total),
torque-limit violations (total). The learned/fixed ratio of the ink RMS is the in-run baseline.
"""

from __future__ import annotations

import argparse
import os
import platform
from collections.abc import Iterator
from pathlib import Path

import numpy as np

from services.controller.letters import bench_letters
from services.controller.writer import WriteOutcome, Writer
from shared.bench.common import row
from shared.messages.controller import Placement
from shared.messages.trajectory import Trajectory

HEIGHT_MM = 40.0
GRID_X = (12.0, 62.0, 112.0, 162.0)
GRID_Y = (88.0, 18.0)


def uji_v1_root(paths: list[str] | None) -> Path:
    """The folder holding UJIpenchars-w* files, from --data, QUILL_DATA or ../shared/data."""
    candidates = [Path(p) for p in (paths or [])]
    if not candidates and os.environ.get("QUILL_DATA"):
        candidates = [Path(p) for p in os.environ["QUILL_DATA"].split(os.pathsep) if p]
    if not candidates:
        candidates = [Path(__file__).resolve().parents[3] / "shared" / "data"]
    for base in candidates:
        for folder in (base, base / "uji-v1"):
            if folder.is_dir() and any(folder.glob("UJIpenchars-w*")):
                return folder
    raise FileNotFoundError(
        f"no UJI v1 files (UJIpenchars-w*) under {', '.join(map(str, candidates))}; "
        "pass --data ../shared/data or set QUILL_DATA"
    )


def placement_for(traj: Trajectory, slot: int, sheet_w: float = 210.0) -> Placement:
    """Grid slot `slot` (4 x 2), pulled left if the letter would run off the sheet."""
    width = max(float(np.ptp(np.concatenate([s.x for s in traj.strokes]))), 0.0)
    x = min(GRID_X[slot % 4], sheet_w - 4.0 - width)
    return Placement(x_mm=max(x, 4.0), y_mm=GRID_Y[(slot // 4) % 2])


def _pooled(outs: list[WriteOutcome]) -> dict[str, float]:
    """Pool the per-letter figures of one mode (see the module docstring)."""
    ink_n, ink_sq, band_n, band_in = 0, 0.0, 0, 0.0
    wall = cpu = sim_t = 0.0
    steps = 0
    for o in outs:
        if o.sim is None:
            continue
        m = o.metrics
        n = len(o.sim.ink.points_mm())
        if m["ink_rms_mm"] is not None:
            ink_n += n
            ink_sq += n * m["ink_rms_mm"] ** 2
        k = int(o.sim.log.force_on.sum())
        if m["force_in_band_share"] is not None:
            band_n += k
            band_in += k * m["force_in_band_share"]
        wall, cpu, sim_t = wall + o.sim.wall_s, cpu + o.sim.cpu_s, sim_t + m["duration_s"]
        steps += o.sim.steps
    ran = [o for o in outs if o.sim is not None]
    return {
        "rtf": sim_t / wall if wall else 0.0,
        "rtf_cpu": sim_t / cpu if cpu else 0.0,
        "step_us": wall / max(steps, 1) * 1e6,
        "step_us_cpu": cpu / max(steps, 1) * 1e6,
        "ink_rms_mm": float(np.sqrt(ink_sq / ink_n)) if ink_n else float("nan"),
        "ink_max_mm": max((o.metrics["ink_max_mm"] or 0.0) for o in ran) if ran else float("nan"),
        "force_in_band_share": band_in / band_n if band_n else float("nan"),
        "ink_between_strokes_mm": sum(o.metrics["ink_between_strokes_mm"] for o in ran),
        "torque_violations": sum(o.metrics["torque_violations"] for o in ran),
        "torque_saturated_steps": sum(o.metrics["torque_saturated_steps"] for o in ran),
        "ink_coverage_share": float(np.mean([o.metrics["ink_coverage_share"] for o in ran]))
        if ran
        else float("nan"),
        "faults": sum(o.fault is not None for o in outs),
        "sim_s": sim_t,
    }


UNITS = {
    "rtf": "x",
    "rtf_cpu": "x",
    "step_us": "us",
    "step_us_cpu": "us",
    "ink_rms_mm": "mm",
    "ink_max_mm": "mm",
    "force_in_band_share": "",
    "ink_between_strokes_mm": "mm",
    "torque_violations": "",
    "torque_saturated_steps": "",
    "ink_coverage_share": "",
    "faults": "",
    "sim_s": "s",
}


def run(args: argparse.Namespace) -> Iterator[dict]:
    """Yield one row per metric and mode (and the learned/fixed ink RMS ratio)."""
    quick = bool(getattr(args, "quick", False))
    letters = bench_letters(
        uji_v1_root(getattr(args, "data", None)), 5 if quick else 20, height_mm=HEIGHT_MM
    )
    writer = Writer()
    info = {
        "n": len(letters),
        "height_mm": HEIGHT_MM,
        "letters": "".join(t.char for t in letters),
        "machine": platform.machine(),
    }
    pooled: dict[str, dict[str, float]] = {}
    for mode in ("learned", "fixed"):
        outs = [writer.write(t, placement_for(t, i), mode) for i, t in enumerate(letters)]
        pooled[mode] = p = _pooled(outs)
        extra = {
            **info,
            "mode": mode,
            "time_scale_mean": round(
                float(np.mean([o.plan.time_scale for o in outs if o.plan is not None])), 3
            ),
        }
        for metric, value in p.items():
            yield row(metric, value, UNITS[metric], **extra)
    lr, fr = pooled["learned"]["ink_rms_mm"], pooled["fixed"]["ink_rms_mm"]
    yield row("ink_rms_ratio_learned_over_fixed", lr / fr if fr else float("nan"), "", **info)

"""`quill bench controller`: 20 letters 40 mm high written with learned and fixed stiffness.

Letters come from `letters.bench_letters` (synthesized by the learned models, with their
learned covariance), placed on a 4 x 2 grid over the sheet. Per
stiffness mode (extra key "mode"): real-time factor and time per 1 ms step, on the wall clock
(`rtf`, `step_us`) and on this process's CPU time (`rtf_cpu`, `step_us_cpu`, which a busy
machine disturbs less),
ink-to-command RMS (pooled over all ink points) and max, share of regulated pen-down time with
the force within ±25 % of the target (pooled), ink laid while the pen should be up (total),
torque-limit violations (total), and the ink RMS split by part (variance_parts.py). The
learned/fixed ratio of the ink RMS is the in-run baseline.

Section "disturbed" (what learned stiffness buys, robustness.py), per letter and mode, each run
seeded by the letter's index: an ink run with the sheet's friction μ = 0.25 against the μ̂ =
0.15 the feed-forward assumes plus a 5 % paper-drag ripple below 2 Hz
(`DisturbanceParams.bench_drag`), and a push run with a 3 N, 100 ms finger push at a random
moment of a compliant part (`bench_push`). The fixed mode there uses the letter's matched
stiffness (`stiffness.matched_fixed`: the median of the learned profile's eigenvalues over the
writing samples, as applied), so both modes have the same median stiffness. Rows: ink RMS in
the stiff and in the compliant parts (pooled over ink points), the push's peak and mean finger
force and peak deviation (means over letters), the median across-path stiffness per part
(mean over letters), the share of letters where learned beats fixed, and learned/fixed ratios.
"""

from __future__ import annotations

import platform
from collections.abc import Iterator
from pathlib import Path

import numpy as np
from quill.benchmark import BenchOptions, row
from quill.datasets import default_data_paths
from quill.messages.controller import Placement
from quill.messages.trajectory import Trajectory

from quill_services.controller import robustness
from quill_services.controller.disturbance import DisturbanceParams
from quill_services.controller.letters import bench_letters
from quill_services.controller.stiffness import matched_fixed
from quill_services.controller.writer import WriteOutcome, Writer

HEIGHT_MM = 40.0
GRID_X = (12.0, 62.0, 112.0, 162.0)
GRID_Y = (88.0, 18.0)


def uji_v1_root(paths: list[str] | None) -> Path:
    """The folder holding UJIpenchars-w* files, from --data, QUILL_DATA or ../shared/data."""
    candidates = [Path(p) for p in (paths or [])] or default_data_paths()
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
        if m.ink_rms_mm is not None:
            ink_n += n
            ink_sq += n * m.ink_rms_mm**2
        k = int(o.sim.log.force_on.sum())
        if m.force_in_band_share is not None:
            band_n += k
            band_in += k * m.force_in_band_share
        wall, cpu, sim_t = wall + o.sim.wall_s, cpu + o.sim.cpu_s, sim_t + m.duration_s
        steps += o.sim.steps
    ran = [o for o in outs if o.sim is not None]
    parts = [robustness.part_ink_errors(o.plan, o.sim) for o in ran]
    return {
        "rtf": sim_t / wall if wall else 0.0,
        "rtf_cpu": sim_t / cpu if cpu else 0.0,
        "step_us": wall / max(steps, 1) * 1e6,
        "step_us_cpu": cpu / max(steps, 1) * 1e6,
        "ink_rms_mm": float(np.sqrt(ink_sq / ink_n)) if ink_n else float("nan"),
        "ink_max_mm": max((o.metrics.ink_max_mm or 0.0) for o in ran) if ran else float("nan"),
        "force_in_band_share": band_in / band_n if band_n else float("nan"),
        "ink_between_strokes_mm": sum(o.metrics.ink_between_strokes_mm for o in ran),
        "torque_violations": sum(o.metrics.torque_violations for o in ran),
        "torque_saturated_steps": sum(o.metrics.torque_saturated_steps for o in ran),
        "ink_coverage_share": float(np.mean([o.metrics.ink_coverage_share for o in ran]))
        if ran
        else float("nan"),
        "ink_rms_mm_stiff_parts": _rms([p["stiff"] for p in parts]),
        "ink_rms_mm_compliant_parts": _rms([p["compliant"] for p in parts]),
        "faults": sum(o.fault is not None for o in outs),
        "sim_s": sim_t,
    }


def _rms(groups: list[np.ndarray]) -> float:
    """RMS over all values of all groups (NaN if there are none)."""
    d = np.concatenate([np.zeros(0), *groups])
    return float(np.sqrt(np.mean(d**2))) if len(d) else float("nan")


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
    "ink_rms_mm_stiff_parts": "mm",
    "ink_rms_mm_compliant_parts": "mm",
    "ink_rms_mm_disturbed_stiff_parts": "mm",
    "ink_rms_mm_disturbed_compliant_parts": "mm",
    "ink_rms_mm_disturbed_stiff_cores": "mm",
    "ink_rms_mm_disturbed_compliant_cores": "mm",
    "push_peak_force_n": "N",
    "push_mean_force_n": "N",
    "push_peak_dev_mm": "mm",
    "k_across_stiff_parts_n_per_m": "N/m",
    "k_across_compliant_parts_n_per_m": "N/m",
    "fixed_k_n_per_m": "N/m",
    "disturbed_faults": "",
}
RATIOS = (
    "ink_rms_mm_disturbed_stiff_parts",
    "ink_rms_mm_disturbed_compliant_parts",
    "ink_rms_mm_disturbed_stiff_cores",
    "ink_rms_mm_disturbed_compliant_cores",
    "push_peak_force_n",
    "push_mean_force_n",
    "push_peak_dev_mm",
)


def run(args: BenchOptions) -> Iterator[dict]:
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
    yield from disturbed_rows(writer, letters, info)


def disturbed_rows(writer: Writer, letters: list[Trajectory], info: dict) -> Iterator[dict]:
    """The "disturbed" section (module docstring): rows per mode, then learned/fixed ratios."""
    runs = [
        compare_disturbed(writer, t, placement_for(t, i), seed=i) for i, t in enumerate(letters)
    ]
    runs = [r for r in runs if r is not None]
    extra = {**info, "section": "disturbed", "n_compared": len(runs)}
    figures = {mode: _disturbed_pool([r[mode] for r in runs]) for mode in ("learned", "fixed")}
    for mode, fig in figures.items():
        for metric, value in fig.items():
            yield row(metric, value, UNITS[metric], **extra, mode=mode)
    for metric in RATIOS:
        lv, fv = figures["learned"][metric], figures["fixed"][metric]
        yield row(
            f"{metric}_ratio_learned_over_fixed", lv / fv if fv else float("nan"), "", **extra
        )
    for part in ("stiff_parts", "compliant_parts", "stiff_cores", "compliant_cores"):
        key = f"ink_rms_mm_disturbed_{part}"
        better = [r["learned"][key] < r["fixed"][key] for r in runs if _finite(r, key)]
        yield row(f"{part}_letters_learned_better_share", np.mean(better), "", **extra)
    better = [
        r["learned"]["push_peak_force_n"] < r["fixed"]["push_peak_force_n"]
        for r in runs
        if _finite(r, "push_peak_force_n")
    ]
    yield row("push_letters_learned_lower_force_share", np.mean(better), "", **extra)


def _finite(run: dict, key: str) -> bool:
    return bool(np.isfinite(run["learned"][key]) and np.isfinite(run["fixed"][key]))


def compare_disturbed(
    writer: Writer, traj: Trajectory, placement: Placement, seed: int = 0
) -> dict[str, dict] | None:
    """Learned vs matched-fixed stiffness on one letter: ink run and push run (None: no Σ).

    Per mode: the per-part ink errors of the ink run (arrays, mm), the push response, the
    median across-path stiffness per part, the fixed K used and the faults.
    """
    if not all(s.cov is not None for s in traj.strokes):
        return None
    learned = writer.plan(traj, placement, "learned")
    if writer.check_reachable(learned):
        return None
    k_fixed = matched_fixed(learned.stiffness[learned.writing])
    fixed = writer.plan(traj, placement, "fixed", fixed_k=k_fixed)
    out: dict[str, dict] = {}
    for mode, plan in (("learned", learned), ("fixed", fixed)):
        ink = writer.run(plan, stiffness=mode, disturbance=DisturbanceParams.bench_drag(seed))
        push = writer.run(plan, stiffness=mode, disturbance=DisturbanceParams.bench_push(seed))
        errs = robustness.part_ink_errors(plan, ink.sim)
        resp = robustness.push_response(plan, push.sim, push.disturbance) or {}
        k = robustness.across_stiffness(plan)
        out[mode] = {
            "errors": errs,
            **{key: _rms([errs[g]]) for g, key in _GROUPS.items()},
            "push_peak_force_n": resp.get("peak_force_n", float("nan")),
            "push_mean_force_n": resp.get("mean_force_n", float("nan")),
            "push_peak_dev_mm": resp.get("peak_dev_mm", float("nan")),
            "k_across_stiff_parts_n_per_m": k["stiff"],
            "k_across_compliant_parts_n_per_m": k["compliant"],
            "fixed_k_n_per_m": k_fixed,
            "disturbed_faults": int(ink.fault is not None) + int(push.fault is not None),
        }
    return out


_GROUPS = {  # robustness.part_ink_errors group -> metric
    "stiff": "ink_rms_mm_disturbed_stiff_parts",
    "compliant": "ink_rms_mm_disturbed_compliant_parts",
    "stiff_core": "ink_rms_mm_disturbed_stiff_cores",
    "compliant_core": "ink_rms_mm_disturbed_compliant_cores",
}


def _disturbed_pool(per_letter: list[dict]) -> dict[str, float]:
    """Pool one mode's letters: ink RMS over all ink points, the rest means over letters."""

    def mean(key: str) -> float:
        v = np.array([r[key] for r in per_letter], float)
        return float(np.nanmean(v)) if np.isfinite(v).any() else float("nan")

    return {
        **{key: _rms([r["errors"][g] for r in per_letter]) for g, key in _GROUPS.items()},
        "push_peak_force_n": mean("push_peak_force_n"),
        "push_mean_force_n": mean("push_mean_force_n"),
        "push_peak_dev_mm": mean("push_peak_dev_mm"),
        "k_across_stiff_parts_n_per_m": mean("k_across_stiff_parts_n_per_m"),
        "k_across_compliant_parts_n_per_m": mean("k_across_compliant_parts_n_per_m"),
        "fixed_k_n_per_m": mean("fixed_k_n_per_m"),
        "disturbed_faults": float(sum(r["disturbed_faults"] for r in per_letter)),
    }

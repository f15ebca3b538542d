"""`quill bench synth`: synthesis time (single and batched), full training time, deformities."""

from __future__ import annotations

import copy
import time
from collections import defaultdict
from collections.abc import Iterator
from dataclasses import replace

import numpy as np
from scipy import stats

from quill.benchmark import BenchOptions, best_time, load_by_source, row
from quill.character_model import CharacterModel
from quill.deformities import KINDS, Deformity
from quill.deformity_measures import SWEEP_SIGN, measure, monotonicity
from quill.ensemble import EnsembleIOC
from quill.guard import guard_models
from quill.preprocessing import prepare_all
from quill.synthesis import draw, synthesize

AMOUNTS = (0.0, 0.2, 0.4, 0.6, 0.8, 1.0)
MULTI_STROKE_KINDS = ("placement", "order")  # constant on a one-stroke letter


def _pool(data: dict) -> list:
    """The samples of the first source present: UNIPEN, else UJI v1, else UJI v2."""
    return data.get("unipen") or data.get("uji-v1") or data.get("uji-v2") or []


def _demos(data: dict, char: str, n: int):
    prepared, _ = prepare_all([s for s in _pool(data) if s.char == char][: 2 * n])
    S = max({p.n_strokes for p in prepared}, key=[p.n_strokes for p in prepared].count)
    return [p for p in prepared if p.n_strokes == S][:n]


def _reader_letters(data: dict, per_char: int):
    """The first per_char letters of every character of the pool, prepared (the guard's
    reader learns from them)."""
    by_char: dict[str, list] = defaultdict(list)
    for s in _pool(data):
        if len(by_char[s.char]) < per_char:
            by_char[s.char].append(s)
    return prepare_all([s for group in by_char.values() for s in group])[0]


def _spearman(model: CharacterModel, kind: str, seeds) -> tuple[float, float, float]:
    """Median over seeds of `monotonicity` (Spearman rho of the measure against what each
    letter was given: the amount, or the switch of order and direction), the same against
    the bare amount (a step's ceiling there is 0.878), and the median measure at amount 1."""
    rhos, bare, top = [], [], []
    for seed in seeds:
        nat = synthesize(model, 1, seed)[0]
        sign = SWEEP_SIGN.get(kind, 1.0)
        vals = [
            measure(kind, nat, synthesize(model, 1, seed, [Deformity(kind, sign * a)])[0])
            for a in AMOUNTS
        ]
        rhos.append(monotonicity(kind, AMOUNTS, vals))
        bare.append(stats.spearmanr(AMOUNTS, vals)[0] if len(set(vals)) > 1 else np.nan)
        top.append(vals[-1])
    return float(np.nanmedian(rhos)), float(np.nanmedian(bare)), float(np.median(top))


def run(args: BenchOptions) -> Iterator[dict]:
    quick = getattr(args, "quick", False)
    data = load_by_source(args.data)
    n_demo = 30 if quick else 100
    demos = _demos(data, "a", n_demo)

    # Training with the lognormal stage, against the position-space stage alone.
    t0, c0 = time.perf_counter(), time.process_time()
    model = CharacterModel(kinematics=True).fit(demos)
    t_full, c_full = time.perf_counter() - t0, time.process_time() - c0
    t_pos = best_time(lambda: CharacterModel().fit(demos), repeat=1)
    leaves = sum(len(k.ok) for k in model.kinematics_.values())
    comps = np.concatenate([k.n_components[k.ok] for k in model.kinematics_.values()])
    yield row(
        "train_100_demos_full_s",
        t_full,
        "s",
        n=len(demos),
        cpu_s=round(c_full, 3),  # this process's CPU: what a loaded machine disturbs least
        position_stage_s=round(t_pos, 3),
        unique_leaves=leaves,
        components_median=float(np.median(comps)),
        paper_s=381.7,
    )

    # Synthesis (Algorithm 2 up to the closed-form trajectory) and with the mm/message stage,
    # from the guarded model (quill.guard: anchors weighed at training time, so no redraws at
    # synthesis time), with the same model unguarded as the in-run baseline.
    t0 = time.perf_counter()
    guarding = guard_models({"a": model}, _reader_letters(data, 40 if quick else 150))
    t_guard = time.perf_counter() - t0
    unguarded = copy.deepcopy(model)
    for S, anchors in unguarded.anchors_.items():
        unguarded.anchors_[S] = replace(anchors, weight=None)
    n1, nb = 300, 5000
    times = {}
    for name, m in (("guarded", model), ("unguarded", unguarded)):
        draw(m, 1, 0)
        single = best_time(lambda m=m: [draw(m, 1, i) for i in range(n1)]) / n1
        times[name] = (single, best_time(lambda m=m: draw(m, nb, 1)) / nb)
    (t_single, t_batch), (u_single, u_batch) = times["guarded"], times["unguarded"]
    t_msg = best_time(lambda: synthesize(model, 200, 2), repeat=1) / 200
    guard_info = {"guard": guarding.summary(), "guard_fit_s": round(t_guard, 2), "redraws": 0}
    yield row(
        "synth_single_ms",
        t_single * 1e3,
        "ms",
        n=n1,
        paper_ms=0.64,
        unguarded_ms=round(u_single * 1e3, 4),
        **guard_info,
    )
    yield row(
        "synth_batch_us_per_sample",
        t_batch * 1e6,
        "us",
        n=nb,
        ratio_single_over_batch=round(t_single / t_batch, 1),
        unguarded_us=round(u_batch * 1e6, 2),
    )
    yield row("synth_with_message_us_per_sample", t_msg * 1e6, "us", n=200)

    # Each deformity: measured against what the letter was given (deformity_measures.
    # monotonicity); on the two-stroke 't' where a one-stroke letter cannot show it.
    multi = CharacterModel(EnsembleIOC(n_estimators=10), kinematics=True).fit(_demos(data, "t", 40))
    seeds = range(5 if quick else 12)
    for kind in KINDS:
        m = multi if kind in MULTI_STROKE_KINDS else model
        rho, bare, at_one = _spearman(m, kind, seeds)
        yield row(
            f"deform_spearman_{kind}",
            rho,
            "",
            n=len(seeds),
            letter=m.char_,
            measure_at_1=round(at_one, 3),
            rho_vs_amount=round(bare, 3),
        )

"""`quill bench learn`: training time, held-out cost against the baselines, sampling time,
and the snapshot of a UNIPEN 'a': its size, its load time and `quill sample` on it."""

from __future__ import annotations

import os
import platform
import resource
import subprocess
import sys
import tempfile
import time
from collections.abc import Iterator
from pathlib import Path

import numpy as np
from rich.progress import track

from quill import model_store
from quill.benchmark import BenchOptions, best_time, load_by_source, row
from quill.character_model import CharacterModel, make_estimator
from quill.preprocessing import prepare_all, writer_split
from quill.training import DEFAULT_PARAMS, by_char, train, train_prepared

SAMPLE_COUNT = 8  # letters `quill sample` draws for sample_cli_s


def _heldout(groups, train_w, test_w, estimators, progress) -> dict[str, dict[str, float]]:
    """Mean held-out negative log-likelihood per character and estimator (known S only)."""
    out: dict[str, dict[str, float]] = {}
    for char, items in track(groups.items(), description="held-out cost", disable=not progress):
        tr = [p for p in items if p.writer in train_w]
        te = [p for p in items if p.writer in test_w]
        try:
            fitted = {
                e: CharacterModel(make_estimator(e, {"max_components": 4})).fit(tr)
                for e in estimators
            }
        except ValueError:
            continue
        known = set(fitted[estimators[0]].stroke_counts_.tolist())
        te = [p for p in te if p.n_strokes in known]
        if te:
            out[char] = {e: float(-m.score_samples(te).mean()) for e, m in fitted.items()}
    return out


def snapshot_figures(unipen: list, progress: bool = True) -> Iterator[dict]:
    """snapshot_mb, snapshot_load_ms and sample_cli_s of an 'a' trained as `quill train`
    trains it (kinematics, legibility guard) on every UNIPEN 'a'."""
    a = [s for s in unipen if s.char == "a"]
    params = {**DEFAULT_PARAMS, "kinematics": True}
    if progress:
        print(f"snapshot: training 'a' on {len(a)} UNIPEN letters ...", file=sys.stderr)
    t0 = time.perf_counter()
    result = train(a, params, progress=progress, reader_samples=unipen)
    t_train = time.perf_counter() - t0
    payload = result.snapshots["a"]
    with tempfile.TemporaryDirectory(prefix="quill-bench-snap-") as tmp:
        path = model_store.save(Path(tmp), payload, "a")
        load_s = best_time(lambda: model_store.load_file(path), repeat=5)
        c0 = time.process_time()
        model_store.load_file(path)
        load_cpu = time.process_time() - c0
        yield row(
            "snapshot_mb",
            len(payload) / 1e6,
            "MB",
            n_train=result.models["a"].n_train_,
            training_store_mb=round(len(result.training["a"]) / 1e6, 2),
            train_s=round(t_train, 1),
        )
        yield row(
            "snapshot_load_ms",
            load_s * 1e3,
            "ms",
            n_bytes=len(payload),
            repeat=5,
            cpu_ms=round(load_cpu * 1e3, 1),  # machine load inflates wall time, less this
        )
        cmd = [sys.executable, "-m", "quill.cli", "sample", "--model", tmp, "--char", "a"]
        cmd += ["--count", str(SAMPLE_COUNT)]
        env = {**os.environ, "PYTHONWARNINGS": "ignore"}
        walls, cpus = [], []
        for _ in range(3):
            before = resource.getrusage(resource.RUSAGE_CHILDREN)
            t0 = time.perf_counter()
            done = subprocess.run(cmd, capture_output=True, env=env, timeout=600)
            walls.append(time.perf_counter() - t0)
            after = resource.getrusage(resource.RUSAGE_CHILDREN)
            cpus.append(after.ru_utime + after.ru_stime - before.ru_utime - before.ru_stime)
            if done.returncode != 0:
                raise RuntimeError(f"quill sample failed: {done.stderr.decode()[-500:]}")
        yield row(
            "sample_cli_s",
            min(walls),
            "s",
            count=SAMPLE_COUNT,
            runs=[round(w, 2) for w in walls],
            cpu_s=round(min(cpus), 2),
            load_avg_1min=round(os.getloadavg()[0], 1),
        )


def run(args: BenchOptions) -> Iterator[dict]:
    quick = getattr(args, "quick", False)
    data = load_by_source(args.data)
    info = {"machine": platform.processor() or platform.machine()}
    uji = data.get("uji-v1") or data.get("uji-v2") or []
    unipen = data.get("unipen", [])

    # 1. 100 demonstrations of one character (position-space stage), against one Gaussian.
    pool = [s for s in (unipen or uji) if s.char == "a"]
    prepared, _ = prepare_all(pool[:150])
    demos = [p for p in prepared if p.n_strokes == prepared[0].n_strokes][:100]
    t_ens = best_time(lambda: CharacterModel().fit(demos))
    t_one = best_time(lambda: CharacterModel("single").fit(demos))
    yield row(
        "train_100_demos_s",
        t_ens,
        "s",
        n=len(demos),
        baseline_single_s=round(t_one, 4),
        ratio=round(t_ens / t_one, 2),
        **info,
    )

    # 2. All UJI symbols; all UNIPEN letters.
    uji_groups = by_char(prepare_all(uji)[0])
    t0 = time.perf_counter()
    res = train_prepared(uji_groups, progress=not args.json)
    yield row(
        "train_uji_all_s", time.perf_counter() - t0, "s", n=len(res.models), n_samples=len(uji)
    )
    if unipen:
        letters = [s for s in unipen if s.char.isalpha()]
        if quick:
            letters = letters[:5000]
        groups = by_char(prepare_all(letters)[0])
        t0 = time.perf_counter()
        res = train_prepared(groups, progress=not args.json)
        yield row(
            "train_unipen_letters_s",
            time.perf_counter() - t0,
            "s",
            n=len(res.models),
            n_samples=len(letters),
        )

    # 2b. The snapshot of a UNIPEN 'a': size, load time, `quill sample` as a subprocess.
    if unipen:
        yield from snapshot_figures(unipen, progress=not args.json)

    # 3. Held-out cost on writers never seen in training (writer split), per character.
    estimators = ["ensemble", "single", "gmm"]
    for name, samples in (("uji", uji), ("unipen", unipen[:20000] if quick else unipen)):
        if not samples:
            continue
        groups = by_char(prepare_all(samples)[0])
        train_w, test_w = writer_split([s.writer for s in samples], 0.3, random_state=0)
        nll = _heldout(groups, train_w, test_w, estimators, progress=not args.json)
        if not nll:
            continue
        beats = np.mean([v["ensemble"] < v["single"] for v in nll.values()])
        beats_gmm = np.mean([v["ensemble"] < v["gmm"] for v in nll.values()])
        suffix = "" if name == "uji" else "_unipen"
        yield row(f"ensemble_beats_single_share{suffix}", beats, "", n=len(nll))
        yield row(f"ensemble_beats_gmm_share{suffix}", beats_gmm, "", n=len(nll))
        for e in estimators:
            yield row(
                f"heldout_nll_median_{e}{suffix}",
                np.median([v[e] for v in nll.values()]),
                "nats",
                n=len(nll),
            )

    # 4. Sampling time, single call and batched, from the 100-demo model.
    model = CharacterModel().fit(demos)
    rng = np.random.default_rng(0)
    n_single = 200
    t_single = best_time(lambda: [model.sample(1, rng) for _ in range(n_single)]) / n_single
    n_batch = 2000
    t_batch = best_time(lambda: model.sample(n_batch, rng)) / n_batch
    yield row("sample_single_us", t_single * 1e6, "us", n=n_single)
    yield row(
        "sample_batch_us_per_sample",
        t_batch * 1e6,
        "us",
        n=n_batch,
        ratio_single_over_batch=round(t_single / t_batch, 2),
    )

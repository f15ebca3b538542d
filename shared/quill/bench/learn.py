"""`quill bench learn`: training time, held-out cost against the baselines, sampling time,
and the snapshot of a UNIPEN 'a': its size, its load time and `quill sample` on it.

The baselines of paper Table 1 run on the same 100 demonstrations in the same run: one
quadratic cost (SingleGaussian), a maximum-entropy IOC cost (quill.maxent), and a ProMP
(movement-primitives, a dev dependency: skipped when it is not installed). Every fit runs with
BLAS on one thread (quill.blas), as CharacterModel.fit does. Training all UNIPEN letters is
timed in one process and through the parallel path (quill.training.fit_parallel) with the
machine's load average, which other processes share; the parallel time includes starting the
worker processes (`worker_start_s`, ~10 s on a busy 2-core machine: each imports quill.training,
sklearn and scipy), and `speedup_started_pool` is the speedup once they are up.

On a shared machine the wall-clock speedup says as much about the other jobs as about quill
(Linux shares the CPU between sessions first: while another session keeps both cores busy,
two processes of ours get about the one core that one got). So each speedup row also gives
the CPU seconds of both runs (`serial_cpu_s`; `parallel_cpu_s`, this process and its workers),
the cores each run had (`cores_serial`, `cores_parallel`: CPU over wall time), the busiest
worker's CPU seconds and `cpu_bound_speedup` (serial CPU over it: the speedup with a core per
process, the workers' start left out), the workers loky had to start anew during the run
(`worker_restarts`), and `machine_ceiling`: the wall-clock speedup of the same number of
processes on a fixed pure-CPU task (SVDs) timed just before, what this machine gave at the time.
"""

from __future__ import annotations

import os
import platform
import resource
import subprocess
import sys
import tempfile
import time
from collections.abc import Iterator, Mapping
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from rich.progress import track

from quill import model_store
from quill.benchmark import BenchOptions, best_time, load_by_source, row
from quill.blas import one_blas_thread
from quill.character_model import CharacterModel, make_estimator
from quill.preprocessing import Prepared, prepare_all, writer_split
from quill.synthesis import synthesize
from quill.training import DEFAULT_PARAMS, by_char, train, train_prepared

SAMPLE_COUNT = 8  # letters `quill sample` draws for sample_cli_s

PROMP_BASIS = 10  # ProMP weights per dimension (movement-primitives' default)


def _load() -> list[float]:
    return [round(x, 2) for x in os.getloadavg()]


def _worker_start_s(n_jobs: int) -> float:
    """Seconds to start joblib's worker processes (loky) and import quill.training in each:
    a part of the parallel path's time that does not depend on the work. Measured on the
    pool the timed run then reuses; a pool already up (a learner's second retrain) takes ~0."""
    from joblib import Parallel, delayed

    t0 = time.perf_counter()
    Parallel(n_jobs=n_jobs)(delayed(_imported)() for _ in range(n_jobs))
    return time.perf_counter() - t0


def _imported() -> int:
    import quill.training  # noqa: F401  (what a training job unpickles first)

    return os.getpid()


CEILING_TASKS = 4  # tasks per process of the machine-ceiling control
CEILING_SVDS = 40  # SVDs of a (400, 200) matrix per task (~0.3 s on one idle core)


def _busy() -> float:
    """A fixed pure-CPU task (SVDs, BLAS on one thread): the machine-ceiling control."""
    A = np.random.default_rng(0).standard_normal((400, 200))
    t0 = time.process_time()
    with one_blas_thread():
        for _ in range(CEILING_SVDS):
            np.linalg.svd(A, full_matrices=False)
    return time.process_time() - t0


def _machine_ceiling(n_jobs: int) -> float:
    """Wall-clock speedup of `n_jobs` worker processes over this one on the same pure-CPU
    tasks, now (the pool is the one the timed run uses)."""
    from joblib import Parallel, delayed

    n = CEILING_TASKS * n_jobs
    t0 = time.perf_counter()
    for _ in range(n):
        _busy()
    t_one = time.perf_counter() - t0
    t0 = time.perf_counter()
    Parallel(n_jobs=n_jobs)(delayed(_busy)() for _ in range(n))
    return t_one / (time.perf_counter() - t0)


def _children_cpu() -> dict[int, float]:
    """CPU seconds (user + system) of every live child process (loky's workers), read from
    /proc; {} where there is none."""
    pids: set[int] = set()
    try:
        for task in os.listdir("/proc/self/task"):
            with open(f"/proc/self/task/{task}/children") as f:
                pids |= {int(p) for p in f.read().split()}
    except OSError:
        return {}
    tick = os.sysconf("SC_CLK_TCK")
    out: dict[int, float] = {}
    for pid in pids:
        try:
            with open(f"/proc/{pid}/stat") as f:
                fields = f.read().rsplit(")", 1)[1].split()
            out[pid] = (int(fields[11]) + int(fields[12])) / tick
        except (OSError, IndexError, ValueError):
            continue  # gone meanwhile
    return out


def _own_cpu() -> float:
    """CPU seconds of this process and of its children that have ended."""
    t = os.times()
    return t.user + t.system + t.children_user + t.children_system


@dataclass(frozen=True)
class SerialParallel:
    """One training timed in this process and through the parallel path (see the module doc)."""

    serial_s: float
    parallel_s: float  # the workers' start included
    worker_start_s: float
    serial_cpu_s: float
    parallel_cpu_s: float
    worker_cpu_s: list[float]
    worker_restarts: int
    machine_ceiling: float
    processes: int
    same_characters: bool
    n_models: int
    n_failed: int  # characters not fitted or not encoded (a snapshot over 64 MB among them)
    load_avg_before: list[float]
    load_avg_after: list[float]

    def figures(self) -> dict:
        serial, par, start = self.serial_s, self.parallel_s, self.worker_start_s
        busiest = max(self.worker_cpu_s, default=0.0)
        return {
            "worker_start_s": round(start, 2),
            "speedup_started_pool": round(serial / max(par - start, 1e-9), 2),
            "serial_s": round(serial, 2),
            "parallel_s": round(par, 2),
            "processes": self.processes,
            "serial_cpu_s": round(self.serial_cpu_s, 1),
            "parallel_cpu_s": round(self.parallel_cpu_s, 1),
            "cores_serial": round(self.serial_cpu_s / max(serial, 1e-9), 2),
            "cores_parallel": round(self.parallel_cpu_s / max(par - start, 1e-9), 2),
            "worker_cpu_s": [round(c, 1) for c in self.worker_cpu_s],
            "cpu_bound_speedup": round(self.serial_cpu_s / busiest, 2) if busiest else None,
            "worker_restarts": self.worker_restarts,
            "machine_ceiling": round(self.machine_ceiling, 2),
            "same_characters": self.same_characters,
            "load_avg_before": self.load_avg_before,
            "load_avg_after": self.load_avg_after,
        }


def serial_and_parallel(
    groups: Mapping[str, list[Prepared]], params: dict | None, progress: bool
) -> SerialParallel:
    """Train `groups` in this process, then on every core (train_prepared both times)."""
    load_before = _load()
    c0, t0 = _own_cpu(), time.perf_counter()
    one = train_prepared(dict(groups), params, progress=progress, n_jobs=1)
    t_serial, c_serial = time.perf_counter() - t0, _own_cpu() - c0
    n_jobs = os.cpu_count() or 1
    t_start = _worker_start_s(n_jobs)
    ceiling = _machine_ceiling(n_jobs)
    before = _children_cpu()
    c0, t0 = _own_cpu(), time.perf_counter()
    par = train_prepared(dict(groups), params, progress=progress, n_jobs=n_jobs)
    t_par = time.perf_counter() - t0
    after = _children_cpu()
    worker_cpu = [c - before.get(pid, 0.0) for pid, c in after.items()]
    worker_cpu = sorted((c for c in worker_cpu if c > 0.05), reverse=True)  # not the tracker
    return SerialParallel(
        serial_s=t_serial,
        parallel_s=t_par + t_start,  # the workers' start counts
        worker_start_s=t_start,
        serial_cpu_s=c_serial,
        parallel_cpu_s=_own_cpu() - c0 + sum(worker_cpu),
        worker_cpu_s=worker_cpu,
        worker_restarts=len(set(after) - set(before)),
        machine_ceiling=ceiling,
        processes=n_jobs,
        same_characters=sorted(par.models) == sorted(one.models),
        n_models=len(one.models),
        n_failed=len(one.failed),
        load_avg_before=load_before,
        load_avg_after=_load(),
    )


def _promp_data(demos: list[Prepared]) -> tuple[np.ndarray, np.ndarray]:
    """(Ts (n, T) phase in [0, 1], Ys (n, T, 2)): each letter's strokes one after the other."""
    Ys = np.array(
        [p.strokes.reshape(p.n_strokes, 2, -1).transpose(0, 2, 1).reshape(-1, 2) for p in demos]
    )
    Ts = np.tile(np.linspace(0.0, 1.0, Ys.shape[1]), (len(Ys), 1))
    return Ts, Ys


def _promp_rows(demos: list[Prepared], t_ens: float, quill_sample_s: float) -> Iterator[dict]:
    """ProMP (10 basis functions per dimension, its defaults) fitted to the same letters."""
    try:
        from movement_primitives.promp import ProMP
    except ImportError:  # a dev dependency: not in a plain install
        return
    Ts, Ys = _promp_data(demos)

    def fit():
        promp = ProMP(n_dims=2, n_weights_per_dim=PROMP_BASIS)
        promp.imitate(Ts, Ys)
        return promp

    with one_blas_thread():
        t_promp = best_time(fit)
        promp = fit()
        rng = np.random.default_rng(0)
        t_sample = best_time(lambda: promp.sample_trajectories(Ts[0], 1000, rng))
    yield row(
        "promp_train_100_demos_s",
        t_promp,
        "s",
        n=len(demos),
        n_weights_per_dim=PROMP_BASIS,
        load_avg=_load(),
    )
    yield row(
        "train_100_demos_over_promp_ratio",
        t_ens / t_promp,
        "",
        quill_s=round(t_ens, 4),
        promp_s=round(t_promp, 4),
        target="<= 1",
    )
    yield row(
        "sample_1000_over_promp_ratio",
        quill_sample_s / t_sample,
        "",
        quill_ms=round(quill_sample_s * 1e3, 3),
        promp_ms=round(t_sample * 1e3, 3),
    )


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


def _kinematic_speedup(samples, n_chars: int, per_char: int, args) -> Iterator[dict]:
    """What `quill train` does by default (with the sigma-lognormal stage), on letters of
    equal sizes (per_char each, so the workers balance): one process against every core."""
    chars = "aenosu"[:n_chars]
    groups = {
        c: g[:per_char]
        for c, g in by_char(prepare_all([s for s in samples if s.char in chars])[0]).items()
    }
    timed = serial_and_parallel(groups, {"kinematics": True, "guard": False}, not args.json)
    yield row(
        "train_letters_kinematic_parallel_speedup",
        timed.serial_s / timed.parallel_s,
        "x",
        chars="".join(groups),
        per_char=per_char,
        **timed.figures(),
    )


def run(args: BenchOptions) -> Iterator[dict]:
    quick = getattr(args, "quick", False)
    data = load_by_source(args.data)
    info = {"machine": platform.processor() or platform.machine()}
    uji = data.get("uji-v1") or data.get("uji-v2") or []
    unipen = data.get("unipen", [])

    # 1. 100 demonstrations of one character (position-space stage), against one Gaussian,
    # a maximum-entropy IOC cost and a ProMP.
    pool = [s for s in (unipen or uji) if s.char == "a"]
    prepared, _ = prepare_all(pool[:150])
    demos = [p for p in prepared if p.n_strokes == prepared[0].n_strokes][:100]
    with one_blas_thread():
        t_ens = best_time(lambda: CharacterModel().fit(demos))
        t_one = best_time(lambda: CharacterModel("single").fit(demos))
        t_max = best_time(lambda: CharacterModel("maxent").fit(demos))
        model = CharacterModel().fit(demos)
        maxent = CharacterModel("maxent").fit(demos)
        rng = np.random.default_rng(0)
        t_sample = best_time(lambda: model.sample(1000, rng))
        n_synth = 100
        t_synth = best_time(lambda: [synthesize(model, 1, i) for i in range(n_synth)]) / n_synth
        m_synth = best_time(lambda: [synthesize(maxent, 1, i) for i in range(n_synth)]) / n_synth
    yield row(
        "train_100_demos_s",
        t_ens,
        "s",
        n=len(demos),
        baseline_single_s=round(t_one, 4),
        ratio=round(t_ens / t_one, 2),
        load_avg=_load(),
        **info,
    )
    yield from _promp_rows(demos, t_ens, t_sample)
    ascent = maxent.models_[demos[0].n_strokes].ascent_
    yield row(
        "maxent_train_100_demos_s",
        t_max,
        "s",
        n=len(demos),
        quill_s=round(t_ens, 4),
        speedup_quill_over_maxent=round(t_max / t_ens, 2),
        iterations=len(ascent.steps),
        converged=ascent.converged,
    )
    yield row(
        "maxent_synth_ms",
        m_synth * 1e3,
        "ms",
        n=n_synth,
        quill_ms=round(t_synth * 1e3, 4),
        speedup_quill_over_maxent=round(m_synth / t_synth, 2),
        stage="position space, placed in mm (synthesize)",
    )

    # 2. All UJI symbols; all UNIPEN letters, in one process and on every core.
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
        timed = serial_and_parallel(groups, None, not args.json)
        yield row(
            "train_unipen_letters_s",
            timed.serial_s,
            "s",
            n=timed.n_models,
            n_failed=timed.n_failed,
            n_samples=len(letters),
            processes=1,
            load_avg=timed.load_avg_before,
        )
        sizes = sorted((len(g) for g in groups.values()), reverse=True)
        yield row(
            "train_unipen_letters_parallel_speedup",
            timed.serial_s / timed.parallel_s,
            "x",
            **timed.figures(),
            largest_share=round(sizes[0] / sum(sizes), 3),
            target=">= 1.7 on 2 cores",
        )
        yield from _kinematic_speedup(unipen, 2 if quick else 6, 30 if quick else 200, args)

    # 2b. The snapshot of a UNIPEN 'a': size, load time, `quill sample` as a subprocess.
    if unipen:
        yield from snapshot_figures(unipen, progress=not args.json)

    # 3. Held-out cost on writers never seen in training (writer split), per character.
    estimators = ["ensemble", "single", "gmm", "maxent"]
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
        beats_maxent = np.mean([v["ensemble"] < v["maxent"] for v in nll.values()])
        suffix = "" if name == "uji" else "_unipen"
        yield row(f"ensemble_beats_single_share{suffix}", beats, "", n=len(nll))
        yield row(f"ensemble_beats_gmm_share{suffix}", beats_gmm, "", n=len(nll))
        yield row(f"ensemble_beats_maxent_share{suffix}", beats_maxent, "", n=len(nll))
        for e in estimators:
            yield row(
                f"heldout_nll_median_{e}{suffix}",
                np.median([v[e] for v in nll.values()]),
                "nats",
                n=len(nll),
            )

    # 4. Sampling time, single call and batched, from the 100-demo model.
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

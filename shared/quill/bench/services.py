"""`quill bench services`: the learner and synthesizer as separate processes over loopback.

Metrics: round-trip time of a 1-letter synthesis query in embedded (peer) mode and through a
Python zenoh router (client mode), with the in-process `synthesize` time and a no-compute
query (a refused one) as baselines in the same run (overhead = RTT - server compute):
`synth_rtt_p50_ms` / `synth_rtt_p99_ms` for the binary reply quill.client asks by default
(quill.messages.synth_binary), `*_json` for the JSON reply; throughput with 8 concurrent
clients; time from a new demonstration to the new snapshot held by the synthesizer; time for
a late synthesizer to hold every snapshot; `up_ready_s`, from the start of `quill up` (all
four services) to the first successful synthesis of every trained letter. Trains five UJI v1
characters into a temporary model folder first.
"""

from __future__ import annotations

import os
import re
import shutil
import signal
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path

import numpy as np

from quill.benchmark import BenchOptions, row
from quill.ports import free_port_range

CHARS, CHARS_QUICK = "abc", "ab"
UP_CHARS = "abdeg"  # up_ready_s: five trained letters
TRAIN_PARAMS = {"kinematics": True, "n_estimators": 4, "random_state": 0}


# --- helpers -----------------------------------------------------------------------------


class Child:
    """A service process (stdout kept for a person); readiness is its liveliness token."""

    def __init__(self, args: list[str], env: dict[str, str], log: Path) -> None:
        self.log = log
        self.lines: list[str] = []
        self._err = open(log, "w")  # noqa: SIM115 (closed in stop)
        self.proc = subprocess.Popen(
            [sys.executable, *args],
            env=env,
            text=True,
            stdout=subprocess.PIPE,
            stderr=self._err,
            stdin=subprocess.DEVNULL,
        )
        threading.Thread(target=self._read, daemon=True).start()

    def _read(self) -> None:
        for line in self.proc.stdout:
            self.lines.append(line.rstrip("\n"))

    def wait_alive(self, service: str, settings, timeout: float = 180.0) -> None:
        """Wait until `service`'s liveliness token is seen from a session of `settings`."""
        from quill.transport import open_session, wait_alive

        session = open_session(settings)
        try:
            exited = lambda: self.proc.poll() is not None  # noqa: E731
            ok = wait_alive(session, service, timeout, cancel=exited)
        finally:
            session.close()
        if not ok:
            tail = self.log.read_text()[-2000:] if self.log.exists() else ""
            raise RuntimeError(
                f"{self.proc.args}: {service} not alive in {timeout:g} s "
                f"(exit {self.proc.poll()}); stderr: {tail}"
            )

    def stop(self, sig: int = signal.SIGTERM) -> None:
        if self.proc.poll() is None:
            self.proc.send_signal(sig)
            try:
                self.proc.wait(30)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        self._err.close()


def _env(**extra: str) -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if not k.startswith("QUILL_")}
    return {**env, "PYTHONUNBUFFERED": "1", **extra}


def _uji_v1(paths: list[str] | None) -> list[Path]:
    """The UJI v1 folders under the configured data paths (the paths themselves otherwise)."""
    from quill.datasets import resolve_paths

    found = []
    for p in resolve_paths(paths):
        found.append(p / "uji-v1" if (p / "uji-v1").is_dir() else p)
    return found


def _train(data: list[Path], chars: str, out: Path) -> None:
    from quill import model_store
    from quill.datasets import load_paths
    from quill.training import select, train

    samples = [s for s in load_paths(data).samples if s.source == "uji-v1"] or load_paths(
        data
    ).samples
    result = train(select(samples, chars), TRAIN_PARAMS, progress=False)
    missing = set(chars) - set(result.snapshots)
    if missing:
        raise RuntimeError(f"could not train {''.join(sorted(missing))}: {result.failed}")
    for char, payload in result.snapshots.items():
        model_store.save(out, payload, char)


def _percentiles(ms: list[float]) -> tuple[float, float]:
    return float(np.percentile(ms, 50)), float(np.percentile(ms, 99))


def _timed(fn: Callable[[int], object], n: int) -> list[float]:
    out = []
    for i in range(n):
        t0 = time.perf_counter()
        fn(i)
        out.append((time.perf_counter() - t0) * 1e3)
    return out


# --- measurements ------------------------------------------------------------------------


def _inprocess(model_dir: Path, n: int) -> list[float]:
    from quill.model_store import load_dir
    from quill.synthesis import synthesize

    model = load_dir(model_dir)[0]["a"].model
    synthesize(model, 1, 0)
    return _timed(lambda i: synthesize(model, 1, i), n)


def _error_query(quill) -> None:
    """A query the synthesizer refuses (`unknown_char`): the same path with no synthesis."""
    for _reply in quill.session.get("quill/synth/%3F", timeout=5.0):
        break


def _rtt(quill, n: int) -> tuple[list[float], list[float], list[float]]:
    """Synthesis RTT, server compute, and RTT of a refused query (no compute), in ms."""
    ((rtt, compute, refused),) = _rtt_interleaved([quill], n)
    return rtt, compute, refused


def _rtt_interleaved(clients: list, n: int) -> list[tuple[list[float], list[float], list[float]]]:
    """`_rtt` of each client, their queries taking turns (one of each, then again), so that
    a machine whose load changes during the run weighs on every client alike."""
    out = [([], [], []) for _ in clients]
    for i in range(max(20, n // 20) + n):  # warm-up first
        for (rtt, compute, refused), quill in zip(out, clients, strict=True):
            t0 = time.perf_counter()
            reply = quill.synth("a", count=1, seed=i)
            if i >= max(20, n // 20):
                rtt.append((time.perf_counter() - t0) * 1e3)
                compute.append(reply.compute_ms)
                if i % 3 == 0:
                    refused += _timed(lambda _i, q=quill: _error_query(q), 1)
    return out


def _throughput(settings, clients: int, seconds: float) -> tuple[float, int, int]:
    """Queries per second answered for `clients` concurrent clients (own sessions)."""
    from quill.client import QuillClient, RequestError

    counts, errors = [0] * clients, [0] * clients
    start, stop = threading.Barrier(clients + 1), threading.Event()

    def worker(k: int) -> None:
        with QuillClient(settings, timeout=15.0) as quill:
            quill.wait_for_models("a", timeout=30)
            start.wait()
            i = 0
            while not stop.is_set():
                try:
                    quill.synth("a", count=1, seed=k * 1_000_000 + i)
                    counts[k] += 1
                except RequestError:
                    errors[k] += 1
                i += 1

    threads = [threading.Thread(target=worker, args=(k,), daemon=True) for k in range(clients)]
    for t in threads:
        t.start()
    start.wait()
    t0 = time.perf_counter()
    time.sleep(seconds)
    stop.set()
    for t in threads:
        t.join(30)
    elapsed = time.perf_counter() - t0
    return sum(counts) / elapsed, sum(counts), sum(errors)


class EventLog:
    """The synthesizer's snapshot_loaded and the learner's retrained events with their arrival
    time (monotonic s). Only those two keys: a subscriber of `quill/events/**` on the
    measuring client's session would get every query's event too, and its callback would
    take the client's GIL while the next query's RTT is being timed."""

    KEYS = ("quill/events/synthesizer/snapshot_loaded", "quill/events/learner/retrained")

    def __init__(self, session) -> None:
        import json

        self.rows: list[tuple[float, str, dict]] = []
        self._json = json
        self._subs = [session.declare_subscriber(key, self._on) for key in self.KEYS]

    def _on(self, sample) -> None:
        body = self._json.loads(sample.payload.to_bytes())
        self.rows.append((time.monotonic(), str(sample.key_expr), body))

    def since(self, t: float, key: str) -> list[tuple[float, dict]]:
        return [(ts, b) for ts, k, b in list(self.rows) if ts >= t and k == key]


def _demo_to_snapshot(quill, events: EventLog, repeats: int) -> tuple[list[float], list[float]]:
    """Seconds from teach() to the synthesizer holding the new version, and retrain seconds."""
    from quill.transport import wait_until

    loaded_key, retrained_key = (
        "quill/events/synthesizer/snapshot_loaded",
        ("quill/events/learner/retrained"),
    )
    totals, retrains = [], []
    for k in range(repeats):
        version = quill.models()["a"].version
        letter = quill.synthesize("a", count=1, seed=10_000 + k)[0]
        t0 = time.monotonic()
        quill.teach("a", letter, writer="bench")

        def held(v: int = version, t: float = t0) -> bool:
            return any(
                b["char"] == "a" and b["version"] == v + 1 for _, b in events.since(t, loaded_key)
            )

        if not wait_until(held, 120, 0.005):
            raise RuntimeError("the new snapshot did not reach the synthesizer in 120 s")
        ts = min(ts for ts, b in events.since(t0, loaded_key) if b["version"] == version + 1)
        totals.append(ts - t0)
        retrains += [b["seconds"] for _, b in events.since(t0, retrained_key)][:1]
    return totals, retrains


def _late_join(
    quill, events: EventLog, env: dict, tmp: Path, chars: str
) -> tuple[Child, float, float]:
    """Start a synthesizer now; seconds from its liveliness token / spawn to every snapshot."""
    from quill.transport import wait_until, watch_alive

    appeared: list[float] = []
    watcher = watch_alive(
        quill.session,
        lambda svc, up: appeared.append(time.monotonic()) if svc == "synthesizer" and up else None,
    )
    spawned = time.monotonic()
    synth = Child(["-m", "quill_services.synthesizer"], env, tmp / "synth-late.log")
    key = "quill/events/synthesizer/snapshot_loaded"

    def complete() -> bool:
        return {b["char"] for _, b in events.since(spawned, key)} >= set(chars)

    if not wait_until(complete, 180, 0.005):
        raise RuntimeError("the late synthesizer did not get every snapshot in 180 s")
    done = max(ts for ts, b in events.since(spawned, key) if b["char"] in chars)
    watcher.undeclare()
    alive = appeared[0] if appeared else spawned
    return synth, done - alive, done - spawned


# --- the benchmark -----------------------------------------------------------------------


def _start_pair(env: dict, tmp: Path, tag: str) -> tuple[Child, Child]:
    from quill.config import load_settings

    learner = Child(["-m", "quill_services.learner"], env, tmp / f"learner-{tag}.log")
    synth = Child(["-m", "quill_services.synthesizer"], env, tmp / f"synth-{tag}.log")
    settings = load_settings(env)
    learner.wait_alive("learner", settings)
    synth.wait_alive("synthesizer", settings)
    return learner, synth


def _up_ready(model_dir: Path, data: list[Path], tmp: Path, chars: str) -> tuple[float, dict]:
    """Seconds from spawning `quill up` to a successful synthesis of every letter in `chars`
    (asked over and over by a client of its own), and what else was seen on the way."""
    from quill.client import QuillClient, RequestError
    from quill.config import load_settings

    env = _env(
        QUILL_MODE="peer",
        QUILL_PORT_BASE=str(free_port_range(16)),
        QUILL_PEER_SLOTS="16",
        QUILL_MODEL_DIR=str(model_dir),
        QUILL_RECORDINGS_DIR=str(tmp / "up-recordings"),
        QUILL_DATA=os.pathsep.join(map(str, data)),
    )
    codes: dict[str, int] = {}
    with QuillClient(load_settings(env), timeout=2.0) as quill:
        up = Child(["-m", "quill.cli", "up"], env, tmp / "up.log")
        t0 = time.monotonic()
        try:
            served: dict[str, float] = {}
            while set(served) != set(chars):
                if up.proc.poll() is not None or time.monotonic() - t0 > 300:
                    raise RuntimeError(f"quill up: not every letter served: {up.lines[-5:]}")
                for char in sorted(set(chars) - set(served)):
                    try:
                        quill.synth(char, seed=1, timeout=2.0)
                        served[char] = time.monotonic() - t0
                    except RequestError as exc:
                        codes[exc.code] = codes.get(exc.code, 0) + 1
                        time.sleep(0.02)
            total = max(served.values())
            said = ""
            while not said and up.proc.poll() is None and time.monotonic() - t0 < total + 60:
                said = next((ln for ln in up.lines if "services ready in" in ln), "")
                time.sleep(0.05)
        finally:
            up.stop(signal.SIGINT)
    m = re.search(r"ready in ([0-9.]+) s", said)
    says = float(m.group(1)) if m else None
    return total, {"codes_before": codes, "up_says_ready_s": says, "letters": len(chars)}


def _rtt_rows(
    quill, n: int, suffix: str, inproc_p50: float, measured: tuple | None = None
) -> Iterator[dict]:
    rtt, compute, refused = measured or _rtt(quill, n)
    p50, p99 = _percentiles(rtt)
    c50 = float(np.median(compute))
    e50, e99 = _percentiles(refused)
    extra = {"n": n, "server_compute_p50_ms": round(c50, 3), "inprocess_p50_ms": inproc_p50}
    yield row(f"synth_rtt_p50_ms{suffix}", p50, "ms", **extra)
    yield row(f"synth_rtt_p99_ms{suffix}", p99, "ms", **extra)
    yield row(f"synth_rtt_overhead_p50_ms{suffix}", p50 - c50, "ms", n=n, what="rtt - compute")
    yield row(f"synth_error_rtt_p50_ms{suffix}", e50, "ms", n=len(refused), p99_ms=round(e99, 3))


def run(args: BenchOptions) -> Iterator[dict]:
    from quill.client import QuillClient
    from quill.config import load_settings

    quick = getattr(args, "quick", False)
    chars = CHARS_QUICK if quick else CHARS
    n_rtt = 300 if quick else 1500
    data = _uji_v1(getattr(args, "data", None))
    tmp = Path(tempfile.mkdtemp(prefix="quill-bench-services-"))
    children: list[Child] = []
    try:
        model_dir = tmp / "models"
        t0 = time.perf_counter()
        _train(data, chars, model_dir)
        train_s = time.perf_counter() - t0
        up_dir = tmp / "up-models"
        _train(data, UP_CHARS, up_dir)
        up_s, seen = _up_ready(up_dir, data, tmp, UP_CHARS)
        yield row("up_ready_s", up_s, "s", **seen)
        inproc = _inprocess(model_dir, 200 if quick else 1000)
        i50, i99 = _percentiles(inproc)
        yield row("synth_inprocess_p50_ms", i50, "ms", n=len(inproc), p99_ms=round(i99, 3))

        # Embedded mode: peers on loopback slots, no router.
        base = free_port_range(16)
        env = _env(
            QUILL_MODE="peer",
            QUILL_PORT_BASE=str(base),
            QUILL_PEER_SLOTS="16",
            QUILL_MODEL_DIR=str(model_dir),
            QUILL_DATA=os.pathsep.join(map(str, data)),
        )
        learner, synth = _start_pair(env, tmp, "peer")
        children += [learner, synth]
        settings = load_settings(env)
        with QuillClient(settings, timeout=15.0) as quill:
            events = EventLog(quill.session)
            quill.wait_for_models(chars, timeout=60)
            with QuillClient(settings, timeout=15.0, encoding="json") as as_json:
                binary, json_ = _rtt_interleaved([quill, as_json], n_rtt)
            yield from _rtt_rows(quill, n_rtt, "", round(i50, 3), binary)
            yield from _rtt_rows(as_json, n_rtt, "_json", round(i50, 3), json_)
            qps, done, errors = _throughput(settings, 8, 3.0 if quick else 8.0)
            yield row("synth_throughput_qps_8clients", qps, "1/s", n=done, errors=errors, clients=8)
            totals, retrains = _demo_to_snapshot(quill, events, 1 if quick else 3)
            yield row(
                "demo_to_snapshot_s",
                float(np.median(totals)),
                "s",
                n=len(totals),
                retrain_s_median=round(float(np.median(retrains)), 3) if retrains else None,
                n_estimators=TRAIN_PARAMS["n_estimators"],
                kinematics=True,
                train_s=round(train_s, 2),
            )
            synth.stop()
            late, late_alive_s, late_spawn_s = _late_join(quill, events, env, tmp, chars)
            children.append(late)
            yield row("late_join_s", late_alive_s, "s", chars=len(chars), from_spawn_s=late_spawn_s)
        for child in children:
            child.stop()

        # Router mode: a Python zenoh router, every process a client of it.
        endpoint = f"tcp/127.0.0.1:{free_port_range(1)}"
        router = Child(
            ["-m", "quill.transport.router"], _env(QUILL_LISTEN=endpoint), tmp / "router.log"
        )
        children.append(router)
        cenv = _env(
            QUILL_MODE="client",
            QUILL_CONNECT=endpoint,
            QUILL_MODEL_DIR=str(model_dir),
            QUILL_DATA=os.pathsep.join(map(str, data)),
        )
        router.wait_alive("router", load_settings(cenv))
        pair = _start_pair(cenv, tmp, "router")
        children += list(pair)
        with QuillClient(load_settings(cenv), timeout=15.0) as quill:
            quill.wait_for_models(chars, timeout=60)
            yield from _rtt_rows(quill, n_rtt, "_router", round(i50, 3))
    finally:
        for child in reversed(children):
            child.stop()
        shutil.rmtree(tmp, ignore_errors=True)

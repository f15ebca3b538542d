"""`quill bench trust`: the trust figures of tracker issue 14, measured on running processes.

Rows (value 0 is the goal for the counts; `router_restart_recover_s` <= 5):

- `forged_snapshots_accepted`: a learner and a synthesizer as child processes on loopback;
  the forgeries of `quill.trust_probes.forge` put on `quill/model/<c>`, counted as loaded;
- `duplicate_writes`: a controller child killed mid-letter and restarted within the client's
  timeout; how often the letter was started again (`quill.trust_probes`);
- `max_plan_alloc_mb`: the peak memory (tracemalloc) of the controller's plan for the
  worst requests the message limits let through: a letter as long as quill.messages allows
  (MAX_LETTER_S), written at the slowest time scale the controller accepts, and slower
  still (refused `too_long` before anything is sampled); the documented bound is
  `writing_plan.MAX_PLAN_ALLOC_MB` (PlanParams.max_duration_s at 1 kHz);
- `cli_tracebacks`: the fixed bad inputs of issue 14 (defect 6) and deterministic cuts, flips
  and noise of a UJI file and a snapshot, fed to `quill.cli.main` in this process; the runs
  that ended in a traceback or an internal error (the hypothesis fuzzing lives in
  tests/test_fuzz_inputs.py, not here);
- `unauthorized_puts_accepted`, `failover_failed_queries`, `router_restart_recover_s`: the
  multi-host lab of `quill.bench.multihost` (network namespaces, root). Where it cannot run
  (or with `--quick`, which skips it) each row has value null and a `reason`.

A figure that could not be measured is a row with value null and the reason, never a crash
of the whole benchmark.
"""

from __future__ import annotations

import contextlib
import io
import logging
import os
import shutil
import signal
import tempfile
import tracemalloc
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import numpy as np
from quill_services.controller.writer import Writer
from quill_services.controller.writing_plan import MAX_PLAN_ALLOC_MB, PlanError

from quill.bench.services import Child, _env, _start_pair, _train, _uji_v1
from quill.benchmark import BenchOptions, row
from quill.errors import one_line
from quill.messages.trajectory import MAX_LETTER_S, MAX_POINTS_PER_LETTER, StrokeMsg, Trajectory
from quill.ports import free_port_range

log = logging.getLogger("quill.bench.trust")

CHARS = "ab"
MULTIHOST = {
    "unauthorized_puts_accepted": "",
    "failover_failed_queries": "",
    "router_restart_recover_s": "s",
}


def unmeasured(metric: str, reason: str, unit: str = "") -> dict[str, Any]:
    """The row of a figure that could not be measured: value null and why."""
    return {"metric": metric, "value": None, "unit": unit, "reason": one_line(reason)}


def _guarded(metric: str, measure: Callable[[], Iterator[dict]], unit: str = "") -> Iterator[dict]:
    """The rows of `measure()`; one `unmeasured` row if it fails before yielding any."""
    try:
        rows = list(measure())
    except Exception as exc:  # a broken figure is reported, the others still run
        log.exception("bench trust: %s failed", metric)
        rows = [unmeasured(metric, f"{type(exc).__name__}: {exc}", unit)]
    yield from rows


def _peer_env(slots: int, **extra: str) -> dict[str, str]:
    """Embedded mode on fresh loopback ports of this run."""
    return _env(
        QUILL_MODE="peer",
        QUILL_PORT_BASE=str(free_port_range(slots)),
        QUILL_PEER_SLOTS=str(slots),
        **extra,
    )


# --- forged snapshots (loopback) ---------------------------------------------------------


def _forged(trained: Path, data: list[Path], tmp: Path) -> Iterator[dict]:
    from quill.client import QuillClient
    from quill.config import load_settings
    from quill.model_store import snapshot_name
    from quill.trust_probes import forged_snapshots_accepted

    model_dir = tmp / "forged-models"
    shutil.copytree(trained, model_dir)
    env = _peer_env(10, QUILL_MODEL_DIR=str(model_dir), QUILL_DATA=os.pathsep.join(map(str, data)))
    children = list(_start_pair(env, tmp, "trust"))
    try:
        with QuillClient(load_settings(env), timeout=15.0) as quill:
            quill.wait_for_models(CHARS, timeout=60)
            # as the learner keeps them: signed by it (it signs unsigned files it adopts)
            genuine = {c: (model_dir / snapshot_name(c)).read_bytes() for c in CHARS}
            got = forged_snapshots_accepted(quill.session, genuine)
    finally:
        for child in reversed(children):
            child.stop()
    yield row(
        "forged_snapshots_accepted",
        got.accepted,
        "",
        sent=got.sent,
        refused=got.codes,
        unanswered=got.unanswered,
        where="loopback",
    )


# --- duplicate writes after a controller restart ---------------------------------------------


def _slow_line():
    """A 60 mm line over 4 s: long enough to kill the controller while it writes."""
    from quill.messages.trajectory import StrokeMsg, Trajectory

    t = np.linspace(0.0, 4.0, 201)
    s = np.linspace(0.0, 1.0, 201)
    x = 60.0 * (10 * s**3 - 15 * s**4 + 6 * s**5)
    return Trajectory(char="-", strokes=[StrokeMsg.from_arrays(t, x, np.zeros_like(x))])


def _duplicate_writes(tmp: Path) -> Iterator[dict]:
    from quill.client import new_request_id
    from quill.config import load_settings
    from quill.transport import open_session
    from quill.trust_probes import duplicate_writes_after_restart

    env = _peer_env(4)
    settings = load_settings(env)
    children: list[Child] = []

    def start() -> None:
        args = ["-m", "quill_services.controller", "--realtime"]
        children.append(Child(args, env, tmp / f"controller-{len(children)}.log"))
        children[-1].wait_alive("controller", settings)

    def kill() -> None:
        children[-1].stop(signal.SIGKILL)

    session = open_session(settings)
    try:
        start()
        got = duplicate_writes_after_restart(
            session, kill, start, _slow_line(), new_request_id(), timeout=150.0
        )
    finally:
        session.close()
        for child in children:
            child.stop()
    yield row(
        "duplicate_writes",
        got.duplicate_writes,
        "",
        client_code=got.client_code,
        kill_to_alive_s=round(got.kill_to_alive_s, 3),
    )


# --- tracebacks of the command line --------------------------------------------------------


def _plan_alloc() -> Iterator[dict]:
    n = MAX_POINTS_PER_LETTER
    t = np.linspace(0.0, MAX_LETTER_S, n)
    x = 40.0 * np.sin(np.linspace(0.0, 8 * np.pi, n)) ** 2  # back and forth: no short cut
    longest = Trajectory(char="-", strokes=[StrokeMsg.from_arrays(t, x, np.zeros(n))])
    writer = Writer()
    peaks, outcomes = {}, {}
    for time_scale in (1.0, 1.9, 10.0):  # 1.9: just under the plan limit; 10: far over it
        tracemalloc.start()
        try:
            plan = writer.plan(longest, None, "learned", 2.0, time_scale=time_scale)
            outcomes[time_scale] = f"planned {plan.t[-1]:.1f} s"
            del plan
        except PlanError as exc:
            outcomes[time_scale] = exc.code
        finally:
            peaks[time_scale] = tracemalloc.get_traced_memory()[1] / 2**20
            tracemalloc.stop()
    yield row(
        "max_plan_alloc_mb",
        round(max(peaks.values()), 1),
        "MB",
        limit_mb=round(MAX_PLAN_ALLOC_MB, 1),
        by_time_scale={str(k): round(v, 1) for k, v in peaks.items()},
        outcomes={str(k): v for k, v in outcomes.items()},
    )


def _cli_run(args: list[str]) -> bool:
    """Run `quill ARGS` in this process; True if it ended in a traceback / internal error."""
    from quill import cli

    out, err = io.StringIO(), io.StringIO()
    try:
        with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
            rc = cli.main([str(a) for a in args])
    except BaseException as exc:  # noqa: BLE001 - whatever escapes main() is the finding
        log.warning("quill %s escaped main(): %r", " ".join(map(str, args)), exc)
        return True
    text = err.getvalue()
    bad = rc == 70 or "Traceback" in text or "internal error" in text
    if bad:
        log.warning("quill %s: %s", " ".join(map(str, args)), one_line(text))
    return bad


def _mutations(seed: bytes, rng: np.random.Generator, n: int) -> list[bytes]:
    """Empty, noise, cuts at line boundaries and inside lines, byte flips: `n` of each kind."""
    lines = seed.split(b"\n")
    out = [b"", rng.bytes(2000)]
    for k in np.linspace(1, len(lines) - 1, n).astype(int):
        out.append(b"\n".join(lines[:k]) + b"\n")
    for k in rng.integers(1, len(seed), n):
        out.append(seed[:k])
    for _ in range(n):
        data = bytearray(seed)
        for pos in rng.integers(0, len(data), 4):
            data[pos] = int(rng.integers(0, 256))
        out.append(bytes(data))
    return out


def _cli_cases(tmp: Path, trained: Path, data: list[Path], quick: bool) -> list[list[Any]]:
    from quill.model_store import snapshot_name

    recs = tmp / "recs"
    recs.mkdir()
    empty = recs / "empty.mcap"
    empty.write_bytes(b"")
    folder = recs / "folder.mcap"
    folder.mkdir()
    garbage = recs / "garbage.mcap"
    garbage.write_bytes(bytes(range(256)) * 4)
    existing = tmp / "exists.json"
    existing.write_bytes(b"{}")
    cases: list[list[Any]] = []
    for path in (empty, folder, garbage):
        cases += [["recordings", "info", path], ["export", path, "--out", tmp / "x.png", "--force"]]
    cases += [
        ["recordings", "list", recs],
        ["sample", "--model", tmp, "--char", "ab"],
        ["train", "--data", tmp / "nope", "--out", existing],
        ["data", "stats", "--no-cache", "--data", "/dev/zero"],
    ]
    rng = np.random.default_rng(14)
    n = 2 if quick else 6
    uji = next((p for d in data for p in sorted(Path(d).glob("UJIpenchars-w*"))), None)
    if uji is not None:
        seed = b"\n".join(uji.read_bytes().split(b"\n")[:120])
        for i, payload in enumerate(_mutations(seed, rng, n)):
            path = tmp / "uji" / f"UJIpenchars-w9{i:02d}"
            path.parent.mkdir(exist_ok=True)
            path.write_bytes(payload)
            cases.append(["data", "stats", "--no-cache", "--data", path])
    snapshot = (trained / snapshot_name("a")).read_bytes()
    for i, payload in enumerate(_mutations(snapshot, rng, n)):
        models = tmp / "snapshots" / str(i)
        models.mkdir(parents=True)
        (models / snapshot_name("a")).write_bytes(payload)
        out = tmp / "snapshots" / f"s{i}"
        cases.append(["sample", "--model", models, "--char", "a", "--out", out, "--force"])
    return cases


def _cli_tracebacks(tmp: Path, trained: Path, data: list[Path], quick: bool) -> Iterator[dict]:
    from quill.config import env_value

    tmp.mkdir()
    cases = _cli_cases(tmp, trained, data, quick)
    found = sum(_cli_run(args) for args in cases)
    config = tmp / "quill.yaml"  # a binary QUILL_CONFIG
    config.write_bytes(bytes(range(128, 256)))
    before, traceback = env_value("QUILL_CONFIG"), env_value("QUILL_TRACEBACK")
    os.environ.pop("QUILL_TRACEBACK", None)
    os.environ["QUILL_CONFIG"] = str(config)
    try:
        found += _cli_run(["recordings", "list", tmp / "recs"])
    finally:
        os.environ.pop("QUILL_CONFIG", None)
        if before is not None:
            os.environ["QUILL_CONFIG"] = before
        if traceback is not None:
            os.environ["QUILL_TRACEBACK"] = traceback
    yield row("cli_tracebacks", found, "", n=len(cases) + 1, fuzzed="fixed cases, no hypothesis")


# --- the multi-host lab --------------------------------------------------------------------


def _multihost(trained: Path, data: list[Path], tmp: Path, quick: bool) -> Iterator[dict]:
    from quill.bench.multihost import netns_unavailable, trust_figures

    reason = "skipped with --quick" if quick else netns_unavailable()
    figures: dict[str, Any] = {}
    if reason is None:
        model_dir = tmp / "multihost-models"
        shutil.copytree(trained, model_dir)
        try:
            figures = trust_figures(
                model_dir=model_dir, data=data, workdir=tmp / "multihost", progress=log.info
            )
        except Exception as exc:  # the lab could not be built or measured
            log.exception("bench trust: the multi-host lab failed")
            reason = f"the multi-host lab failed: {type(exc).__name__}: {exc}"
    for metric, unit in MULTIHOST.items():
        if reason is not None:
            yield unmeasured(metric, reason, unit)
        else:
            extra = {"where": "multihost"}
            if metric == "failover_failed_queries":
                extra["n"] = figures.get("details", {}).get("failover", {}).get("queries")
            yield row(metric, figures[metric], unit, **extra)


# --- the benchmark -----------------------------------------------------------------------


def run(args: BenchOptions) -> Iterator[dict]:
    quick = bool(getattr(args, "quick", False))
    data = _uji_v1(getattr(args, "data", None))
    tmp = Path(tempfile.mkdtemp(prefix="quill-bench-trust-"))
    try:
        trained = tmp / "trained"  # unsigned: each part gets a copy its own learner signs
        _train(data, CHARS, trained)
        yield from _guarded("forged_snapshots_accepted", lambda: _forged(trained, data, tmp))
        yield from _guarded("duplicate_writes", lambda: _duplicate_writes(tmp))
        yield from _guarded("max_plan_alloc_mb", _plan_alloc, "MB")
        yield from _guarded(
            "cli_tracebacks", lambda: _cli_tracebacks(tmp / "cli", trained, data, quick)
        )
        yield from _multihost(trained, data, tmp, quick)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)

"""`quill up`, `quill learner` and `quill synthesizer`: the services as processes.

`quill up` starts every service module that exists (learner, synthesizer, controller,
recorder, tablet) as its own OS process in embedded mode, waits until each one's liveliness token is
visible ("alive") and then until each one is ready to serve (its `quill/ready/<service>`
token; the synthesizer's letters one by one, the learner's `LoadPlan` saying which letters
are on their way), with a progress bar per service, and says which letters are loaded. On
Ctrl-C / SIGTERM it stops them all (SIGTERM, then SIGKILL after a grace period), leaving no
process behind; children also get SIGTERM if `quill up` itself dies (Linux).
"""

from __future__ import annotations

import contextlib
import importlib.util
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Annotated

import typer
from quill_services.learner.options import DEFAULT_MAX_PER_CHAR, LearnerOptions
from quill_services.synthesizer.options import (
    DEFAULT_NAME,
    DEFAULT_QUEUE,
    DEFAULT_WORKERS,
    SynthOptions,
)

from quill.commands.lazy import command_app
from quill.commands.options import (
    CharsOption,
    DataOption,
    NEstimatorsOption,
    NoKinematicsOption,
    SeedOption,
)
from quill.commands.output import fail, say, service_logging, warn
from quill.config import load_settings
from quill.messages.readiness import LoadPlan
from quill.transport import open_session, watch_alive, watch_ready

UP_SERVICES = ("learner", "synthesizer", "controller", "recorder", "tablet")
STOP_GRACE_S = 20.0

app = command_app()


# --- foreground services -----------------------------------------------------------------


@app.command()
def learner(
    chars: Annotated[
        str | None,
        typer.Option("--chars", show_default=False, help="characters to model (default: all)"),
    ] = None,
    data: DataOption = None,
    model_dir: Annotated[
        Path | None,
        typer.Option(
            "--model-dir", show_default=False, help="snapshot folder (default QUILL_MODEL_DIR)"
        ),
    ] = None,
    n_estimators: NEstimatorsOption = None,
    seed: SeedOption = None,
    no_kinematics: NoKinematicsOption = False,
    max_demos_per_char: Annotated[
        int, typer.Option("--max-demos-per-char", min=1, help="demonstrations kept per character")
    ] = DEFAULT_MAX_PER_CHAR,
) -> int:
    """Run the learner service in the foreground (Ctrl-C stops it)."""
    # here, not at the top: `quill up` starts the services without importing them itself
    from quill_services.learner.service import run as run_learner

    params: dict = {"kinematics": not no_kinematics}
    if n_estimators is not None:
        params["n_estimators"] = n_estimators
    if seed is not None:
        params["random_state"] = seed
    options = LearnerOptions(
        chars=chars,
        data=list(data) if data else None,
        model_dir=model_dir,
        params=params,
        max_demos_per_char=max_demos_per_char,
    )
    service_logging()
    try:
        return run_learner(options)
    except ConnectionError as exc:
        fail(f"learner: {exc}")


@app.command()
def synthesizer(
    name: Annotated[
        str,
        typer.Option(
            "--name",
            help="service name: liveliness token quill/alive/NAME, events quill/events/NAME/...",
        ),
    ] = DEFAULT_NAME,
    workers: Annotated[
        int, typer.Option("--workers", min=1, help="synthesis threads")
    ] = DEFAULT_WORKERS,
    queue: Annotated[
        int, typer.Option("--queue", min=1, help="queries waiting at most (then busy)")
    ] = DEFAULT_QUEUE,
) -> int:
    """Run the synthesizer service in the foreground (Ctrl-C stops it)."""
    from quill_services.synthesizer.service import run as run_synthesizer

    service_logging()
    try:
        return run_synthesizer(SynthOptions(name=name, workers=workers, queue=queue))
    except ConnectionError as exc:
        fail(f"synthesizer: {exc}")


# --- quill up ----------------------------------------------------------------------------


def available(names: tuple[str, ...] | list[str]) -> list[str]:
    """The service modules among `names` that exist in this build (runnable with -m)."""
    return [n for n in names if _runnable(f"quill_services.{n}")]


def _runnable(package: str) -> bool:
    try:
        return importlib.util.find_spec(f"{package}.__main__") is not None
    except ModuleNotFoundError:
        return False


def _die_with_parent() -> None:
    """In the child before exec: get SIGTERM when the parent dies (Linux; elsewhere no-op)."""
    with contextlib.suppress(Exception):
        import ctypes

        ctypes.CDLL(None).prctl(1, signal.SIGTERM)  # PR_SET_PDEATHSIG


def _learner_args(chars: str | None, n_estimators: int | None, no_kinematics: bool) -> list[str]:
    """The `python -m quill_services.learner` options `quill up` passes on."""
    out = ["--chars", chars] if chars else []
    if n_estimators is not None:
        out += ["--n-estimators", str(n_estimators)]
    return out + (["--no-kinematics"] if no_kinematics else [])


class Fleet:
    """Child service processes, started together and stopped together."""

    def __init__(self) -> None:
        self.procs: dict[str, subprocess.Popen] = {}

    def start(self, name: str, extra: list[str]) -> subprocess.Popen:
        env = {**os.environ, "PYTHONUNBUFFERED": "1", "QUILL_MODE": "peer"}  # embedded mode
        proc = subprocess.Popen(
            [sys.executable, "-m", f"quill_services.{name}", *extra],
            env=env,
            start_new_session=True,  # Ctrl-C reaches `quill up` only; it stops the children
            preexec_fn=_die_with_parent,
        )
        self.procs[name] = proc
        say(f"up: started {name} pid={proc.pid}")
        return proc

    def exited(self) -> dict[str, int]:
        return {n: p.returncode for n, p in self.procs.items() if p.poll() is not None}

    def stop(self, grace: float = STOP_GRACE_S) -> dict[str, int]:
        """SIGTERM every child, wait `grace` s, SIGKILL what is left; return exit codes."""
        for proc in self.procs.values():
            if proc.poll() is None:
                with contextlib.suppress(ProcessLookupError):
                    proc.send_signal(signal.SIGTERM)
        deadline = time.monotonic() + grace
        for name, proc in self.procs.items():
            try:
                proc.wait(max(0.0, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                warn(f"up: {name} did not stop in {grace:g} s; killing it")
                proc.kill()
                proc.wait()
        return {n: p.returncode for n, p in self.procs.items()}


def watch_services(names: list[str]):
    """(session, subscriber, alive()): alive() is the set of `names` whose token is visible."""
    session = open_session(load_settings(mode="peer"))
    seen: set[str] = set()
    lock = threading.Lock()

    def on_change(service: str, alive: bool) -> None:
        with lock:
            (seen.add if alive else seen.discard)(service)

    subscriber = watch_alive(session, on_change)
    return session, subscriber, lambda: {n for n in names if n in seen}


class ReadyWatch:
    """What `quill up` shows: readiness tokens, the synthesizer's letters, the learner's plan."""

    def __init__(self, session, names: list[str]) -> None:
        import zenoh.ext as zext

        from quill import keys

        self.names = names
        self.ready: set[str] = set()
        self.letters: set[str] = set()  # the synthesizer serves these
        self.plan: LoadPlan | None = None
        self._lock = threading.Lock()
        self._entities = [
            watch_ready(session, self._on_ready),
            zext.declare_advanced_subscriber(
                session,
                keys.LEARNER_PLAN,
                self._on_plan,
                history=zext.HistoryConfig(detect_late_publishers=True, max_samples=1),
            ),
        ]

    def _on_ready(self, service: str, char: str | None, ready: bool) -> None:
        with self._lock:
            if char is None:
                (self.ready.add if ready else self.ready.discard)(service)
            elif service == "synthesizer":
                (self.letters.add if ready else self.letters.discard)(char)

    def _on_plan(self, sample) -> None:
        with contextlib.suppress(ValueError):
            self.plan = LoadPlan.from_json(sample.payload.to_bytes())

    def coming(self) -> set[str]:
        """Letters the learner holds or will hold (its plan), empty without a plan."""
        plan = self.plan
        return set(plan.coming()) if plan is not None else set()

    def done(self) -> bool:
        """Every service ready and, with a learner, every letter of its plan served."""
        with self._lock:
            if not set(self.names) <= self.ready:
                return False
            if "synthesizer" in self.names and "learner" in self.names:
                plan = self.plan
                return plan is not None and plan.complete and self.coming() <= self.letters
            return True

    def progress(self, name: str) -> tuple[int, int, str]:
        """(done, total, what) of one service's bar."""
        plan, ready = self.plan, name in self.ready
        if name == "learner" and plan is not None:
            held, total = (
                len(plan.by_state("held")),
                len(plan.coming()) + len(plan.by_state("failed")),
            )
            training = "".join(plan.by_state("training"))
            reading = "".join(plan.by_state("loading"))
            what = f"training {training!r}" if training else ("ready" if ready else "loading")
            if reading:
                what = f"reading snapshots {reading}"
            if not plan.complete:
                what = "reading its data"
            return held + len(plan.by_state("failed")), max(total, 1), what
        if name == "synthesizer":
            want = self.coming() or self.letters or {""}
            letters = "".join(sorted(self.letters))
            what = f"letters {letters}" if letters else "waiting for models"
            return len(self.letters & want), max(len(want), 1), what
        return int(ready), 1, "ready" if ready else "starting"

    def close(self) -> None:
        for entity in self._entities:
            with contextlib.suppress(Exception):
                entity.undeclare()


def _wait_up(fleet: Fleet, alive, watch: ReadyWatch, stop: threading.Event, timeout: float) -> str:
    """Progress bars (one per service: starting, alive, ready, its letters) until every
    service is ready and every letter of the learner's plan served: "ready"; or "not_alive" /
    "not_ready" when `timeout` passes first (in each phase; a letter still training extends
    it), "exited" when a service exits, "stopped" on Ctrl-C."""
    from rich.console import Console
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn

    names = watch.names
    deadline = time.monotonic() + timeout
    reported: set[str] = set()
    all_alive = False
    said: dict[str, str] = {}
    console = Console(stderr=True)
    columns = (TextColumn("{task.fields[name]:<12}"), BarColumn(), MofNCompleteColumn())
    with Progress(*columns, TextColumn("{task.description}"), console=console) as bars:
        tasks = {n: bars.add_task("starting", total=1, name=n) for n in names}
        while not stop.is_set():
            if fleet.exited():
                return "exited"
            up = alive()
            for name in sorted(up - reported):
                say(f"up: {name} alive pid={fleet.procs[name].pid}")
            reported |= up
            if not all_alive and up == set(names):
                all_alive, deadline = True, time.monotonic() + timeout
                say(
                    f"up: all {len(names)} services alive ({', '.join(names)}); waiting until ready"
                )
            for name, task in tasks.items():
                done, total, what = watch.progress(name)
                if name not in up and name not in watch.ready:
                    done, what = 0, "starting"
                bars.update(task, completed=done, total=total, description=what)
                if all_alive and not console.is_terminal and said.get(name) != what:
                    say(f"up: {name}: {what} ({done}/{total})")
                    said[name] = what
            if all_alive and watch.done():
                return "ready"
            plan = watch.plan
            if plan is not None and (plan.by_state("training") or plan.by_state("queued")):
                deadline = max(deadline, time.monotonic() + 10.0)  # training is progress
            if time.monotonic() > deadline:
                return "not_ready" if all_alive else "not_alive"
            time.sleep(0.05)
    return "stopped"


@app.command()
def up(
    services: Annotated[
        list[str] | None,
        typer.Option(
            "--services",
            metavar="NAME",
            show_default=False,
            help=f"subset to start (default: every one that exists of {', '.join(UP_SERVICES)})",
        ),
    ] = None,
    chars: CharsOption = None,
    n_estimators: NEstimatorsOption = None,
    no_kinematics: NoKinematicsOption = False,
    ready_timeout: Annotated[
        float,
        typer.Option(
            "--ready-timeout",
            min=0.0,
            help="seconds for every service to come alive, then to be ready (a letter still "
            "training extends the wait)",
        ),
    ] = 120.0,
) -> int:
    """Every service as its own process, embedded mode; Ctrl-C stops them all cleanly."""
    names = available(tuple(services or UP_SERVICES))
    missing = set(services or []) - set(names)
    if missing:
        fail(f"no such service module: {', '.join(sorted(missing))}")
    if not names:
        fail("no service modules found (quill_services.*)")
    started = time.monotonic()
    stop = threading.Event()
    previous = {s: signal.signal(s, lambda *_: stop.set()) for s in (signal.SIGINT, signal.SIGTERM)}
    fleet, session, watch = Fleet(), None, None
    status = 0
    try:
        for name in names:  # before any zenoh thread exists (preexec_fn is not thread-safe)
            fleet.start(
                name, _learner_args(chars, n_estimators, no_kinematics) if name == "learner" else []
            )
        session, subscriber, alive = watch_services(names)
        watch = ReadyWatch(session, names)
        outcome = _wait_up(fleet, alive, watch, stop, ready_timeout)
        if outcome == "ready":
            letters = "".join(sorted(watch.letters)) or "none"
            say(
                f"up: all {len(names)} services ready in {time.monotonic() - started:.1f} s; "
                f"letters loaded: {letters}; Ctrl-C stops them"
            )
        elif outcome == "not_ready":
            late = sorted(set(names) - watch.ready)
            letters = "".join(sorted(watch.letters)) or "none"
            warn(f"up: not ready yet: {', '.join(late) or 'letters'}; letters loaded: {letters}")
        elif outcome in ("not_alive", "exited"):
            late = sorted(set(names) - alive())
            warn(f"up: not alive: {', '.join(late)} (exited: {fleet.exited()})")
            status = 1
        while status == 0 and not stop.wait(0.2):
            if fleet.exited():
                warn(f"up: a service exited: {fleet.exited()}; stopping")
                status = 1
    finally:
        codes = fleet.stop()
        if watch is not None:
            watch.close()
        if session is not None:
            session.close()
        for sig, handler in previous.items():
            signal.signal(sig, handler)
    say(f"up: stopped ({', '.join(f'{n}={c}' for n, c in codes.items())})")
    return status

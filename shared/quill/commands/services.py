"""`quill up`, `quill learner`, `quill synthesizer`, and `quill synth` / `quill teach` (clients).

`quill up` starts every service module that exists (learner, synthesizer, controller,
recorder) as its own OS process in embedded mode, waits until each one's liveliness token is
visible, and on Ctrl-C / SIGTERM stops them all (SIGTERM, then SIGKILL after a grace period),
leaving no process behind; children also get SIGTERM if `quill up` itself dies (Linux).
"""

from __future__ import annotations

import argparse
import contextlib
import importlib.util
import json
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Any

UP_SERVICES = ("learner", "synthesizer", "controller", "recorder")
STOP_GRACE_S = 20.0


def _err(msg: str) -> int:
    print(f"error: {msg}", file=sys.stderr)
    return 2


# --- registration ------------------------------------------------------------------------


def register(sub: argparse._SubParsersAction) -> None:
    """Add the service and client commands (`quill router` lives in quill.transport)."""
    from quill_services.learner.options import add_arguments as learner_arguments
    from quill_services.synthesizer.options import add_arguments as synth_arguments

    up = sub.add_parser("up", help="every service as its own process, embedded; Ctrl-C stops all")
    up.add_argument(
        "--services",
        nargs="+",
        default=None,
        metavar="NAME",
        help=f"subset to start (default: every one that exists of {', '.join(UP_SERVICES)})",
    )
    up.add_argument("--chars", default=None, help="learner: characters to model")
    up.add_argument("--n-estimators", type=int, default=None, help="learner: trees M")
    up.add_argument("--no-kinematics", action="store_true", help="learner: position stage only")
    up.add_argument("--ready-timeout", type=float, default=120.0, help="seconds to come alive")
    up.set_defaults(func=cmd_up)

    learner = sub.add_parser("learner", help="run the learner service in the foreground")
    learner_arguments(learner)
    learner.set_defaults(func=cmd_learner)

    synth = sub.add_parser("synthesizer", help="run the synthesizer service in the foreground")
    synth_arguments(synth)
    synth.set_defaults(func=cmd_synthesizer)

    _register_clients(sub)


def _register_clients(sub: argparse._SubParsersAction) -> None:
    sy = sub.add_parser("synth", help="ask the running synthesizer for letters")
    sy.add_argument("char")
    sy.add_argument("--count", type=int, default=1)
    sy.add_argument("--seed", type=int, default=None)
    sy.add_argument(
        "--deform",
        action="append",
        default=[],
        metavar="KIND=AMOUNT",
        help="a named deformity, e.g. slant=0.5 (repeatable)",
    )
    sy.add_argument("--height-mm", type=float, default=None)
    sy.add_argument("--speed", type=float, default=1.0)
    sy.add_argument("--format", choices=["json", "png"], default="json")
    sy.add_argument("--out", default=None, help="file to write (default stdout for json)")
    sy.add_argument("--timeout", type=float, default=15.0, help="seconds to wait for a reply")
    sy.set_defaults(func=cmd_synth)

    te = sub.add_parser("teach", help="send a demonstration to the running learner")
    te.add_argument("char")
    te.add_argument(
        "--file",
        required=True,
        help="a Demonstration, a Trajectory, `quill sample/synth --format json` output, "
        "or a list of strokes ({x, y[, t]} in mm)",
    )
    te.add_argument("--sample", type=int, default=0, help="which sample of a samples file")
    te.add_argument("--writer", default="unknown")
    te.add_argument("--source", default="file")
    te.add_argument("--timeout", type=float, default=15.0)
    te.set_defaults(func=cmd_teach)


# --- foreground services -----------------------------------------------------------------


def _logging() -> None:
    import logging

    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s %(levelname)s %(message)s")


def cmd_learner(args: argparse.Namespace) -> int:
    from quill_services.learner.options import from_args
    from quill_services.learner.service import run

    from quill.config import ConfigError

    _logging()
    try:
        return run(from_args(args))
    except (ConfigError, ConnectionError) as exc:
        return _err(f"learner: {exc}")


def cmd_synthesizer(args: argparse.Namespace) -> int:
    from quill_services.synthesizer.options import from_args
    from quill_services.synthesizer.service import run

    from quill.config import ConfigError

    _logging()
    try:
        return run(from_args(args))
    except (ConfigError, ConnectionError) as exc:
        return _err(f"synthesizer: {exc}")


# --- clients -----------------------------------------------------------------------------


def cmd_synth(args: argparse.Namespace) -> int:
    from quill.client import QuillClient, RequestError
    from quill.config import ConfigError

    try:
        with QuillClient(timeout=args.timeout) as quill:
            reply = quill.synth(
                args.char, args.deform, args.count, args.seed, args.height_mm, args.speed
            )
    except (RequestError, ConfigError, ConnectionError) as exc:
        code = getattr(exc, "code", "config")
        return _err(f"{code}: {exc}")
    if args.format == "json":
        doc = {
            "char": reply.char,
            "model": {"version": reply.model_version, "hash": reply.model_hash},
            "seed": reply.seed,
            "deform": [d.model_dump() for d in reply.deform],
            "samples": [
                {"strokes": [{"t": s.t, "x": s.x, "y": s.y} for s in tr.strokes]}
                for tr in reply.trajectories
            ],
        }
        text = json.dumps(doc)
        if args.out:
            Path(args.out).write_text(text)
        else:
            print(text)
        return 0
    from quill.plotting import grid, trajectory_xy

    out = Path(args.out or f"{args.char}.png").with_suffix(".png")
    label = f"{args.char!r} v{reply.model_version}" + (f", {args.deform}" if args.deform else "")
    grid([(args.char, [trajectory_xy(t) for t in reply.trajectories])], out, title=label)
    print(f"wrote {out}")
    return 0


def load_demonstration(path: Path, char: str, sample: int, writer: str, source: str):
    """A Demonstration from any of the file shapes `quill teach --file` takes."""
    from quill.client import strokes_of
    from quill.messages.demo import Demonstration

    doc: Any = json.loads(path.read_bytes())
    if isinstance(doc, dict) and doc.get("schema") == Demonstration.SCHEMA:
        demo = Demonstration.model_validate(doc)
        if demo.char != char:
            raise ValueError(f"{path} is a demonstration of {demo.char!r}, not {char!r}")
        return demo
    if isinstance(doc, dict) and "samples" in doc:
        samples = doc["samples"]
        if not 0 <= sample < len(samples):
            raise ValueError(f"{path} has {len(samples)} samples; no sample {sample}")
        doc = samples[sample]
    strokes = doc.get("strokes") if isinstance(doc, dict) else doc
    if not isinstance(strokes, list) or not strokes:
        raise ValueError(f"{path}: no strokes found (a list of {{x, y, t}} objects)")
    return Demonstration(
        char=char,
        strokes=strokes_of(strokes),
        writer=writer,
        source=source,
        time_ns=time.time_ns(),
    )


def cmd_teach(args: argparse.Namespace) -> int:
    from quill.client import QuillClient, RequestError
    from quill.config import ConfigError

    try:
        demo = load_demonstration(Path(args.file), args.char, args.sample, args.writer, args.source)
    except (OSError, ValueError, TypeError) as exc:
        return _err(f"cannot read {args.file}: {exc}")
    try:
        with QuillClient(timeout=args.timeout) as quill:
            ack = quill.send_demo(demo)
    except (RequestError, ConfigError, ConnectionError) as exc:
        return _err(f"{getattr(exc, 'code', 'config')}: {exc}")
    print(json.dumps(ack.to_dict()))
    return 0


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


def _learner_args(args: argparse.Namespace) -> list[str]:
    out = ["--chars", args.chars] if args.chars else []
    if args.n_estimators is not None:
        out += ["--n-estimators", str(args.n_estimators)]
    return out + (["--no-kinematics"] if args.no_kinematics else [])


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
        print(f"up: started {name} pid={proc.pid}", flush=True)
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
                print(f"up: {name} did not stop in {grace:g} s; killing it", file=sys.stderr)
                proc.kill()
                proc.wait()
        return {n: p.returncode for n, p in self.procs.items()}


def watch_services(names: list[str]):
    """(session, subscriber, alive()): alive() is the set of `names` whose token is visible."""
    from quill.config import load_settings
    from quill.transport import open_session, watch_alive

    session = open_session(load_settings(mode="peer"))
    seen: set[str] = set()
    lock = threading.Lock()

    def on_change(service: str, alive: bool) -> None:
        with lock:
            (seen.add if alive else seen.discard)(service)

    subscriber = watch_alive(session, on_change)
    return session, subscriber, lambda: {n for n in names if n in seen}


def _wait_ready(fleet: Fleet, alive, names: list[str], stop: threading.Event, timeout: float):
    """Block until every service is alive (True), one exits, a stop is asked, or timeout."""
    deadline = time.monotonic() + timeout
    reported: set[str] = set()
    while time.monotonic() < deadline and not stop.is_set() and not fleet.exited():
        up = alive()
        for name in sorted(up - reported):
            print(f"up: {name} alive pid={fleet.procs[name].pid}", flush=True)
        reported |= up
        if up == set(names):
            return True
        time.sleep(0.05)
    return False


def cmd_up(args: argparse.Namespace) -> int:
    names = available(tuple(args.services or UP_SERVICES))
    missing = set(args.services or []) - set(names)
    if missing:
        return _err(f"no such service module: {', '.join(sorted(missing))}")
    if not names:
        return _err("no service modules found under services/")
    stop = threading.Event()
    previous = {s: signal.signal(s, lambda *_: stop.set()) for s in (signal.SIGINT, signal.SIGTERM)}
    fleet, session = Fleet(), None
    status = 0
    try:
        for name in names:  # before any zenoh thread exists (preexec_fn is not thread-safe)
            fleet.start(name, _learner_args(args) if name == "learner" else [])
        session, subscriber, alive = watch_services(names)
        if _wait_ready(fleet, alive, names, stop, args.ready_timeout):
            print(f"up: all {len(names)} services alive ({', '.join(names)}); Ctrl-C stops them")
            sys.stdout.flush()
        elif not stop.is_set():
            late = sorted(set(names) - alive())
            print(f"up: not alive: {', '.join(late)} (exited: {fleet.exited()})", file=sys.stderr)
            status = 1
        while status == 0 and not stop.wait(0.2):
            if fleet.exited():
                print(f"up: a service exited: {fleet.exited()}; stopping", file=sys.stderr)
                status = 1
    finally:
        codes = fleet.stop()
        if session is not None:
            session.close()
        for sig, handler in previous.items():
            signal.signal(sig, handler)
    print(f"up: stopped ({', '.join(f'{n}={c}' for n, c in codes.items())})", flush=True)
    return status

"""`quill demo`: the main job, end to end through the running services.

1. load the data and train (or load) a model per demo letter, sigma-lognormal stage included,
   in the demo's own model folder (OUT/models unless --models), so nothing `quill train`
   writes elsewhere changes what the demo serves; a letter the folder lacks (or holds without
   the kinematic stage) is trained, with progress;
2. start learner, synthesizer, controller and recorder as their own processes (embedded Zenoh);
3. ask the synthesizer for natural and deformed letters, as a dialogue manager would;
4. have the simulated Baxter arm write them with learned impedance (controller service);
5. stop the recording once it holds every write's result and event (flush/ack: the stop names
   them, quill.messages.recorder.RecordedMark), read it back; draw human / synthesized /
   deformed / inked letters. The arm writes in real time while it is recorded, so the
   recording (and `quill replay`) shows each letter as long as the robot took.
"""

from __future__ import annotations

import os
import time
from pathlib import Path
from typing import Annotated

import numpy as np
import typer
from mcap.reader import make_reader

from quill import keys, model_store, train_store
from quill.client import QuillClient, new_request_id
from quill.commands.lazy import command_app
from quill.commands.options import (
    CharsOption,
    DataOption,
    ForceOption,
    OutDirOption,
    SeedOption,
    refuse_overwrite,
)
from quill.commands.output import fail, say, working
from quill.commands.services import Fleet, watch_services
from quill.datasets import NoDataError, load_paths
from quill.messages.controller import Placement, WriteRequest, WriteResult
from quill.messages.recorder import RecordedMark, RecorderControl, RecorderStatus
from quill.plotting import grid, sample_xy, trajectory_xy
from quill.training import select, train
from quill.transport import request, watch_ready

DEMO_CHARS = "abdeg"
DEFORMED = (
    ("slant", 0.7),
    ("continuity", 0.8),
    ("proportion", 0.8),
    ("curvature", -0.8),
    ("placement", 0.8),
)
SERVICES = ("learner", "synthesizer", "controller", "recorder")
HEIGHT_MM = 30.0
MAX_PER_CHAR = 200  # demonstrations per demo letter (UNIPEN has ~1,500 of each)
LETTERS_TIMEOUT_S = 300.0  # for the synthesizer to serve every demo letter

DemoModelsOption = Annotated[
    Path | None,
    typer.Option(
        "--models",
        "--model",
        metavar="DIR",
        show_default=False,
        help="the demo's model folder (default OUT/models; QUILL_MODEL_DIR is not used, so "
        "the models of `quill train` never change the demo); letters it lacks are trained",
    ),
]


def _say(msg: str) -> None:
    say(f"demo: {msg}")


def demo_model_dir(models: Path | None, out: Path) -> Path:
    """The demo's model folder: `--models`, else OUT/models (never QUILL_MODEL_DIR)."""
    return models if models is not None else out / "models"


def missing_letters(model_dir: Path, chars: str) -> str:
    """The letters of `chars` the folder lacks or holds without the kinematic stage."""
    if not model_dir.is_dir():
        return chars
    with working(f"demo: reading the models in {model_dir}"):
        have, _ = model_store.load_dir(model_dir)
    return "".join(c for c in chars if c not in have or not have[c].model.kinematics_)


def _train_missing(samples, chars: str, model_dir: Path) -> None:
    todo = missing_letters(model_dir, chars)
    if todo:
        _say(f"training {len(todo)} letters ({todo}) with the sigma-lognormal stage ...")
        out = train(
            _subset(select(samples, todo), MAX_PER_CHAR),
            {"kinematics": True},
            reader_samples=samples,  # every letter teaches the legibility guard
            n_jobs=None,  # every core
        )
        for char, payload in out.snapshots.items():
            train_store.save(model_dir, char, out.training[char])
            model_store.save(model_dir, payload, char)


def _subset(samples, n: int, seed: int = 0):
    """At most n samples per character, drawn reproducibly (keeps the demo's training short)."""
    rng = np.random.default_rng(seed)
    out = []
    for char in sorted({s.char for s in samples}):
        mine = [s for s in samples if s.char == char]
        keep = rng.permutation(len(mine))[:n]
        out.extend(mine[i] for i in sorted(keep))
    return out


def _start(fleet, model_dir: Path, rec_dir: Path, timeout: float = 120.0) -> None:
    os.environ["QUILL_MODEL_DIR"] = str(model_dir)
    os.environ["QUILL_RECORDINGS_DIR"] = str(rec_dir)
    for name in SERVICES:
        fleet.start(name, [])
    session, _sub, alive = watch_services(list(SERVICES))
    _say("waiting for the services to come up (each loads its libraries and models) ...")
    deadline = time.monotonic() + timeout
    while alive() != set(SERVICES):
        if fleet.exited() or time.monotonic() > deadline:
            raise RuntimeError(
                f"services not alive: {set(SERVICES) - alive()} (exited: {fleet.exited()})"
            )
        time.sleep(0.1)
    session.close()
    _say(f"services alive: {', '.join(SERVICES)}")


def _wait_letters(client, chars: str, timeout: float = LETTERS_TIMEOUT_S) -> None:
    """Until the synthesizer serves every letter (its readiness tokens), saying each one."""
    served: set[str] = set()
    watcher = watch_ready(
        client.session,
        lambda svc, char, up: served.add(char) if svc == "synthesizer" and up and char else None,
    )
    try:
        deadline, said = time.monotonic() + timeout, ""
        while not set(chars) <= served:
            now = "".join(c for c in chars if c in served)
            if now != said:
                waiting = "".join(c for c in chars if c not in served)
                _say(f"synthesizer serves {now or 'nothing yet'} (waiting for {waiting})")
                said = now
            if time.monotonic() > deadline:
                late = "".join(c for c in chars if c not in served)
                why = ""
                try:
                    client.synth(late[0], timeout=5.0)
                except Exception as exc:  # noqa: BLE001 - what the synthesizer says of it
                    why = f": {exc}"
                raise RuntimeError(f"no model of {late} served after {timeout:g} s{why}")
            time.sleep(0.1)
    finally:
        watcher.undeclare()
    _say(f"synthesizer serves every letter: {chars}")


def _write(client, traj, slot: int):
    place = Placement(x_mm=12.0 + 50.0 * (slot % 4), y_mm=88.0 - 70.0 * (slot // 4 % 2))
    req = WriteRequest(request_id=new_request_id(), trajectory=traj, placement=place)
    return request(client.session, keys.controller("write"), req, WriteResult, timeout=300.0)


def stop_marks(request_ids: list[str]) -> list[RecordedMark]:
    """What a recording must hold before it stops: each write's result and its event."""
    return [
        RecordedMark(key=keys.controller("result"), request_ids=request_ids),
        RecordedMark(key=keys.event("controller", "write"), request_ids=request_ids),
    ]


def _recording(client, request_ids: list[str]) -> str:
    st = request(
        client.session,
        keys.RECORDER_CONTROL,
        RecorderControl(action="stop", after=stop_marks(request_ids), wait_s=10.0),
        RecorderStatus,
        timeout=30.0,
    )
    if st.missing:
        _say(f"the recording lacks {'; '.join(st.missing)}")
    return st.path or (st.files[-1] if st.files else "")


def _read_back(path: str) -> tuple[int, int]:
    with open(path, "rb") as fh:
        summary = make_reader(fh).get_summary()
    stats = summary.statistics if summary else None
    return (stats.message_count, len(summary.channels)) if stats else (0, 0)


app = command_app()


@app.command()
def demo(
    data: DataOption = None,
    models: DemoModelsOption = None,
    out: OutDirOption = Path("out/demo"),
    chars: CharsOption = DEMO_CHARS,
    seed: SeedOption = 7,
    force: ForceOption = False,
) -> None:
    """The main job, end to end through the running services: train (or load) a model per
    letter, start the four services, synthesize natural and deformed letters, have the
    simulated arm write them, read the recording back and draw everything to OUT/demo.png."""
    model_dir = demo_model_dir(models, out)
    refuse_overwrite(out / "demo.png", force=force)
    seed = 7 if seed is None else seed
    try:
        with working("demo: reading the data"):
            samples = load_paths(data).samples
    except (NoDataError, FileNotFoundError) as exc:
        fail(str(exc))
    # The paper's data (UJI) when it is there: mixing datasets mixes pen resolutions and styles.
    samples = [s for s in samples if s.source.startswith("uji")] or samples
    wanted = chars or DEMO_CHARS
    chars = "".join(c for c in wanted if any(s.char == c for s in samples))
    if not chars:
        fail(f"the data has none of {wanted!r}")
    _train_missing(samples, chars, model_dir)
    fleet = Fleet()
    try:
        _start(fleet, model_dir.resolve(), (out / "recordings").resolve())
        with QuillClient() as client:
            _wait_letters(client, chars)
            natural = [
                client.synthesize(c, seed=seed, height_mm=HEIGHT_MM, cov=True)[0] for c in chars
            ]
            deformed = [
                client.synthesize(c, deform={k: a}, seed=seed, height_mm=HEIGHT_MM, cov=True)[0]
                for c, (k, a) in zip(chars, DEFORMED * len(chars), strict=False)
            ]
            _say(f"synthesized {len(natural)} natural and {len(deformed)} deformed letters")
            results = []
            for i, traj in enumerate(natural + deformed):
                res = _write(client, traj, i)
                results.append(res)
                _say(
                    f"arm wrote {traj.char!r}: ok={res.ok} ink RMS {res.ink_rms_mm or 0:.3f} mm, "
                    f"force in band {res.force_in_band_share or 0:.0%}, rtf {res.rtf:.1f}"
                )
            rec = _recording(client, [r.request_id for r in results])
    except Exception as exc:  # noqa: BLE001 - report, then stop every service
        fail(str(exc), exit_code=1)
    finally:
        fleet.stop()
    n_msgs, n_channels = _read_back(rec) if rec else (0, 0)
    _say(f"recording {rec}: {n_msgs} messages on {n_channels} channels")
    human = [sample_xy(next(s for s in samples if s.char == c)) for c in chars]

    def ink(res):
        return [np.column_stack([s.x, s.y]) for s in res.ink] or [np.zeros((2, 2))]

    n = len(chars)
    labels = [f"{k} {a:+g}" for k, a in DEFORMED[:n]]
    path = grid(
        [
            ("human", human),
            ("quill", [trajectory_xy(t) for t in natural]),
            ("deformed", [trajectory_xy(t) for t in deformed]),
            ("Baxter ink", [ink(r) for r in results[:n]]),
            ("Baxter ink, deformed", [ink(r) for r in results[n:]]),
        ],
        out / "demo.png",
        colors=["#444444", "#1b4f9c", "#b5361c", "#1b2a49", "#7a1f10"],
        title="quill demo: human, synthesized, deformed, and written by the Baxter arm\n"
        "deformed: " + ", ".join(labels),
    )
    ok = sum(r.ok for r in results)
    _say(f"{ok}/{len(results)} letters written; picture {path}")
    if ok < len(results) or n_msgs == 0:
        raise typer.Exit(1)

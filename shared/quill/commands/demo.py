"""`quill demo`: the main job, end to end through the running services.

1. load the data and train (or load) a model per demo letter, sigma-lognormal stage included;
2. start learner, synthesizer, controller and recorder as their own processes (embedded Zenoh);
3. ask the synthesizer for natural and deformed letters, as a dialogue manager would;
4. have the simulated Baxter arm write them with learned impedance (controller service);
5. stop the recording and read it back; draw human / synthesized / deformed / inked letters.
"""

from __future__ import annotations

import os
import time
from pathlib import Path

import numpy as np
import typer
from mcap.reader import make_reader

from quill import keys, model_store
from quill.client import QuillClient, new_request_id
from quill.commands.lazy import command_app
from quill.commands.options import (
    CharsOption,
    DataOption,
    ForceOption,
    ModelOption,
    OutDirOption,
    SeedOption,
    refuse_overwrite,
)
from quill.commands.options import model_dir as resolve_model_dir
from quill.commands.output import fail, say
from quill.commands.services import Fleet, watch_services
from quill.datasets import NoDataError, load_paths
from quill.messages.controller import Placement, WriteRequest, WriteResult
from quill.messages.recorder import RecorderControl, RecorderStatus
from quill.plotting import grid, sample_xy, trajectory_xy
from quill.training import select, train
from quill.transport import request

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


def _say(msg: str) -> None:
    say(f"demo: {msg}")


def _train_missing(samples, chars: str, model_dir: Path) -> None:
    have, _ = model_store.load_dir(model_dir)
    todo = "".join(c for c in chars if c not in have or not have[c].model.kinematics_)
    if todo:
        _say(f"training {len(todo)} letters ({todo}) with the sigma-lognormal stage ...")
        out = train(
            _subset(select(samples, todo), MAX_PER_CHAR),
            {"kinematics": True},
            reader_samples=samples,  # every letter teaches the legibility guard
            n_jobs=None,  # every core
        )
        for char, payload in out.snapshots.items():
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
    deadline = time.monotonic() + timeout
    while alive() != set(SERVICES):
        if fleet.exited() or time.monotonic() > deadline:
            raise RuntimeError(
                f"services not alive: {set(SERVICES) - alive()} (exited: {fleet.exited()})"
            )
        time.sleep(0.1)
    session.close()
    _say(f"services alive: {', '.join(SERVICES)}")


def _wait_models(client, chars: str, timeout: float = 60.0) -> dict:
    deadline = time.monotonic() + timeout
    while True:
        try:
            have = client.models(timeout=5.0)
        except Exception:  # noqa: BLE001 - the synthesizer may not answer yet
            have = {}
        if all(c in have for c in chars):
            return have
        if time.monotonic() > deadline:
            raise RuntimeError(f"synthesizer holds only {sorted(have)} after {timeout:g} s")
        time.sleep(0.2)


def _write(client, traj, slot: int):
    place = Placement(x_mm=12.0 + 50.0 * (slot % 4), y_mm=88.0 - 70.0 * (slot // 4 % 2))
    req = WriteRequest(request_id=new_request_id(), trajectory=traj, placement=place)
    return request(client.session, keys.controller("write"), req, WriteResult, timeout=300.0)


def _recording(client) -> str:
    st = request(
        client.session,
        keys.RECORDER_CONTROL,
        RecorderControl(action="stop"),
        RecorderStatus,
        timeout=30.0,
    )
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
    models: ModelOption = None,
    out: OutDirOption = Path("out/demo"),
    chars: CharsOption = DEMO_CHARS,
    seed: SeedOption = 7,
    force: ForceOption = False,
) -> None:
    """The main job, end to end through the running services: train (or load) a model per
    letter, start the four services, synthesize natural and deformed letters, have the
    simulated arm write them, read the recording back and draw everything to OUT/demo.png."""
    model_dir = resolve_model_dir(models)
    refuse_overwrite(out / "demo.png", force=force)
    seed = 7 if seed is None else seed
    try:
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
            _wait_models(client, chars)
            natural = [client.synthesize(c, seed=seed, height_mm=HEIGHT_MM)[0] for c in chars]
            deformed = [
                client.synthesize(c, deform={k: a}, seed=seed, height_mm=HEIGHT_MM)[0]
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
            rec = _recording(client)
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

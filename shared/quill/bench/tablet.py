"""`quill bench tablet`: tutor and replay pages in headless Chromium against the five services.

`TabletStack` starts learner, synthesizer, controller (real time), recorder and the tablet
gateway as their own processes on private loopback ports (the browser tests use it too);
`browser()` launches Debian's Chromium through Playwright (never a downloaded browser).
Metrics: `tablet_request_to_first_ink_ms` (the page's Ask click to the first ink point drawn,
p50 over 20 requests), `lost_events` (ink points the arm laid, by its results, minus those the
page drew, over those 20 letters, recorded), `correction_to_new_version_s` (Send-as-correction
click to the page showing the new model version, a UJI letter) and
`replay_duration_error_share` (the replay page playing the recorded letters at speed 1:
|replayed - recorded| / recorded duration of each letter, worst letter).
"""

from __future__ import annotations

import contextlib
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
import urllib.request
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np

from quill.benchmark import BenchOptions, row
from quill.ports import free_port_range

CHROMIUM = "/usr/bin/chromium"
CHROMIUM_ARGS = [
    "--no-sandbox",
    "--disable-gpu",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--no-first-run",
]
SERVICES = ("learner", "synthesizer", "controller", "recorder", "tablet")
TRAIN_PARAMS = {"kinematics": True, "n_estimators": 4, "random_state": 0}
N_REQUESTS, N_REQUESTS_QUICK = 20, 5

__all__ = ["CHROMIUM", "CHROMIUM_ARGS", "TabletStack", "browser", "draw_letter", "run"]


class TabletStack:
    """The five services as child processes on their own loopback ports (module doc)."""

    def __init__(self, model_dir: Path, work: Path, env: dict[str, str] | None = None) -> None:
        self.work = Path(work)
        self.recordings = self.work / "recordings"
        self.port = free_port_range(1)
        base = {k: v for k, v in (env or os.environ).items() if not k.startswith("QUILL_")}
        data = (env or os.environ).get("QUILL_DATA", "")
        self.env = {
            **base,
            "PYTHONUNBUFFERED": "1",
            "QUILL_MODE": "peer",
            "QUILL_PORT_BASE": str(free_port_range(10)),
            "QUILL_PEER_SLOTS": "10",
            "QUILL_MODEL_DIR": str(model_dir),
            "QUILL_RECORDINGS_DIR": str(self.recordings),
            **({"QUILL_DATA": data} if data else {}),
        }
        self.procs: dict[str, subprocess.Popen] = {}
        self.url = f"http://127.0.0.1:{self.port}"

    def _args(self, name: str) -> list[str]:
        extra = {
            "learner": ["--n-estimators", str(TRAIN_PARAMS["n_estimators"])],
            "controller": ["--realtime"],
            "tablet": ["--port", str(self.port)],
        }
        return ["-m", f"quill_services.{name}", *extra.get(name, [])]

    def start(self, timeout: float = 180.0) -> TabletStack:
        self.work.mkdir(parents=True, exist_ok=True)
        for name in SERVICES:
            log = open(self.work / f"{name}.log", "w")  # noqa: SIM115 - the child owns it
            self.procs[name] = subprocess.Popen(
                [sys.executable, *self._args(name)],
                env=self.env,
                stdout=log,
                stderr=subprocess.STDOUT,
                stdin=subprocess.DEVNULL,
            )
        self.wait_alive(timeout)
        return self

    def wait_alive(self, timeout: float) -> None:
        from quill.config import load_settings
        from quill.transport import alive_services, open_session, wait_until

        session = open_session(load_settings(self.env))
        try:
            ok = wait_until(
                lambda: set(SERVICES) <= alive_services(session, 0.5) or bool(self.exited()),
                timeout,
                interval=0.2,
            )
        finally:
            session.close()
        if not ok or self.exited():
            raise RuntimeError(f"services not alive (exited: {self.exited()}); logs in {self.work}")

    def exited(self) -> dict[str, int]:
        return {n: p.returncode for n, p in self.procs.items() if p.poll() is not None}

    def client(self):
        from quill.client import QuillClient
        from quill.config import load_settings

        return QuillClient(load_settings(self.env), timeout=15.0)

    def recorder(self, action: str) -> Any:
        """Start, stop or rotate the recording; the recorder's status."""
        from quill import keys
        from quill.messages.recorder import RecorderControl, RecorderStatus
        from quill.transport import request

        with self.client() as client:
            return request(
                client.session,
                keys.RECORDER_CONTROL,
                RecorderControl(action=action),
                RecorderStatus,
                timeout=30.0,
            )

    def get_json(self, path: str) -> Any:
        with urllib.request.urlopen(self.url + path, timeout=10) as res:  # noqa: S310 - loopback
            return json.loads(res.read())

    def stop(self, kill: bool = False) -> None:
        """SIGTERM every service (SIGKILL with `kill`), wait for them all."""
        for proc in self.procs.values():
            if proc.poll() is None:
                (proc.kill if kill else proc.terminate)()
        for proc in self.procs.values():
            try:
                proc.wait(20)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()

    def __enter__(self) -> TabletStack:
        return self.start()

    def __exit__(self, *_exc: object) -> None:
        self.stop()


@contextlib.contextmanager
def browser() -> Iterator[Any]:
    """Headless Debian Chromium through Playwright (no browser is ever downloaded)."""
    from playwright.sync_api import sync_playwright

    with sync_playwright() as pw:
        b = pw.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS, headless=True)
        try:
            yield b
        finally:
            b.close()


def draw_letter(page, strokes: list[dict], steps: int = 3) -> int:
    """Draw `strokes` (Trajectory strokes in mm) on the child's canvas with real pointer input
    (the mouse of the browser's input pipeline); returns the number of moves."""
    box = page.locator("#child").bounding_box()
    xs = np.concatenate([s["x"] for s in strokes])
    ys = np.concatenate([s["y"] for s in strokes])
    span = max(np.ptp(xs), np.ptp(ys), 1e-6)
    scale = 0.7 * min(box["width"], box["height"]) / span
    moves = 0
    for s in strokes:
        px = box["x"] + 0.15 * box["width"] + (np.asarray(s["x"]) - xs.min()) * scale
        py = box["y"] + 0.85 * box["height"] - (np.asarray(s["y"]) - ys.min()) * scale
        idx = np.linspace(0, len(px) - 1, min(len(px), 30)).round().astype(int)
        page.mouse.move(float(px[0]), float(py[0]))
        page.mouse.down()
        for i in idx[1:]:
            page.mouse.move(float(px[i]), float(py[i]), steps=steps)
            moves += steps
        page.mouse.up()
    return moves


def ask(
    page,
    char: str,
    deform: dict[str, float] | None = None,
    seed: int | None = None,
    write: bool = True,
) -> str:
    """Fill the ask form, click Ask; the request id the page made."""
    page.fill("#char", char)
    page.set_checked("#write", write)
    for kind in page.eval_on_selector_all(
        ".deform input[type=checkbox]", "els => els.map(e => e.id)"
    ):
        page.set_checked(f"#{kind}", False)
    for kind, amount in (deform or {}).items():
        page.fill(f"#amt-{kind}", str(amount))
        page.set_checked(f"#on-{kind}", True)
    page.fill("#seed", "" if seed is None else str(seed))
    before = page.evaluate("Object.keys(tablet.metrics.askedAt).length")
    page.click("#ask")
    page.wait_for_function(f"Object.keys(tablet.metrics.askedAt).length > {before}")
    return page.evaluate("tablet.current")


def wait_written(page, rid: str, timeout_s: float = 60.0) -> dict:
    page.wait_for_function(
        f"tablet.metrics.written[{rid!r}] || "
        f"tablet.metrics.errors.some(e => e.request_id === {rid!r})",
        timeout=timeout_s * 1000,
    )
    return page.evaluate(f"tablet.metrics.written[{rid!r}] || null")


def _train(model_dir: Path, data: list[str] | None, chars: str) -> None:
    from quill import model_store
    from quill.datasets import load_paths
    from quill.training import select, train

    samples = [s for s in load_paths(data).samples if s.source.startswith("uji")]
    out = train(select(samples, chars), TRAIN_PARAMS, progress=False)
    for char, payload in out.snapshots.items():
        model_store.save(model_dir, payload, char)


def uji_paths(data: list[str] | None) -> list[str]:
    """The UJI v1 folder(s) under the given (or configured) data: the letters the bench's
    models are trained on and the learner retrains them on (with UNIPEN beside it, a retrain
    of 'a' would fit 3700 more letters than the model it replaces was trained on)."""
    from quill.datasets import resolve_paths

    out = []
    for base in resolve_paths(data):
        for folder in (base, base / "uji-v1"):
            if folder.is_dir() and any(folder.glob("UJIpenchars-w*")):
                out.append(str(folder))
                break
    if not out:
        raise FileNotFoundError(f"no UJI v1 files (UJIpenchars-w*) under {data or 'QUILL_DATA'}")
    return out


def run(options: BenchOptions) -> Iterator[dict[str, Any]]:
    n = N_REQUESTS_QUICK if options.quick else N_REQUESTS
    work = Path(tempfile.mkdtemp(prefix="quill-bench-tablet-"))
    say = (lambda _m: None) if options.json else (lambda m: print(f"bench tablet: {m}", flush=True))
    try:
        say("training UJI a, b (4 trees) ...")
        uji = uji_paths(options.data)
        _train(work / "models", uji, "ab")
        say("starting the five services ...")
        env = {**os.environ, "QUILL_DATA": os.pathsep.join(uji)}
        with TabletStack(work / "models", work / "stack", env) as stack, browser() as b:
            page = b.new_page(viewport={"width": 1400, "height": 1000})
            page.goto(stack.url + "/")
            page.wait_for_function("tablet.hello && tablet.hello.models.length >= 2")
            stack.recorder("rotate")
            latencies, motion, letters, lost, drawn_total, laid_total = [], [], [], 0, 0, 0
            for i in range(n):
                rid = ask(page, "ab"[i % 2], {"slant": 0.5} if i % 3 == 2 else None, seed=i)
                written = wait_written(page, rid)
                m = page.evaluate(
                    f"[tablet.metrics.askedAt[{rid!r}], tablet.metrics.firstInkAt[{rid!r}],"
                    f" tablet.metrics.inkPoints[{rid!r}] || 0, tablet.metrics.firstPenAt[{rid!r}],"
                    f" tablet.metrics.letterAt[{rid!r}]]"
                )
                if written is None or m[1] is None:
                    lost += 1
                    continue
                latencies.append(m[1] - m[0])
                motion.append(m[3] - m[0])
                letters.append(m[4] - m[0])
                drawn_total += m[2]
                laid_total += written["ink_points"]
                say(f"letter {i + 1}/{n}: first ink {m[1] - m[0]:.0f} ms")
            status = stack.recorder("rotate")
            lost += laid_total - drawn_total
            name = Path(status.files[-1] if status.files else status.path).name
            recorded = stack.get_json(f"/api/recordings/{name}")["messages"]
            rec_ink = sum(len(d["x"]) for _t, k, d in recorded if k == "quill/controller/ink")
            rec_results = sum(1 for _t, k, _d in recorded if k == "quill/controller/result")
            lost_recorded = max(0, laid_total - rec_ink) + max(0, len(latencies) - rec_results)
            robot_first: dict[str, float] = {}  # write id -> its first ink, robot time (s)
            for _t, k, d in recorded:
                if k == "quill/controller/ink" and d["t"]:
                    rid = d["request_id"]
                    robot_first[rid] = min(robot_first.get(rid, np.inf), float(d["t"][0]))
            robot_ms = sorted(1e3 * v for v in robot_first.values())[1:]  # not the first letter's
            yield row(
                "tablet_request_to_first_ink_ms",
                round(float(np.median(latencies)), 1) if latencies else float("nan"),
                "ms",
                n=len(latencies),
                p90=round(float(np.percentile(latencies, 90)), 1) if latencies else None,
                target=150,
                letter_p50_ms=round(float(np.median(letters)), 1) if letters else None,
                first_pen_state_p50_ms=round(float(np.median(motion)), 1) if motion else None,
                approach_p50_ms=(
                    round(float(np.median(np.subtract(latencies, motion))), 1) if motion else None
                ),
                robot_first_ink_p50_ms=round(float(np.median(robot_ms)), 1) if robot_ms else None,
                note="click to first ink drawn includes the arm's approach to the sheet, in "
                "real time, from its rest 2 mm above the mean start of the recent letters, "
                "each letter within a quarter of its height (7.5 mm) of its place (letters "
                "alternate a, b); letter: "
                "click to the synthesized letter on the page; "
                "first_pen_state: click to the arm's first state on the page (synthesis, "
                "planning and the IK check before it); approach: first state to first ink; "
                "robot_first_ink: the write's start to its first ink in the robot's own time "
                "(the arm's approach as planned and simulated, letters 2..n)",
            )
            yield row(
                "lost_events",
                int(lost + lost_recorded) if latencies else None,
                "",
                letters=n,
                ink_points_laid=laid_total,
                ink_points_drawn=drawn_total,
                ink_points_recorded=rec_ink,
                results_recorded=rec_results,
                note="ink points the arm laid (by its results) that the page did not draw or "
                "the recording lacks, plus write results missing from the recording",
            )
            # correction -> new model version shown, on the last letter asked
            page.fill("#char", "a")
            letter = page.evaluate(
                "[...tablet.letters.values()].reverse()"
                ".find(e => e.letter && e.letter.char === 'a').letter"
            )
            seconds = []
            for _ in range(2 if options.quick else 4):  # the first also fits the learner's guard
                page.click("#clear")
                draw_letter(page, letter["trajectory"]["strokes"])
                before = page.evaluate("tablet.versions['a'] || 0")
                answers = page.evaluate("Object.keys(tablet.metrics.answers).length")
                t0 = time.perf_counter()
                page.click("#send")
                page.wait_for_function(
                    f"Object.keys(tablet.metrics.answers).length > {answers}", timeout=30_000
                )
                answer = page.evaluate("Object.values(tablet.metrics.answers).at(-1)")
                if not answer["accepted"]:
                    raise RuntimeError(f"the learner refused the correction: {answer['reason']}")
                page.wait_for_function(f"(tablet.versions['a'] || 0) > {before}", timeout=600_000)
                seconds.append(time.perf_counter() - t0)
                say(f"correction -> new version {seconds[-1]:.2f} s")
            yield row(
                "correction_to_new_version_s",
                round(float(np.median(seconds[1:])), 3),
                "s",
                n=len(seconds) - 1,
                max=round(max(seconds[1:]), 3),
                first_s=round(seconds[0], 3),
                target=3,
                note="median after the first; the first retrain also fits the learner's "
                "legibility guard on all of its data (UJI v1) and fills its extraction memo "
                "(first_s)",
            )
            # replay the recorded tutor session
            replay = b.new_page(viewport={"width": 1200, "height": 800})
            replay.goto(stack.url + "/replay")
            replay.wait_for_selector(f"#files option[value='{name}']")
            replay.select_option("#files", name)
            replay.wait_for_function(f"document.body.dataset.loaded === {name!r}")
            first = replay.evaluate("Math.min(...Object.values(replay.letters).map(L => L.first))")
            replay.evaluate(f"replay.seek({max(0.0, first - 0.2)})")
            say("replaying the session at speed 1 ...")
            replay.click("#play")
            replay.wait_for_function("document.body.dataset.finished === '1'", timeout=600_000)
            stats = replay.evaluate("replay.stats")
            errors = [r["error_share"] for r in stats["letters"]]
            recorded_errors = [r["recorded_error_share"] for r in stats["letters"]]
            yield row(
                "replay_duration_error_share",
                round(max(errors), 4) if errors else float("nan"),
                "",
                letters=len(errors),
                median=round(float(np.median(errors)), 4) if errors else None,
                vs_recorded_max=round(max(recorded_errors), 4) if errors else None,
                target=0.02,
                note="worst letter: |page's wall time from its first to last ink - the ink's "
                "duration in the robot's time| / the latter; vs_recorded: against the "
                "recording's log times",
            )
    finally:
        shutil.rmtree(work, ignore_errors=True)

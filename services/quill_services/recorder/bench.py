"""`quill bench recorder`: sustained recording rate, losses, size per message, SIGKILL loss,
and a recorded session of letters: lost events and replay timing.

A recorder process (`python -m quill_services.recorder`) and a separate publisher process (this
module run as `python -m quill_services.recorder.bench publish ...`) talk over embedded zenoh on a
free loopback port range. The publisher sends numbered 200-byte `quill.RecorderProbe` messages
with congestion control BLOCK; the MCAP file is then read back with mcap's reader.

The session: a recorder and a controller process (default pace: real time while recorded);
this process writes 20 letters (5 with --quick) one after another, as a tutor session would,
stops the recording with the flush/ack marks (each write's result and event), and reads the
file back: `lost_events` = results and write events missing from it. Then `quill replay` at
speed 1 republishes the pen states and `replay_duration_error_share` = |replayed - real| / real
duration of a letter (worst letter; real = the robot's own duration of it), with the recorded
one beside it. Progress goes to stderr.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import tempfile
import time
from collections.abc import Iterator
from pathlib import Path

from mcap.reader import make_reader
from quill.benchmark import BenchOptions
from quill.ports import free_port_range

PROBE_KEY = "quill/bench/probe"
MSG_BYTES = 200
_TEMPLATE = '{"schema":"quill.RecorderProbe","schema_version":1,"seq":%d,"sent_ns":%d,"pad":"%s"}'


def probe_payload(seq: int, sent_ns: int, size: int = MSG_BYTES) -> bytes:
    """A RecorderProbe JSON payload padded to `size` bytes."""
    bare = len(_TEMPLATE % (seq, sent_ns, ""))
    return (_TEMPLATE % (seq, sent_ns, "x" * max(0, size - bare))).encode()


def bench_env(folder: Path, port_base: int) -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if not k.startswith("QUILL_")}
    env.update(
        QUILL_MODE="peer",
        QUILL_PORT_BASE=str(port_base),
        QUILL_PEER_SLOTS="4",
        QUILL_RECORDINGS_DIR=str(folder),
    )
    return env


# --- publisher (child process) -------------------------------------------------------------


def _send(pub, seconds: float, rate: float, size: int) -> tuple[int, float]:
    """Put numbered probes for `seconds` (paced at `rate`/s unless 0); (count, elapsed)."""
    put, seq = pub.put, 0
    start = time.monotonic()
    end = start + seconds
    while (now := time.monotonic()) < end:
        if rate > 0 and seq > (now - start) * rate:
            time.sleep(0.0005)
            continue
        put(probe_payload(seq, time.time_ns(), size))
        seq += 1
    return seq, time.monotonic() - start


def _confirm(session) -> int:
    """Ask the recorder for its status: answered only once every sample received before the
    query is written, so nothing is left in flight. Returns its drop count."""
    from quill import keys
    from quill.messages.recorder import RecorderControl, RecorderStatus
    from quill.transport import request

    control = RecorderControl(action="status")
    return request(session, keys.RECORDER_CONTROL, control, RecorderStatus, timeout=120).dropped


def publish(seconds: float, rate: float, size: int, confirm: bool) -> dict:
    """Publish probes (BLOCK congestion control); return what was sent."""
    import zenoh
    from quill.transport import ServiceRunner, wait_matching

    with ServiceRunner("bench-publisher", signals=False) as runner:
        block = zenoh.CongestionControl.BLOCK
        pub = runner.session.declare_publisher(PROBE_KEY, congestion_control=block)
        if not wait_matching(pub, 30.0):
            raise RuntimeError("no recorder subscribed within 30 s")
        time.sleep(0.2)  # let the recorder's other subscriptions settle too
        first_ns = time.time_ns()
        sent, elapsed = _send(pub, seconds, rate, size)
        dropped = _confirm(runner.session) if confirm else None
    return {"sent": sent, "elapsed_s": elapsed, "first_ns": first_ns, "recorder_dropped": dropped}


# --- orchestration ---------------------------------------------------------------------------


def _spawn(args: list[str], env: dict[str, str]) -> subprocess.Popen:
    return subprocess.Popen(
        [sys.executable, *args],
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.DEVNULL,
        text=True,
    )


def _publisher(
    env: dict[str, str], seconds: float, rate: float, confirm: bool = True
) -> subprocess.Popen:
    args = ["publish", str(seconds), str(rate), str(MSG_BYTES), "confirm" if confirm else "-"]
    return _spawn(["-m", "quill_services.recorder.bench", *args], env)


def _result(proc: subprocess.Popen, timeout: float) -> dict:
    out, _ = proc.communicate(timeout=timeout)
    lines = [line for line in out.splitlines() if line.startswith("{")]
    if proc.returncode != 0 or not lines:
        raise RuntimeError(f"bench publisher failed (exit {proc.returncode})")
    return json.loads(lines[-1])


def _stop(proc: subprocess.Popen, sig: int = signal.SIGTERM, timeout: float = 60.0) -> int:
    if proc.poll() is None:
        proc.send_signal(sig)
    return proc.wait(timeout)


def read_probes(path: Path) -> tuple[list[tuple[int, int, int]], int]:
    """[(seq, log_ns, sent_ns)] of the probes in `path`, and its total message count."""
    probes, total = [], 0
    with open(path, "rb") as stream:
        for _schema, channel, message in make_reader(stream).iter_messages(log_time_order=False):
            total += 1
            if channel.topic == PROBE_KEY:
                obj = json.loads(message.data)
                probes.append((obj["seq"], message.log_time, obj["sent_ns"]))
    return probes, total


def _one_file(folder: Path) -> Path:
    files = sorted(folder.glob("*.mcap"))
    if len(files) != 1:
        raise RuntimeError(f"expected one recording in {folder}, found {len(files)}")
    return files[0]


def _throughput(seconds: float) -> Iterator[dict]:
    with tempfile.TemporaryDirectory(prefix="quill-bench-") as tmp:
        folder = Path(tmp)
        env = bench_env(folder, free_port_range(4))
        recorder = _spawn(["-m", "quill_services.recorder"], env)
        try:
            sent = _result(_publisher(env, seconds, 0.0), seconds + 120)
        finally:
            code = _stop(recorder)
        path = _one_file(folder)
        probes, total = read_probes(path)
        seqs = [p[0] for p in probes]
        unique = len(set(seqs))
        span_s = (max(p[1] for p in probes) - min(p[1] for p in probes)) / 1e9 if probes else 0
        lost = sent["sent"] - unique
        rate = unique / span_s if span_s > 0 else 0.0
        common = {"n": sent["sent"], "duration_s": round(sent["elapsed_s"], 2)}
        yield {
            "metric": "recorded_msgs_per_s",
            "value": round(rate, 1),
            "unit": "msg/s",
            **common,
            "published_msgs_per_s": round(sent["sent"] / sent["elapsed_s"], 1),
            "msg_bytes": MSG_BYTES,
            "in_order": seqs == sorted(seqs),
            "recorder_exit": code,
        }
        yield {
            "metric": "lost_msgs",
            "value": lost,
            "unit": "msg",
            **common,
            "duplicates": len(seqs) - unique,
            "recorder_dropped": sent["recorder_dropped"],
        }
        yield {
            "metric": "bytes_per_msg",
            "value": round(path.stat().st_size / max(1, total), 2),
            "unit": "B",
            "n": total,
            "file_bytes": path.stat().st_size,
            "payload_bytes": MSG_BYTES,
        }


def _wait_for_probes(folder: Path, timeout: float = 60.0) -> Path:
    """The recording, once probes have reached it on disk."""
    from quill_services.recorder.repair import scan_file

    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        files = list(folder.glob("*.mcap"))
        if files and scan_file(files[0]).messages > 2:  # more than the liveliness records
            return files[0]
        time.sleep(0.1)
    raise RuntimeError("no probes reached the recording")


def _sigkill_loss(rate: float, before_kill_s: float) -> Iterator[dict]:
    """SIGKILL the recorder mid-stream, repair, and measure how much time was lost."""
    from quill_services.recorder.repair import repair

    with tempfile.TemporaryDirectory(prefix="quill-bench-") as tmp:
        folder = Path(tmp)
        env = bench_env(folder, free_port_range(4))
        recorder = _spawn(["-m", "quill_services.recorder"], env)
        pub = _publisher(env, before_kill_s + 20.0, rate, confirm=False)
        try:
            source = _wait_for_probes(folder)
            time.sleep(before_kill_s)
            killed_ns = time.time_ns()
            recorder.kill()
            recorder.wait(10)
        finally:
            pub.kill()  # it would publish on; the kill time is what matters
            pub.wait(10)
        report = repair(source, folder / "repaired.mcap")
        probes, _total = read_probes(report.output)
        last_ns = max(p[1] for p in probes)
        yield {
            "metric": "sigkill_lost_s",
            "value": round(max(0.0, (killed_ns - last_ns) / 1e9), 3),
            "unit": "s",
            "n": len(probes),
            "rate_msgs_per_s": rate,
            "lost_bytes": report.scan.lost_bytes,
            "salvaged_chunks": report.scan.chunks,
            "gap_free": [p[0] for p in probes] == list(range(len(probes))),
        }


def _progress(text: str) -> None:
    print(f"bench recorder: {text}", file=sys.stderr, flush=True)


def session_letters(n: int) -> list:
    """`n` letter-like shapes (loops, waves, ellipses; 1-2.6 s each, 100 Hz), reproducible."""
    import numpy as np
    from quill.messages.trajectory import StrokeMsg, Trajectory

    out = []
    for i in range(n):
        seconds = 1.0 + 0.4 * (i % 5)
        t = np.linspace(0.0, seconds, int(seconds * 100) + 1)
        u = t / seconds
        s = 10 * u**3 - 15 * u**4 + 6 * u**5  # rest to rest
        th = 2 * np.pi * s * (1 + i % 2)
        r = 6.0 + 2.0 * (i % 3)
        x = r + r * np.cos(th) + 4.0 * s
        y = r + (0.6 + 0.2 * (i % 4)) * r * np.sin(th)
        out.append(Trajectory(char="o", strokes=[StrokeMsg.from_arrays(t, x, y)]))
    return out


def _session(n_letters: int) -> Iterator[dict]:
    """Write `n_letters` while recording; lost events and replay timing (module docstring)."""
    import statistics

    from quill import keys
    from quill.config import load_settings
    from quill.messages.controller import Placement, WriteRequest, WriteResult
    from quill.messages.recorder import RecordedMark, RecorderControl, RecorderStatus
    from quill.transport import ServiceRunner, request, wait_alive

    from quill_services.recorder.replay import letter_spans, replay

    with tempfile.TemporaryDirectory(prefix="quill-bench-") as tmp:
        folder = Path(tmp)
        env = bench_env(folder, free_port_range(4))
        recorder = _spawn(["-m", "quill_services.recorder"], env)
        controller = _spawn(["-m", "quill_services.controller"], env)
        try:
            with ServiceRunner("bench-session", load_settings(env), signals=False) as runner:
                session = runner.session
                _progress("starting a recorder and a controller ...")
                if not wait_alive(session, {"recorder", "controller"}, 300.0):
                    raise RuntimeError("the recorder or the controller did not come up")
                recording = session.liveliness().get(keys.RECORDER_RECORDING_ALL, timeout=10.0)
                if not any(r.ok is not None for r in recording):
                    raise RuntimeError("the recorder does not announce its recording")
                results = []
                for i, traj in enumerate(session_letters(n_letters)):
                    place = Placement(x_mm=15.0 + 45.0 * (i % 4), y_mm=20.0 + 60.0 * (i // 4 % 2))
                    req = WriteRequest(request_id=f"bench-{i}", trajectory=traj, placement=place)
                    res = request(session, keys.controller("write"), req, WriteResult, 120.0)
                    results.append(res)
                    _progress(f"letter {i + 1}/{n_letters}: {res.duration_s:.2f} s, ok={res.ok}")
                ids = [r.request_id for r in results]
                marks = [
                    RecordedMark(key=keys.controller("result"), request_ids=ids),
                    RecordedMark(key=keys.event("controller", "write"), request_ids=ids),
                ]
                stop = RecorderControl(action="stop", after=marks, wait_s=10.0)
                status = request(session, keys.RECORDER_CONTROL, stop, RecorderStatus, 60.0)
                path = Path(status.path or status.files[-1])
                found = {"quill/controller/result": set(), "quill/events/controller/write": set()}
                with open(path, "rb") as stream:
                    for _s, channel, message in make_reader(stream).iter_messages():
                        if channel.topic in found:
                            doc = json.loads(message.data)
                            rid = doc.get("request_id") or (doc.get("request") or {}).get(
                                "request_id", ""
                            )
                            found[channel.topic].add(rid)
                lost = sum(len(set(ids) - got) for got in found.values())
                yield {
                    "metric": "lost_events",
                    "value": lost,
                    "unit": "msg",
                    "n": 2 * len(ids),
                    "letters": len(ids),
                    "written_ok": sum(r.ok for r in results),
                    "missing_marks": status.missing,
                    "stop_waited_ms": status.waited_ms,
                }
                spans = {s.request_id: s for s in letter_spans(path)}
                recorded = [spans[rid].error_share for rid in ids if rid in spans]
                _progress(f"replaying {path.name} at speed 1 ...")
                got: dict[str, list[float]] = {}

                def heard(sample) -> None:
                    rid = json.loads(sample.payload.to_bytes()).get("request_id", "")
                    got.setdefault(rid, []).append(time.monotonic())

                sub = session.declare_subscriber("bench-replay/quill/controller/pen", heard)
                try:
                    report = replay(
                        session, path, 1.0, ["quill/controller/pen"], prefix="bench-replay/"
                    )
                finally:
                    sub.undeclare()
                errors = []
                for res in results:
                    when = got.get(res.request_id, [])
                    real = spans[res.request_id].robot_s if res.request_id in spans else 0.0
                    if len(when) >= 2 and real > 0:
                        errors.append(abs((when[-1] - when[0]) - real) / real)
                yield {
                    "metric": "replay_duration_error_share",
                    "value": round(max(errors), 6) if errors else -1.0,
                    "unit": "",
                    "n": len(errors),
                    "median": round(statistics.median(errors), 6) if errors else None,
                    "recorded_max": round(max(recorded), 6) if recorded else None,
                    "letter_s_mean": round(statistics.mean(r.duration_s for r in results), 3),
                    "replay_max_lag_s": round(report.max_lag_s, 4),
                    "speed": 1.0,
                }
        finally:
            for proc in (controller, recorder):
                _stop(proc)


def run(args: BenchOptions) -> Iterator[dict]:
    """The recorder benchmark rows (see the module docstring); `--quick`: 5 s instead of 30 s,
    5 letters instead of 20."""
    quick = getattr(args, "quick", False)
    seconds = 5.0 if quick else 30.0
    yield from _throughput(seconds)
    yield from _sigkill_loss(rate=2000.0, before_kill_s=2.0 if quick else 4.0)
    yield from _session(5 if quick else 20)


def main(argv: list[str]) -> int:
    if argv[:1] == ["publish"]:
        seconds, rate, size = float(argv[1]), float(argv[2]), int(argv[3])
        print(json.dumps(publish(seconds, rate, size, argv[4:5] == ["confirm"])), flush=True)
        return 0
    usage = "usage: python -m quill_services.recorder.bench publish SECONDS RATE SIZE confirm|-"
    print(usage, file=sys.stderr)
    return 2


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))

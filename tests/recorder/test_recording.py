"""The recorder across real processes and real zenoh sessions; files read back with mcap."""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import time
from pathlib import Path

from quill.messages.events import ErrorReply
from quill.messages.trajectory import StrokeMsg, Trajectory
from quill_services.recorder.bench import probe_payload
from quill_services.recorder.registry import message_types
from quill_services.recorder.repair import scan_file
from recorder_harness import ROOT, actor, read_mcap, recordings, start_recorder

BAD = {
    "quill/bad/not-json": b"\xff\xfe\x00 definitely not json",
    "quill/bad/unknown-schema": b'{"schema": "quill.NoSuchThing", "schema_version": 1}',
    "quill/bad/empty": b"",
}


def _script(tmp: Path, steps: list[tuple[str, bytes]], unmatched=(), gap_s: float = 0) -> Path:
    path = tmp / f"script-{time.monotonic_ns()}.json"
    path.write_text(
        json.dumps(
            {
                "steps": [{"key": k, "hex": v.hex(), "gap_s": gap_s} for k, v in steps],
                "unmatched": list(unmatched),
            }
        )
    )
    return path


def _traj(char: str, k: int) -> bytes:
    strokes = [StrokeMsg(t=[0, 0.1, 0.2], x=[0, k, 2 * k], y=[0, 1, k])]
    return Trajectory(char=char, strokes=strokes).to_json()


def _quill(*args: str, env: dict[str, str]) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "quill.cli", *args],
        cwd=ROOT,
        env=env,
        capture_output=True,
        text=True,
        timeout=120,
    )


def test_scripted_session_recorded_once_in_order(spawn, quill_env, tmp_path):
    env = {**quill_env, "QUILL_RECORD_EXCLUDE": "quill/secret/**"}
    rec = start_recorder(spawn, env)
    steps = []
    for i in range(40):
        steps.append(("quill/synth/a", _traj("a", i)))
        steps.append(("quill/bench/probe", probe_payload(i, i)))
        if i % 10 == 0:
            steps.append(("quill/events/test/x", ErrorReply(code=f"c{i}", message="m").to_json()))
            steps.extend(BAD.items())
            steps.append(("quill/secret/pin", b"1234"))
            steps.append(("elsewhere/x", b"not under quill/**"))
    steps.append(("quill/model/a", b'{"schema": "quill.Snapshot", "version": 7, "hash": "ab"}'))
    pub = actor(spawn, env, "publish", str(_script(tmp_path, steps, ["elsewhere/x"])))
    pub.expect(ev="done")
    assert pub.proc.wait(30) == 0
    assert rec.stop(signal.SIGTERM) == 0
    (path,) = recordings(env)
    messages = read_mcap(path)
    by_topic: dict[str, list[bytes]] = {}
    for schema, channel, message in messages:
        by_topic.setdefault(channel.topic, []).append(message.data)
        if schema is not None:  # every known message: a JSON Schema that validates it
            assert schema.encoding == "jsonschema" and channel.message_encoding == "json"
            model = message_types()[schema.name]
            assert json.loads(schema.data) == model.json_schema()
            model.from_json(message.data)
        else:
            assert channel.message_encoding in ("json", "application/octet-stream")
        assert message.publish_time > 0 and message.log_time >= message.publish_time - 10**9
    for key in ("quill/synth/a", "quill/bench/probe", "quill/events/test/x", *BAD):
        sent = [v for k, v in steps if k == key]
        assert by_topic[key] == sent, key  # each exactly once, in publication order
    assert "quill/secret/pin" not in by_topic and "elsewhere/x" not in by_topic
    channels = {c.topic: c for _, c, _ in messages}
    assert channels["quill/bad/not-json"].message_encoding == "application/octet-stream"
    assert channels["quill/bad/not-json"].schema_id == 0
    assert channels["quill/bad/unknown-schema"].schema_id == 0
    assert any(k.startswith("quill/events/recorder/") for k in by_topic)  # control query event
    assert any(k == "quill/alive/test-publisher" for k in by_topic)  # liveliness recorded
    info = json.loads(_quill("recordings", "info", str(path), "--json", env=env).stdout)
    assert info["complete"] and info["metadata"]["quill.session"]["session_id"]
    meta = info["metadata"]
    assert json.loads(meta["quill.session"]["config"])["recorder"]["exclude"] == ["quill/secret/**"]
    assert meta["quill.session"]["quill_version"]
    assert json.loads(meta["quill.snapshots"]["quill/model/a"])[0]["version"] == 7


def _control(bus, action: str) -> dict:
    from quill import keys
    from quill.messages.recorder import RecorderControl, RecorderStatus
    from quill.transport import request

    reply = request(
        bus, keys.RECORDER_CONTROL, RecorderControl(action=action), RecorderStatus, timeout=20
    )
    return reply.to_dict()


def test_control_rotate_and_restart_make_new_files(spawn, quill_env, bus):
    rec = start_recorder(spawn, quill_env)
    assert _control(bus, "rotate")["recording"]
    assert _control(bus, "stop")["recording"] is False
    start = json.loads(
        _quill("recorder", "--control", "start", "--label", "take2", env=quill_env).stdout
    )
    assert start["recording"] and len(start["files"]) == 2
    assert rec.stop() == 0
    first = recordings(quill_env)
    assert len(first) == 3
    digest = {p: p.read_bytes() for p in first}
    rec2 = start_recorder(spawn, quill_env)  # a restart starts a new file, touches none
    assert rec2.stop() == 0
    after = recordings(quill_env)
    assert len(after) == 4 and all(p.read_bytes() == digest[p] for p in first)
    listing = _quill(
        "recordings", "list", quill_env["QUILL_RECORDINGS_DIR"], "--json", env=quill_env
    )
    rows = [json.loads(line) for line in listing.stdout.splitlines()]
    assert len(rows) == 4 and all(r["complete"] for r in rows)
    assert len({r["session_id"] for r in rows}) == 3  # rotate keeps the session id
    parts = sorted(Path(r["path"]).stem.rsplit("-", 1)[1] for r in rows)
    assert parts == ["001", "001", "001", "002"]


def test_sigkill_then_repair_recovers_every_complete_chunk(spawn, quill_env, tmp_path):
    rec = start_recorder(spawn, quill_env)
    steps = [("quill/bench/probe", probe_payload(i, 0)) for i in range(3000)]
    pub = actor(spawn, quill_env, "publish", str(_script(tmp_path, steps, gap_s=0.001)))
    pub.expect(ev="ready")
    (path,) = recordings(quill_env)
    deadline = time.monotonic() + 60
    while scan_file(path).chunks < 3 and time.monotonic() < deadline:
        time.sleep(0.1)
    rec.stop(signal.SIGKILL)
    killed = time.time_ns()
    before = scan_file(path)
    assert before.chunks >= 3 and not before.complete
    out = _quill("recordings", "repair", str(path), env=quill_env)
    assert out.returncode == 0 and "salvaged" in out.stdout and "lost" in out.stdout
    repaired = path.with_name(f"{path.stem}.repaired.mcap")
    probes = [
        json.loads(m.data)["seq"]
        for _, c, m in read_mcap(repaired)
        if c.topic == "quill/bench/probe"
    ]
    assert probes == list(range(len(probes)))  # a gap-free prefix of what was sent
    assert len([1 for _, c, _ in read_mcap(repaired)]) == before.messages
    last_log = max(m.log_time for _, _, m in read_mcap(repaired))
    assert (killed - last_log) / 1e9 < 1.5  # at most about one flush period lost


def test_replay_keeps_order_and_timing(spawn, quill_env, tmp_path):
    from quill_services.recorder.mcap_writer import McapWriter

    src = tmp_path / "session.mcap"
    gaps = [0.0, 0.05, 0.01, 0.2, 0.0, 0.12, 0.03, 0.3, 0.08, 0.0, 0.15, 0.02]
    with open(src, "wb") as out:
        w = McapWriter(out)
        w.start()
        keep = w.add_channel("quill/synth/a", "json", 0, {})
        skip = w.add_channel("quill/controller/state", "json", 0, {})
        t = 1_700_000_000 * 10**9
        for i, gap in enumerate(gaps):
            t += int(gap * 1e9)
            w.add_message(keep, t, t, json.dumps({"i": i}).encode())
            w.add_message(skip, t + 1, t + 1, b"{}")
        w.finish()
    sub = actor(spawn, quill_env, "subscribe", "replay/**")
    sub.wait_alive("test-subscriber")
    speed = 2.0
    out = _quill(
        "replay",
        str(src),
        "--speed",
        str(speed),
        "--prefix",
        "replay/",
        "--topics",
        "quill/synth/**",
        env=quill_env,
    )
    assert out.returncode == 0, out.stderr
    rows = [sub.expect(ev="sample") for _ in gaps]
    assert {r["key"] for r in rows} == {"replay/quill/synth/a"}
    assert [json.loads(bytes.fromhex(r["hex"]))["i"] for r in rows] == list(range(len(gaps)))
    want = [sum(gaps[1 : i + 1]) / speed for i in range(len(gaps))]
    got = [(r["t_ns"] - rows[0]["t_ns"]) / 1e9 for r in rows]
    worst = max(abs(g - w) for g, w in zip(got, want, strict=True))
    assert worst < 0.05, (got, want)
    time.sleep(0.3)
    assert not [r for r in sub.rows("sample") if "controller" in r["key"]]


def test_unwritable_folder_gives_error_and_nonzero_exit(spawn, quill_env, tmp_path):
    blocker = tmp_path / "file"
    blocker.write_text("x")
    env = {**quill_env, "QUILL_RECORDINGS_DIR": str(blocker / "rec")}
    rec = spawn(["-m", "quill_services.recorder"], env)
    rec.wait_alive("recorder")  # up, though it records nothing
    errors = actor(spawn, env, "subscribe", "quill/events/recorder/error")
    errors.wait_alive("test-subscriber")
    again = _quill("recorder", "--control", "start", env=env)
    assert again.returncode != 0 and "write_error" in again.stderr
    assert str(blocker) in again.stderr  # says which folder and what to do
    event = ErrorReply.from_json(bytes.fromhex(errors.expect(ev="sample")["hex"]))
    assert event.code == "not_writable" and str(blocker) in event.message
    assert rec.stop() != 0  # non-zero health at exit
    assert "failed" in "\n".join(rec.err)


def test_export_draws_letters_and_ink(quill_env, tmp_path):
    from quill.messages.controller import InkChunk
    from quill_services.recorder.export import export
    from quill_services.recorder.mcap_writer import McapWriter

    src = tmp_path / "ink.mcap"
    with open(src, "wb") as out:
        w = McapWriter(out)
        w.start()
        synth = w.add_channel("quill/synth/a", "json", 0, {})
        ink = w.add_channel("quill/controller/ink", "json", 0, {})
        for i in range(3):
            w.add_message(synth, i + 1, i + 1, _traj("a", i + 1))
            chunk = InkChunk(stroke=0, t=[0, 1], x=[10.0 + i, 11.0 + i], y=[20.0, 21.0 + i])
            w.add_message(ink, i + 10, i + 10, chunk.to_json())
        w.finish()
    out = _quill("export", str(src), "--format", "png", env=quill_env)
    assert out.returncode == 0, out.stderr
    assert "4 panels" in out.stdout
    assert src.with_suffix(".png").read_bytes().startswith(b"\x89PNG")
    svg, panels = export(src, "svg", tmp_path / "drawn.svg")
    assert panels == 4 and b"<svg" in svg.read_bytes()


FLOOD = """
import sys, time
from quill import keys
from quill.config import load_settings
from quill.transport import open_session
payload = b'{"schema":"quill.controller.InkChunk","x":[' + b"1.0," * 500 + b'1.0]}'
session = open_session(load_settings())
key, n, t0 = keys.controller("ink"), 0, time.monotonic()
rate, end = float(sys.argv[2]), t0 + float(sys.argv[1])
print("flooding", flush=True)
while time.monotonic() < end:
    for _ in range(100):
        session.put(key, payload)
    n += 100
    ahead = n / rate - (time.monotonic() - t0)
    if ahead > 0:
        time.sleep(ahead)
print(n, flush=True)
session.close()
"""


FLOOD_RATE = 20_000  # messages/s of 2 kB: 40 MB/s, about what the recorder records at most


def test_control_answers_promptly_behind_a_flood_of_messages(spawn, quill_env, bus):
    """Issue 14, defect 7: status took 13.9 s behind the message backlog. Control is answered
    on a session of its own: while another process floods a recorded key at the recorder's
    capacity, every status answers within 2 s. (A flood far beyond it, 200,000 messages/s,
    still delays it by seconds: zenoh's callback threads then all wait for the recorder's
    Python callbacks; see the note of issue 14.)"""
    start_recorder(spawn, quill_env)
    flood = subprocess.Popen(
        [sys.executable, "-c", FLOOD, "8", str(FLOOD_RATE)],
        cwd=ROOT,
        env=quill_env,
        stdout=subprocess.PIPE,
        text=True,
    )
    try:
        assert flood.stdout.readline().strip() == "flooding"
        waits = []
        for _ in range(5):
            t0 = time.monotonic()
            assert "recording" in _control(bus, "status")
            waits.append(time.monotonic() - t0)
            time.sleep(0.5)
        sent = int(flood.communicate(timeout=60)[0].strip())
    finally:
        if flood.poll() is None:
            flood.kill()
    print(f"status under a flood of {sent} messages: {[round(w, 3) for w in waits]} s")
    assert sent > 1000 and max(waits) < 2.0, waits

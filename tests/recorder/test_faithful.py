"""Recordings faithful in time, complete, viewable in Foxglove, and without models or children.

Real processes (recorder, controller) on loopback zenoh; the MCAP file is read back with mcap
(and its protobuf channels decoded with mcap-protobuf-support, from the file's own schemas).
"""

from __future__ import annotations

import base64
import json
import threading
import time

import numpy as np
import pytest
from mcap.decoder import DecoderFactory as McapDecoderFactory
from mcap.reader import make_reader
from mcap_protobuf.decoder import DecoderFactory
from quill import keys
from quill.config import load_settings
from quill.messages.controller import Placement, WriteRequest, WriteResult
from quill.messages.demo import Demonstration
from quill.messages.model import ModelSnapshot
from quill.messages.recorder import RecordedMark, RecorderControl, RecorderStatus
from quill.messages.trajectory import StrokeMsg, Trajectory
from quill.transport import request
from quill.transport.waiting import wait_until
from quill_services.recorder.bench import probe_payload
from quill_services.recorder.recorder import Recorder
from quill_services.recorder.replay import letter_spans, replay
from recorder_harness import recordings, start_recorder

CHILD = "Alice Smallhand"
MODEL_MARK = "leaf-weights-that-must-not-be-recorded"
MODEL_BODY = base64.b64encode(f"snapshot bytes with {MODEL_MARK}".encode()).decode()


def _letter(char: str, seconds: float, radius: float) -> Trajectory:
    t = np.linspace(0.0, seconds, int(seconds * 100) + 1)
    s = 10 * (t / seconds) ** 3 - 15 * (t / seconds) ** 4 + 6 * (t / seconds) ** 5
    th = 2 * np.pi * s
    stroke = StrokeMsg.from_arrays(t, radius + radius * np.cos(th), radius + radius * np.sin(th))
    return Trajectory(char=char, strokes=[stroke])


def _snapshot() -> bytes:
    doc = {"char": "a", "version": 3, "hash": "c" * 64, "n_train": 5, "created": 1.0}
    return ModelSnapshot(**doc, snapshot=MODEL_BODY).to_json()


def _demo() -> bytes:
    stroke = StrokeMsg(t=[0.0, 0.1, 0.2], x=[0.0, 1.0, 2.0], y=[0.0, 1.0, 0.0])
    return Demonstration(
        char="a", strokes=[stroke], writer=CHILD, source="tablet", request_id="demo-1"
    ).to_json()


def test_a_stop_waits_for_marked_messages_and_says_what_is_missing(tmp_path):
    settings = load_settings({}, recordings_dir=tmp_path, recorder={"flush_s": 0.2})
    rec = Recorder(settings)
    try:
        rec.start("marks")
        late = threading.Timer(
            0.3, lambda: rec.offer("quill/controller/result", b'{"request_id": "w-9"}', 1)
        )
        late.start()
        mark = RecordedMark(key="quill/controller/*", request_ids=["w-9"])
        status = rec.stop(after=[mark], wait_s=5.0)
        late.join()
        assert status.missing == [] and status.waited_ms >= 250, status
        rec.start("never")
        rec.offer("quill/bench/probe", probe_payload(0, 0), 2)
        never = RecordedMark(key="quill/bench/probe", count=2)
        t0 = time.monotonic()
        status = rec.stop(after=[never], wait_s=0.3)
        assert 0.3 <= time.monotonic() - t0 < 3.0
        assert status.missing == [never.describe()]
    finally:
        rec.close()
    first, second = sorted(tmp_path.glob("*.mcap"))
    with open(first, "rb") as fh:
        topics = [c.topic for _, c, _ in make_reader(fh).iter_messages()]
    assert topics == ["quill/controller/result"]  # the late message made it in


class JsonDecoders(McapDecoderFactory):
    """JSON channels decode to dicts (the protobuf ones through mcap-protobuf-support)."""

    def decoder_for(self, message_encoding, schema):
        return json.loads if message_encoding in ("json", "application/octet-stream") else None


def _tokens(session) -> list[str]:
    """The recording tokens visible now."""
    replies = session.liveliness().get(keys.RECORDER_RECORDING_ALL, timeout=1.0)
    return [str(r.ok.key_expr) for r in replies if r.ok is not None]


@pytest.fixture
def robot(spawn, quill_env):
    """A recorder and a controller (auto pace) as processes, and the test's own session."""
    env = {**quill_env, "QUILL_CONTROLLER_PACE": "auto"}
    rec = start_recorder(spawn, env)
    ctrl = spawn(["-m", "quill_services.controller"], env)
    ctrl.wait_alive("controller")
    from quill.transport import ServiceRunner

    with ServiceRunner("test-driver", load_settings(env), signals=False) as runner:
        assert wait_until(lambda: _tokens(runner.session), 30.0), "no recording token"
        yield env, rec, runner.session


def test_a_recorded_session_is_faithful_complete_and_foxglove_ready(robot):
    env, rec, session = robot
    session.put(keys.model("a"), _snapshot())
    session.put(keys.demo("a"), _demo())
    letters = [_letter("o", 0.8, 8.0)]
    results = []
    for i, traj in enumerate(letters):
        req = WriteRequest(
            request_id=f"w-{i}", trajectory=traj, placement=Placement(x_mm=30 + 40 * i)
        )
        results.append(request(session, keys.controller("write"), req, WriteResult, 60.0))
    assert all(r.ok for r in results), [r.fault for r in results]
    assert all(0.5 < r.rtf < 1.2 for r in results), [r.rtf for r in results]  # real time
    ids = [r.request_id for r in results]
    stop = RecorderControl(
        action="stop",
        after=[
            RecordedMark(key=keys.controller("result"), request_ids=ids),
            RecordedMark(key=keys.event("controller", "write"), request_ids=ids),
        ],
        wait_s=10.0,
    )
    status = request(session, keys.RECORDER_CONTROL, stop, RecorderStatus, 30.0)
    assert status.missing == [] and not status.recording, status

    assert wait_until(lambda: not _tokens(session), 5.0)  # controllers: no more real time
    (path,) = recordings(env)

    # no lost final event: every write's result and event are in the file
    with open(path, "rb") as fh:
        reader = make_reader(fh, decoder_factories=[DecoderFactory(), JsonDecoders()])
        rows = list(reader.iter_decoded_messages(log_time_order=True))
    by_topic: dict[str, list] = {}
    for schema, channel, message, decoded in rows:
        by_topic.setdefault(channel.topic, []).append((schema, channel, message, decoded))
    recorded = {
        json.loads(m.data)["request_id"] for _, _, m, _ in by_topic["quill/controller/result"]
    }
    events = {
        json.loads(m.data)["request"]["request_id"]
        for _, _, m, _ in by_topic["quill/events/controller/write"]
    }
    assert recorded == events == set(ids)

    # faithful: each letter lasts in the recording what it lasted for the robot (within 2 %)
    pens = [
        (m.log_time, json.loads(m.data)["stamp_ns"])
        for *_, m, _ in by_topic[keys.controller("pen")]
    ]
    assert all(stamp > 0 and log == stamp for log, stamp in pens)  # logged on the robot's clock
    spans = {s.request_id: s for s in letter_spans(path)}
    for res in results:
        span = spans[res.request_id]
        assert span.robot_s == pytest.approx(res.duration_s, abs=0.02)
        assert span.error_share <= 0.02, span

    # Foxglove: well-known schemas, decodable, in the paper and link frames
    schemas = {t: {r[0].name for r in by_topic[t]} for t in keys.FOXGLOVE_TOPICS.values()}
    assert schemas == {
        "quill/foxglove/scene": {"foxglove.SceneUpdate"},
        "quill/foxglove/tf": {"foxglove.FrameTransforms"},
        "quill/foxglove/plot": {"quill.PenPlot"},
        "quill/foxglove/robot_description": {"std_msgs/String"},
    }
    (urdf,) = by_topic["quill/foxglove/robot_description"]  # once per file and URDF
    assert '<robot name="baxter"' in urdf[3]["data"]
    scene = [d for *_, d in by_topic["quill/foxglove/scene"]]
    ids_seen = {e.id for u in scene for e in u.entities}
    assert "sheet" in ids_seen and "path/w-0" in ids_seen
    ink = [e for u in scene for e in u.entities if e.id.startswith("ink/w-0/")]
    xs = [p.x for e in ink for line in e.lines for p in line.points]
    assert ink and all(e.frame_id == "paper" for e in ink)
    assert min(xs) > 0.029 and max(xs) < 0.0465  # the letter: x 30-46 mm on the sheet, in metres
    tf = [d for *_, d in by_topic["quill/foxglove/tf"]]
    children = {t.child_frame_id: t.parent_frame_id for m in tf for t in m.transforms}
    assert children["paper"] == "world" and children["right_upper_shoulder"] == "right_arm_mount"
    assert children["pen_tip"] == "right_gripper"
    plots = [json.loads(m.data) for _, _, m, _ in by_topic["quill/foxglove/plot"]]
    assert max(p["force_n"] for p in plots) > 1.0 and min(p["k_minor"] for p in plots) > 0
    assert all(p["k_major"] >= p["k_minor"] for p in plots)

    # no model, no child's handwriting or name: version and hash; counts and provenance
    (snap,) = by_topic["quill/model/a"]
    assert snap[0].name == "quill.SnapshotRef"
    ref = json.loads(snap[2].data)
    assert (ref["version"], ref["hash"], ref["char"]) == (3, "c" * 64, "a")
    (demo,) = by_topic["quill/demo/a"]
    summary = json.loads(demo[2].data)
    assert demo[0].name == "quill.DemoSummary" and summary["n_points"] == 3
    assert summary["source"] == "tablet" and summary["request_id"] == "demo-1"
    everything = b"".join(m.data for _, _, m, _ in rows)
    assert MODEL_BODY.encode() not in everything and CHILD.encode() not in everything

    # replayed at speed 1, a letter takes its real duration (within 2 %)
    got: list[tuple[float, dict]] = []
    sub = session.declare_subscriber(
        "replay/quill/controller/pen",
        lambda s: got.append((time.monotonic(), json.loads(s.payload.to_bytes()))),
    )
    try:
        report = replay(session, path, speed=1.0, topics=["quill/controller/pen"], prefix="replay/")
    finally:
        sub.undeclare()
    assert report.messages == len(by_topic["quill/controller/pen"]) and not report.truncated
    for res in results:
        mine = [when for when, doc in got if doc["request_id"] == res.request_id]
        replayed = mine[-1] - mine[0]
        share = abs(replayed - res.duration_s) / res.duration_s
        assert share <= 0.02, (replayed, res.duration_s, report.max_lag_s)

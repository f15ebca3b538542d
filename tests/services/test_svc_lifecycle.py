"""Learner and synthesizer as real processes: late join, demonstrations, SIGKILL, resume."""

from __future__ import annotations

import json
import signal
import threading
import time

import numpy as np
import pytest
from quill import keys
from quill.messages.demo import Demonstration
from quill.messages.model import ModelsReply
from quill.messages.trajectory import StrokeMsg
from quill.transport import RequestError, wait_until
from svc_harness import start_learner, start_synthesizer


class Events:
    """Every event published under quill/events/** while the test runs: (key, JSON body)."""

    def __init__(self, session) -> None:
        self.rows: list[tuple[str, dict]] = []
        self._lock = threading.Lock()
        self._sub = session.declare_subscriber(keys.EVENTS_ALL, self._on)

    def _on(self, sample) -> None:
        with self._lock:
            self.rows.append((str(sample.key_expr), json.loads(sample.payload.to_bytes())))

    def of(self, key: str) -> list[dict]:
        with self._lock:
            return [body for k, body in self.rows if k == key]


def _versions(models) -> dict[str, int]:
    return {c: m.version for c, m in models.items()}


def _xs(reply) -> list[np.ndarray]:
    return [np.asarray(s.x) for tr in reply.trajectories for s in tr.strokes]


def _differ(r1, r2) -> bool:
    a, b = _xs(r1), _xs(r2)
    if len(a) != len(b):
        return True
    return any(x.shape != y.shape or not np.allclose(x, y) for x, y in zip(a, b, strict=True))


def test_late_join_demo_sigkill_and_resume(spawn, env, client):
    events = Events(client.session)
    learner = start_learner(spawn, env)
    assert _versions(client.learner_models().by_char()) == {"a": 1, "b": 1}

    # A synthesizer that joins after the learner published still gets every snapshot.
    synth = start_synthesizer(spawn, env)
    joined = time.monotonic()
    held = client.wait_for_models("ab", timeout=30)
    late_join_s = time.monotonic() - joined
    print(f"late join: every snapshot held {late_join_s:.2f} s after the synthesizer was up")
    assert late_join_s < 5.0
    assert _versions(held) == {"a": 1, "b": 1}

    # A bad demonstration is refused with a reason, on the reply and on the event key.
    r1 = client.synth("a", count=2, seed=3)
    dot = [StrokeMsg(t=[0.0, 0.1, 0.2], x=[1.0, 2.0, 3.0], y=[1.0, 1.0, 1.0])]
    with pytest.raises(RequestError) as info:
        client.teach("a", dot, writer="child-7")
    assert info.value.code == "too_short" and "at least 8" in str(info.value)
    assert wait_until(lambda: events.of(keys.event("learner", "demo_rejected")), 10)
    assert events.of(keys.event("learner", "demo_rejected"))[0]["code"] == "too_short"

    # A good one gives a new version whose samples differ; a repeat of it changes nothing.
    ack = client.teach("a", r1.trajectories[0], writer="child-7", session="s1")
    assert (ack.status, ack.n_demos, ack.current_version, ack.retrain_queued) == (
        "accepted",
        1,
        1,
        True,
    )
    assert wait_until(lambda: client.models()["a"].version == 2, 90, interval=0.1)
    r2 = client.synth("a", count=2, seed=3)
    assert (r2.model_version, r2.seed) == (2, 3) and r2.model_hash != r1.model_hash
    assert _differ(r1, r2)
    assert client.teach("a", r1.trajectories[0]).status == "duplicate"
    retrained = events.of(keys.event("learner", "retrained"))
    assert [(e["char"], e["version"], e["ok"]) for e in retrained] == [("a", 2, True)]

    # A demonstration put (no reply) is acknowledged on the event key and retrains too.
    b = client.synth("b", seed=1).trajectories[0]
    demo = Demonstration(char="b", strokes=b.strokes, writer="tablet-user", source="tablet")
    client.session.put(keys.demo("b"), demo.to_json())
    assert wait_until(lambda: events.of(keys.event("learner", "demo_accepted")), 20)
    assert wait_until(lambda: client.models()["b"].version == 2, 90, interval=0.1)
    before = client.learner_models()
    assert _versions(before.by_char()) == {"a": 2, "b": 2}
    assert {m.char: m.n_demos for m in before.models} == {"a": 1, "b": 1}

    # SIGKILL the learner while queries run: the synthesizer keeps answering, none fails.
    ok, failed, stop = [0], [], threading.Event()

    def query_loop() -> None:
        i = 0
        while not stop.is_set():
            try:
                client.synth("ab"[i % 2], seed=i, timeout=10)
                ok[0] += 1
            except RequestError as exc:
                failed.append(exc)
            i += 1

    worker = threading.Thread(target=query_loop, daemon=True)
    worker.start()
    assert wait_until(lambda: ok[0] >= 10, 30)
    learner.stop(signal.SIGKILL)
    at_kill = ok[0]
    assert wait_until(lambda: ok[0] >= at_kill + 50 or bool(failed), 60)
    assert wait_until(lambda: "learner" not in client.alive(), 20)
    served_down = ok[0]
    assert wait_until(lambda: ok[0] >= served_down + 10 or bool(failed), 30)
    stop.set()
    worker.join(15)
    assert failed == [] and ok[0] > at_kill + 50
    assert synth.alive()

    # A restarted learner resumes from disk: same versions, nothing retrained. It is up when
    # its liveliness token is; done starting when it publishes its `ready` event (ModelsReply).
    ready_key = keys.event("learner", "ready")
    earlier = len(events.of(ready_key))
    learner2 = spawn(["-m", "quill_services.learner"], env)
    learner2.wait_alive("learner")
    assert wait_until(lambda: len(events.of(ready_key)) > earlier, 90, interval=0.1)
    ready = ModelsReply.model_validate(events.of(ready_key)[-1])
    assert [(m.char, m.version, m.hash) for m in ready.models] == [
        (m.char, m.version, m.hash) for m in before.models
    ]
    assert ready.pending == []
    after = client.learner_models()
    assert [(m.char, m.version, m.hash) for m in after.models] == [
        (m.char, m.version, m.hash) for m in before.models
    ]
    assert after.pending == []
    assert _versions(client.models()) == {"a": 2, "b": 2}
    assert len(events.of(keys.event("learner", "retrained"))) == 2
    assert learner2.stop() == 0 and synth.stop() == 0

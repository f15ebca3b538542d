"""The synthesizer refuses unbounded requests quickly, in one line, and keeps serving."""

from __future__ import annotations

import json
import time

import pytest
from quill import keys
from quill.client import RequestError
from quill.messages.events import ErrorReply
from quill.messages.synth import SynthReply
from svc_harness import start_learner, start_synthesizer


def _ask(session, selector: str, payload: bytes | None = None) -> tuple[str, bytes, float]:
    started = time.perf_counter()
    for reply in session.get(selector, payload=payload, timeout=20.0):
        took = time.perf_counter() - started
        if reply.ok is not None:
            return "ok", reply.ok.payload.to_bytes(), took
        return "err", reply.err.payload.to_bytes(), took
    return "none", b"", time.perf_counter() - started


def test_unbounded_synthesis_is_refused_and_the_service_keeps_serving(spawn, env, client, uji_v1):
    synth = start_synthesizer(spawn, env)
    start_learner(spawn, env)
    client.wait_for_models("a", timeout=60)
    session = client.session
    cases = [
        (keys.synth("a") + "?speed=1e-9", None, "out_of_range"),
        (keys.synth("a") + "?speed=0.01", None, "out_of_range"),
        (keys.SYNTH, json.dumps({"char": "a", "speed": 1e-9}).encode(), "out_of_range"),
        (keys.SYNTH, json.dumps({"char": "a", "height_mm": 1e5}).encode(), "out_of_range"),
        (keys.SYNTH, json.dumps({"char": "a", "count": 10**6}).encode(), "too_large"),
    ]
    for selector, payload, code in cases:
        kind, body, took = _ask(session, selector, payload)
        assert kind == "err", (selector, body[:200])
        err = ErrorReply.from_json(body)
        assert err.code == code and "\n" not in err.message, (selector, err)
        assert took < 2.0
    kind, body, _ = _ask(session, keys.synth("a") + "?speed=0.1&seed=3")
    assert kind == "ok"
    slow = SynthReply.from_json(body).trajectories[0]
    assert 0 < slow.duration_s <= 60.0
    kind, body, _ = _ask(session, keys.synth("a") + "?seed=3")
    assert kind == "ok" and SynthReply.from_json(body).trajectories[0].duration_s < slow.duration_s
    assert synth.alive()
    _check_order_query(client, uji_v1)


def _check_order_query(client, uji_v1) -> None:
    """The tablet's stroke-order query, `quill/check`, on the same synthesizer."""
    sample = next(s for s in uji_v1.samples if s.char == "a" and s.n_strokes == 1)
    strokes = [{"x": s.x.tolist(), "y": s.y.tolist()} for s in sample.strokes]  # 100 Hz
    real = client.check_order("a", strokes)
    assert real.ok and real.count_ok and real.order_ok and real.direction_ok, real.message
    wrong = client.check_order("a", [{k: v[::-1] for k, v in strokes[0].items()}])
    assert not wrong.ok and wrong.direction_ok is False and wrong.intended.reversed == [1]
    assert wrong.score < real.score and "other way" in wrong.message
    with pytest.raises(RequestError) as err:
        client.check_order("z", strokes)  # the test models hold only 'a' and 'b'
    assert err.value.code == "unknown_char"

"""The synthesizer's replies without processes: `loading` with an estimate, readiness from the
learner's plan, the binary reply (equal to the JSON one, bad bytes refused), the plan's ETAs."""

from __future__ import annotations

import json
import struct

import numpy as np
import pytest
from quill.messages import synth_binary
from quill.messages.base import MessageError
from quill.messages.events import ErrorReply
from quill.messages.readiness import CharPlan, LoadPlan
from quill.messages.synth import SynthReply, SynthRequest
from quill.transport.rpc import _reply_error, error_reply


@pytest.fixture(scope="module")
def snapshot_bytes(trained_models, signer):
    from quill.model_store import snapshot_name
    from quill.snapshot import sign
    from quill.wire import snapshot_message

    return {
        c: snapshot_message(
            sign((trained_models / snapshot_name(c)).read_bytes(), signer)
        ).to_json()
        for c in "ab"
    }


@pytest.fixture(scope="module")
def session():
    """A real zenoh session of its own (the synthesizer publishes its events on it)."""
    from quill.config import load_settings
    from quill.ports import free_port_range
    from quill.transport import open_session
    from svc_harness import quill_env

    env = quill_env(
        QUILL_MODE="peer", QUILL_PORT_BASE=str(free_port_range(2)), QUILL_PEER_SLOTS="2"
    )
    s = open_session(load_settings(env))
    yield s
    s.close()


@pytest.fixture
def synth(signer, session):
    from quill_services.synthesizer.model_cache import SnapshotTrust
    from quill_services.synthesizer.options import SynthOptions
    from quill_services.synthesizer.service import Synthesizer

    served: list[str | None] = []
    s = Synthesizer(
        session, SynthOptions(), SnapshotTrust.of(signer.verifier()), serving=served.append
    )
    s.served = served
    yield s
    s.close()


def _error(synth, char: str) -> MessageError:
    with pytest.raises(MessageError) as info:
        synth.handle(SynthRequest(char=char))
    return info.value


def _plan(complete: bool = True, **states) -> LoadPlan:
    rows = [CharPlan(char=c, state=s, eta_s=e) for c, (s, e) in states.items()]
    return LoadPlan(complete=complete, chars=rows)


def test_a_letter_on_its_way_is_loading_with_an_estimate(synth, snapshot_bytes):
    synth.take_plan(_plan(complete=False, a=("held", None)))
    assert _error(synth, "z").code == "loading"  # the learner still reads its data
    synth.take_plan(_plan(a=("held", None), b=("held", None), c=("training", 12.0)))
    assert synth.served == []  # nothing held: never ready
    training = _error(synth, "c")
    assert training.code == "loading" and 12.0 <= training.retry_in_s <= 14.0
    assert "'c'" in str(training) and "training" in str(training)
    # the reply carries the estimate to the caller
    reply = ErrorReply.from_json(error_reply(training).to_json())
    assert reply.code == "loading" and reply.retry_in_s == training.retry_in_s

    class _Err:
        payload = type("P", (), {"to_bytes": lambda self: reply.to_json()})()

    assert _reply_error(type("R", (), {"err": _Err()})()).retry_in_s == training.retry_in_s
    held = _error(synth, "b")  # published, not arrived: loading within a verification
    assert held.code == "loading" and held.retry_in_s <= 2.0
    assert _error(synth, "z").code == "no_model"  # nothing held, not planned

    synth._offer("quill/model/a", snapshot_bytes["a"])
    assert synth.served == ["a"]  # 'a' serves; the synthesizer not yet ('b' is published)
    assert _error(synth, "z").code == "unknown_char"
    synth._offer("quill/model/b", snapshot_bytes["b"])
    assert synth.served == ["a", "b", None]  # every held letter in: ready
    assert synth.handle(SynthRequest(char="b", seed=1)).trajectories


def test_without_a_plan_the_first_model_makes_it_ready_after_the_grace(synth, snapshot_bytes):
    from quill_services.synthesizer import service

    synth._offer("quill/model/a", snapshot_bytes["a"])
    assert synth.served == ["a"]
    synth._first_model_at -= service.PLAN_GRACE_S
    synth._check_ready()
    assert synth.served == ["a", None]


@pytest.mark.parametrize("cov", [False, True])
def test_binary_reply_equals_the_json_reply(synth, snapshot_bytes, cov):
    from quill_services.synthesizer.service import encode_reply

    synth._offer("quill/model/a", snapshot_bytes["a"])
    request = SynthRequest(char="a", count=3, seed=5, cov=cov, height_mm=30.0)
    reply = synth.handle(request)
    as_json, event_json = encode_reply(request, reply)
    assert as_json == event_json
    binary, header = encode_reply(request.model_copy(update={"encoding": "binary"}), reply)
    assert len(binary) < len(as_json) / 3 and header in binary
    assert json.loads(header)["schema"] == "quill.SynthReplyHeader"
    a, b = SynthReply.from_json(as_json), synth_binary.decode(binary)
    assert a.model_dump(exclude={"trajectories"}) == b.model_dump(exclude={"trajectories"})
    assert len(a.trajectories) == len(b.trajectories) == 3
    for ta, tb in zip(a.trajectories, b.trajectories, strict=True):
        assert ta.char == tb.char and len(ta.strokes) == len(tb.strokes)
        for sa, sb in zip(ta.strokes, tb.strokes, strict=True):
            for name in ("t", "x", "y") + (("cov",) if cov else ()):
                va, vb = np.asarray(getattr(sa, name)), np.asarray(getattr(sb, name))
                assert va.shape == vb.shape
                np.testing.assert_allclose(vb, va, rtol=1e-6, atol=1e-6)
            assert (sa.cov is None) == (sb.cov is None) == (not cov)


def test_binary_decode_builds_every_field_itself(synth, snapshot_bytes):
    """decode gives pydantic every field (`construct`): a default_factory field left to
    model_construct costs an inspect.signature per reply. The defaults are still fresh."""
    from quill.messages.base import construct
    from quill_services.synthesizer.service import encode_reply

    synth._offer("quill/model/a", snapshot_bytes["a"])
    request = SynthRequest(char="a", seed=5, encoding="binary")
    reply = synth_binary.decode(encode_reply(request, synth.handle(request))[0])
    assert set(reply.__dict__) == set(SynthReply.model_fields)
    assert reply.words == [] and reply.word is None and reply.schema_ == SynthReply.SCHEMA
    a = construct(SynthReply, char="a", model_version=1, model_hash="h", trajectories=[])
    b = construct(SynthReply, char="a", model_version=1, model_hash="h", trajectories=[])
    assert a.words == [] and a.words is not b.words and a.deform is not b.deform
    assert a.model_fields_set == {"char", "model_version", "model_hash", "trajectories"}
    assert (a.schema_, a.schema_version) == (SynthReply.SCHEMA, SynthReply.SCHEMA_VERSION)
    assert SynthReply.from_json(a.to_json()) == a


def test_binary_decoding_refuses_bad_bytes_with_a_reason(synth, snapshot_bytes):
    from quill_services.synthesizer.service import encode_reply

    synth._offer("quill/model/a", snapshot_bytes["a"])
    request = SynthRequest(char="a", seed=5, encoding="binary")
    good, header = encode_reply(request, synth.handle(request))
    start = len(good) - 4 * 3 * sum(
        len(s.x) for s in synth_binary.decode(good).trajectories[0].strokes
    )
    nan = bytearray(good)
    nan[start : start + 4] = struct.pack("<f", float("nan"))
    backwards = bytearray(good)
    backwards[start : start + 4] = struct.pack("<f", 1e6)  # t[0] after t[1]
    lying = json.loads(header)
    lying["letters"][0]["points"] = [20_000] * 10
    lie = json.dumps(lying).encode()
    cases = {
        b"": "bad_binary",
        good[:6]: "bad_binary",
        b"XXXX" + good[4:]: "bad_binary",
        good[:-4]: "bad_binary",
        good + b"\0\0\0\0": "bad_binary",
        struct.pack("<4sI", b"QSB1", 10**9) + b"{}": "bad_binary",
        struct.pack("<4sI", b"QSB1", len(lie)) + lie: "invalid",
        bytes(nan): "bad_binary",
        bytes(backwards): "bad_binary",
    }
    for payload, code in cases.items():
        with pytest.raises(MessageError) as info:
            synth_binary.decode(payload)
        assert info.value.code == code, (payload[:20], info.value)
        assert "\n" not in str(info.value) and str(info.value)


def test_selector_asks_for_the_encoding_and_covariance():
    from quill_services.synthesizer.requests import parse

    req = parse("quill/synth/a", "encoding=binary&cov=1&seed=2", b"")
    assert req.encoding == "binary" and req.cov and req.seed == 2
    assert parse("quill/synth/a", "", b"").encoding == "json"
    for bad in ("encoding=xml", "cov=maybe"):
        with pytest.raises(MessageError) as info:
            parse("quill/synth/a", bad, b"")
        assert info.value.code == "invalid"


def test_plan_estimates_each_queued_letter_after_those_before_it():
    from quill_services.learner.plan import PRIOR_S_PER_SAMPLE, PlanTracker

    plans: list[LoadPlan] = []
    tracker = PlanTracker(plans.append)
    tracker.held("a")
    tracker.queued(["c", "d"], {"c": 10, "d": 30})
    tracker.finish()
    coming = plans[-1].coming()
    assert plans[-1].complete and coming["a"] == 0.0
    assert coming["c"] == pytest.approx(10 * PRIOR_S_PER_SAMPLE)
    assert coming["d"] == pytest.approx(40 * PRIOR_S_PER_SAMPLE)
    tracker.training("c")
    tracker.done("c")
    last = plans[-1]
    assert last.by_state("held") == ["a", "c"] and last.by_state("queued") == ["d"]
    tracker.done("d", ok=False)
    assert plans[-1].by_state("failed") == ["d"] and "d" not in plans[-1].coming()

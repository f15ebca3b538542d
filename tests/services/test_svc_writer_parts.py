"""Write in my style, the parts (issue 16.3): writer keys, the writer in requests and replies,
a writer's letters in the learner's store, and the synthesizer's cache of writers' models."""

from __future__ import annotations

import numpy as np
import pytest


def test_writer_keys_round_trip_and_refuse_names():
    from quill import keys

    assert keys.writer_model("a", "child-07") == "quill/model/a/writer/child-07"
    assert keys.model_key_of(keys.writer_model("/", "w1")) == ("/", "w1")
    assert keys.model_key_of(keys.model("a")) == ("a", None)
    for bad in ("Alice", "alice smith", "unknown", "", "-x", "a/b"):
        with pytest.raises(keys.KeyExprError):
            keys.writer_segment(bad)
    for bad in ("quill/model/a/writer", "quill/model/a/other/w1", "quill/demo/a"):
        with pytest.raises(keys.KeyExprError):
            keys.model_key_of(bad)


def test_the_writer_travels_in_requests_demonstrations_and_binary_replies():
    from quill.messages import synth_binary
    from quill.messages.demo import Demonstration
    from quill.messages.synth import SynthReply, SynthRequest
    from quill.messages.trajectory import StrokeMsg, Trajectory
    from quill_services.synthesizer.requests import from_parameters

    assert SynthRequest(char="a", writer="child-07").writer == "child-07"
    assert from_parameters("a", "writer=child-07&count=2").writer == "child-07"
    with pytest.raises(ValueError, match="writer id"):
        SynthRequest(char="a", writer="Alice")
    stroke = StrokeMsg(t=[0.0, 0.1], x=[0.0, 1.0], y=[0.0, 1.0])
    named = Demonstration(char="a", strokes=[stroke], writer="Alice Smith")
    assert b'"adapt"' not in named.signed_bytes()  # signatures made before the field verify
    with pytest.raises(ValueError, match="writer id"):
        Demonstration(char="a", strokes=[stroke], writer="Alice Smith", adapt=True)
    own = Demonstration(char="a", strokes=[stroke], writer="child-07", adapt=True)
    assert b'"adapt":true' in own.signed_bytes()
    reply = SynthReply(
        char="a",
        model_version=1,
        model_hash="0" * 64,
        trajectories=[Trajectory(char="a", strokes=[stroke])],
        writer="child-07",
        writer_model=False,
        note="no adapted models of writer 'child-07' here; drawn with the general model",
    )
    back = synth_binary.decode(synth_binary.encode(reply)[0])
    assert (back.writer, back.writer_model, back.note) == (reply.writer, False, reply.note)


def test_a_writers_letters_stay_in_their_own_store(tmp_path):
    from quill.messages.demo import Demonstration
    from quill.messages.trajectory import StrokeMsg
    from quill_services.learner.writers import MAX_LETTERS, WriterLetters

    store = WriterLetters(tmp_path / "writers")
    t = np.linspace(0, 0.5, 20)
    for i, (writer, char) in enumerate([("w1", "a"), ("w1", "b"), ("w2", "a"), ("w1", "a")]):
        stroke = StrokeMsg(t=t.tolist(), x=(np.sin(t * (3 + i))).tolist(), y=t.tolist())
        demo = Demonstration(char=char, strokes=[stroke], writer=writer, adapt=True)
        assert store.add(demo, f"quill/demo/{char}").new
    assert store.writers() == ["w1", "w2"]
    assert store.count("w1") == 3 and store.count("w2") == 1
    got = WriterLetters(tmp_path / "writers").samples("w1")  # from disk
    assert {s.writer for s in got} == {"w1"} and sorted(s.char for s in got) == ["a", "a", "b"]
    assert MAX_LETTERS >= 10
    assert store.stale("w1")  # letters, no models yet: adapt them
    (tmp_path / "writers" / "w1" / "char-0061.snap").write_bytes(b"")  # models saved after
    assert not store.stale("w1")


@pytest.fixture
def signed_a(trained_models, signer):
    from quill.model_store import snapshot_name
    from quill.snapshot import sign

    return sign((trained_models / snapshot_name("a")).read_bytes(), signer)


def test_the_cache_holds_a_writers_model_apart_and_only_on_its_own_key(signed_a, signer):
    from quill.model_store import from_bytes, to_bytes
    from quill.snapshot import sign
    from quill.wire import snapshot_message
    from quill_services.synthesizer.model_cache import ModelCache, SnapshotTrust

    lm = from_bytes(signed_a)
    lm.model.writer_, lm.model.writer_map_ = "child-07", np.eye(2)
    mine = sign(to_bytes(lm.model, 1, lm.snapshot.params, []), signer)
    cache = ModelCache(SnapshotTrust.of(signer.verifier()))

    def offer(key, payload):
        return cache.offer(key, snapshot_message(payload).to_json())

    assert offer("quill/model/a/writer/child-07", signed_a).code == "wrong_key"  # general one
    assert offer("quill/model/a", mine).code == "wrong_key"  # a writer's, on the general key
    assert offer("quill/model/a/writer/child-08", mine).code == "wrong_key"  # another writer's
    status = offer("quill/model/a/writer/child-07", mine)
    assert status.outcome == "loaded" and status.writer == "child-07"
    assert cache.get("a") is None and cache.get("a", "child-07") is not None
    assert cache.writers() == {"child-07": ["a"]} and cache.chars() == []
    assert offer("quill/model/a", signed_a).outcome == "loaded"
    assert cache.get("a").model.writer_ is None

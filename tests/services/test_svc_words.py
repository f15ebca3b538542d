"""A word request through a real synthesizer process: one style, one baseline, its letters."""

from __future__ import annotations

import json

import numpy as np
import pytest
from quill import keys
from quill.client import RequestError
from quill.messages.events import ErrorReply
from quill.model_store import snapshot_name
from quill.signing import PUBLIC_NAME, default_key_dir, save_public_key
from quill.snapshot import sign
from quill.transport import wait_until
from quill.wire import snapshot_message
from quill.word_layout import save_layout
from svc_harness import start_synthesizer


def test_a_word_request_is_served_by_the_synthesizer(
    spawn, env, client, model_dir, word_layout, signer
):
    save_layout(word_layout, model_dir)  # read by the synthesizer at start
    save_public_key(default_key_dir(model_dir) / PUBLIC_NAME, signer.private.public_key())
    start_synthesizer(spawn, env)
    # the snapshots as a learner publishes them (signed), without starting one
    published = {
        c: snapshot_message(sign((model_dir / snapshot_name(c)).read_bytes(), signer)).to_json()
        for c in "ab"
    }

    def held() -> bool:  # a put can beat the news of the synthesizer's subscriber: put again
        for c, payload in published.items():
            client.session.put(keys.model(c), payload)
        return wait_until(lambda: set(client.models()) >= set("ab"), 3, interval=0.1)

    assert wait_until(held, 60, interval=0.1)

    slant = {"index": 2, "kind": "slant", "amount": 0.8}
    reply = client.synth_word("abba", deform=[slant], seed=3, x_height_mm=8.0)
    (word,) = reply.trajectories
    (parts,) = reply.words
    assert reply.word == word.char == "abba" and reply.seed == 3
    assert [t.char for t in parts.letters] == list("abba")
    assert parts.x_height_mm == 8.0 and parts.joined == [False, False, False]
    assert parts.model_versions == {"a": 1, "b": 1}
    assert len(word.strokes) == sum(len(t.strokes) for t in parts.letters)
    bottoms = [min(min(s.y) for s in t.strokes) for t in parts.letters]
    assert np.ptp(bottoms) < 0.4 * 8.0  # one baseline (a and b both sit on it)
    lefts = [min(min(s.x) for s in t.strokes) for t in parts.letters]
    assert np.all(np.diff(lefts) > 0)  # left to right
    # the same request again: the same word (seeded)
    again = client.synthesize_word("abba", deform=[slant], seed=3, x_height_mm=8.0)
    assert again.strokes[0].x == word.strokes[0].x

    with pytest.raises(RequestError) as err:
        client.synthesize_word("cab", seed=1)
    assert err.value.code == "unknown_char" and "'c'" in str(err.value)
    session = client.session
    for body, code, says in [
        ({"word": "a" * 17}, "too_large", "at most 16"),
        ({"word": "ab", "deform": [{**slant, "index": 5}]}, "invalid", "outside 'ab'"),
        ({"word": "a1"}, "invalid", "letters only"),
        ({"word": "ab", "char": "a"}, "invalid", "exactly one"),
    ]:
        (got,) = list(session.get(keys.SYNTH, payload=json.dumps(body).encode(), timeout=20))
        assert got.err is not None, body
        e = ErrorReply.from_json(got.err.payload.to_bytes())
        assert e.code == code and says in e.message and "\n" not in e.message, (body, e)

"""Ready means able to serve: readiness tokens of real processes, and `loading` replies.

A synthesizer and a learner (on a folder holding 'a' and 'b') start together; the test reacts
to every readiness token of the synthesizer by asking at once for what the token promises.
The `loading` replies are checked on a synthesizer in this process, fed a learner plan.
"""

from __future__ import annotations

import queue
import time

import pytest
from quill import keys
from quill.client import RequestError
from quill.transport import watch_ready
from svc_harness import TIMEOUT

HELD = "ab"


def test_readiness_is_never_declared_before_the_letters_are_served(spawn, env, client):
    tokens: queue.Queue[tuple[str, str | None]] = queue.Queue()
    watcher = watch_ready(
        client.session, lambda svc, char, up: tokens.put((svc, char)) if up else None
    )
    synth = spawn(["-m", "quill_services.synthesizer"], env)
    learner = spawn(["-m", "quill_services.learner"], env)
    order: list[str | None] = []
    deadline = time.monotonic() + TIMEOUT
    while not {None, *HELD} <= set(order) and time.monotonic() < deadline:
        try:
            service, char = tokens.get(timeout=0.5)
        except queue.Empty:
            assert synth.alive() and learner.alive(), (synth.err[-10:], learner.err[-10:])
            continue
        if service != "synthesizer":
            continue
        # Asked the moment the token is seen: a token declared too early fails here.
        for letter in char or HELD:
            reply = client.synth(letter, seed=3, timeout=5.0)
            assert reply.char == letter and reply.trajectories[0].strokes
        order.append(char)
    watcher.undeclare()
    assert {None, *HELD} <= set(order), (order, synth.err[-10:], learner.err[-10:])
    assert order.index(None) > max(order.index(c) for c in HELD), order  # each letter first
    with pytest.raises(RequestError) as unknown:
        client.synth("z", timeout=5.0)
    assert unknown.value.code == "unknown_char"  # not in the learner's plan: not `loading`
    assert keys.ready("synthesizer", "a") == "quill/ready/synthesizer/a"

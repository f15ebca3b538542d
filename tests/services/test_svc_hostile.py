"""Thousands of malformed or hostile requests: each gets an error reply, good ones still work."""

from __future__ import annotations

import json
import random
from concurrent.futures import ThreadPoolExecutor

import numpy as np
from quill import keys
from quill.messages.events import ErrorReply
from quill.messages.synth import SynthReply, SynthRequest
from quill.transport import wait_until
from svc_harness import start_learner
from test_svc_lifecycle import Events

SYNTH_CODES = {"bad_json", "invalid", "too_large", "out_of_range", "unknown_char", "busy"}
DEMO_CODES = {"bad_json", "invalid", "too_large", "too_short", "unknown_char", "busy"}


def _ask(session, selector: str, payload: bytes | None) -> tuple[str, bytes]:
    """('ok', body) or ('err', body) of the first reply, ('none', b'') if nothing answered."""
    for reply in session.get(selector, payload=payload, timeout=20.0):
        if reply.ok is not None:
            return "ok", reply.ok.payload.to_bytes()
        return "err", reply.err.payload.to_bytes()
    return "none", b""


def _random_json(rng: random.Random, depth: int = 0):
    kind = rng.randrange(7 if depth < 4 else 4)
    if kind == 0:
        return rng.choice([None, True, False])
    if kind == 1:
        return rng.choice([0, -1, 2**70, 1.5, -1e308])
    if kind == 2:
        return "".join(chr(rng.randrange(32, 0x2FFF)) for _ in range(rng.randrange(8)))
    if kind == 3:
        return rng.choice(["a", "b", "char", "count", ""])
    if kind in (4, 5):
        keys_ = ["char", "count", "seed", "deform", "height_mm", "speed", "schema", "x"]
        return {rng.choice(keys_): _random_json(rng, depth + 1) for _ in range(rng.randrange(5))}
    return [_random_json(rng, depth + 1) for _ in range(rng.randrange(4))]


def _wrong_types(rng: random.Random) -> dict:
    bad = {
        "char": [1, None, ["a"], {"c": "a"}, "", "ab", " ", "\n"],
        "count": ["3", 1.5, None, [1], True, -5, 0],
        "seed": ["1", -1, 1.5, 2**64, [0]],
        "deform": ["slant", [1], [{"kind": "slant"}], [{"kind": "x", "amount": 0.1}], {}],
        "height_mm": ["20", -1, 0, 1e9, [1]],
        "speed": [0, -1, "1", 1e9, 1e-9],
    }
    field = rng.choice(sorted(bad))
    return {"char": "a", field: rng.choice(bad[field])}


def hostile_synth_cases(rng: random.Random) -> list[tuple[str, bytes | None]]:
    """(selector, payload) pairs, every one of which must be refused with a code."""
    cases: list[tuple[str, bytes | None]] = []
    for _ in range(600):
        cases.append((keys.SYNTH, rng.randbytes(rng.randrange(1, 3000))))
    for _ in range(300):
        cases.append((keys.SYNTH, json.dumps(_random_json(rng)).encode()))
    for _ in range(300):
        cases.append((keys.SYNTH, json.dumps(_wrong_types(rng)).encode()))
    for count in (65, 1000, 10**6, 10**30) * 25:
        cases.append((keys.SYNTH, json.dumps({"char": "a", "count": count}).encode()))
    for _ in range(200):
        char = rng.choice("cdezQRZ019€ßж字")
        cases.append((keys.SYNTH, json.dumps({"char": char}).encode()))
        cases.append((keys.synth(char), None))
    for _ in range(50):
        depth = rng.randrange(500, 30000)
        cases.append((keys.SYNTH, b"[" * depth + b"]" * depth))
        cases.append((keys.SYNTH, b'{"char":' * depth + b'"a"' + b"}" * depth))
    for size in (70_000, 2_000_000, 9_000_000):
        cases.append((keys.SYNTH, b'{"char": "a", "x": "' + b"x" * size + b'"}'))
    params = [
        "count=abc",
        "count=1&count=2",
        "foo=1",
        "deform=nope:1",
        "deform=slant:5",
        "deform=slant",
        "seed=-1",
        "height=nan",
        "speed=inf",
        "speed=1e-9",
        "height=0.001",
        "count=65",
        "count",
        "x=" + "y" * 5000,
        "deform=" + ",".join(["slant:0.1"] * 40),
    ]
    for _ in range(300):
        cases.append((f"{keys.synth('a')}?{rng.choice(params)}", None))
    cases.append((keys.synth("a") + "?count=1", b'{"char": "a"}'))
    rng.shuffle(cases)
    return cases


def _demo_body(rng: random.Random, **overrides) -> dict:
    n = overrides.pop("n", 40)
    t = np.linspace(0.0, 0.8, n)
    th = np.linspace(0.0, 5.5, n)
    x, y = 20 + 10 * np.cos(th), 20 + 10 * np.sin(th)
    stroke = {"t": t.tolist(), "x": x.tolist(), "y": y.tolist()}
    body = {"char": "a", "strokes": [stroke], "writer": "w", "source": "tablet"}
    body.update(overrides)
    return body


def hostile_demo_cases(rng: random.Random) -> list[tuple[str, bytes]]:
    """(key, payload) demonstrations that must each be rejected and change nothing."""
    a, q = keys.demo("a"), keys.demo("q")
    cases = [(a, rng.randbytes(rng.randrange(1, 2000))) for _ in range(60)]
    cases += [(a, json.dumps(_random_json(rng)).encode()) for _ in range(40)]
    cases += [(a, json.dumps(_demo_body(rng, n=5)).encode()) for _ in range(20)]  # too short
    cases += [(q, json.dumps(_demo_body(rng, char="q")).encode()) for _ in range(20)]  # unknown
    cases += [(keys.demo("b"), json.dumps(_demo_body(rng)).encode()) for _ in range(20)]  # key
    big = _demo_body(rng)
    big["strokes"][0]["x"] = [x * 1e6 for x in big["strokes"][0]["x"]]
    cases += [(a, json.dumps(big).encode())] * 10
    nan = (
        json.dumps(_demo_body(rng))
        .replace('"x": [', '"x": [NaN, ', 1)
        .replace('"t": [', '"t": [0.0, ', 1)
    )
    nan = nan.replace('"y": [', '"y": [0.0, ', 1)
    cases += [(a, nan.encode())] * 10
    three = _demo_body(rng)
    three["strokes"] = three["strokes"] * 3  # overlapping in time, and no 3-stroke 'a'
    cases += [(a, json.dumps(three).encode())] * 10
    cases += [(a, b"x" * 2_000_000)] * 3
    rng.shuffle(cases)
    return cases


def _same(reply: SynthReply, local) -> bool:
    got = [np.asarray(s.x) for tr in reply.trajectories for s in tr.strokes]
    want = [np.asarray(s.x) for tr in local for s in tr.strokes]
    if len(got) != len(want):
        return False
    return all(g.shape == w.shape and np.allclose(g, w) for g, w in zip(got, want, strict=True))


def test_hostile_requests_each_get_an_error_reply(spawn, env, client, model_dir):
    from quill.model_store import load_dir, snapshot_name
    from quill.snapshot import join, split
    from quill.synthesis import synthesize
    from quill.wire import snapshot_message

    events = Events(client.session)
    env = {**env, "QUILL_DEMO_BURST": "100000"}  # every check path here, not the rate limit
    synth = spawn(["-m", "quill_services.synthesizer"], env)  # both at once: whichever is first,
    learner = start_learner(spawn, env)  # the synthesizer gets every snapshot
    synth.wait_alive("synthesizer")
    held = client.wait_for_models("ab", timeout=30)
    rng = random.Random(7)
    session = client.session

    # Hostile synthesis queries, four at a time; a good query every 100 must still succeed.
    cases = hostile_synth_cases(rng)
    good = SynthRequest(char="a", count=1, seed=1).to_json()
    bad_outcomes, codes, good_fail = [], {}, []

    def one(i_case):
        i, (selector, payload) = i_case
        kind, body = _ask(session, selector, payload)
        if kind != "err":
            bad_outcomes.append((selector[:60], (payload or b"")[:60], kind))
        else:
            err = ErrorReply.from_json(body)
            codes[err.code] = codes.get(err.code, 0) + 1
            if err.code not in SYNTH_CODES or not err.message:
                bad_outcomes.append((selector[:60], err.code, err.message))
        if i % 100 == 0:
            kind, body = _ask(session, keys.SYNTH, good)
            if kind != "ok":
                good_fail.append(body[:200])

    with ThreadPoolExecutor(4) as pool:
        list(pool.map(one, enumerate(cases)))
    print(f"{len(cases)} hostile synthesis queries: {codes}")
    assert len(cases) >= 2000 and sum(codes.values()) == len(cases)
    assert bad_outcomes == [] and good_fail == []

    # Hostile demonstrations: each refused with a reason and an event; no model changes.
    demos = hostile_demo_cases(rng)
    refused = []
    for key, payload in demos:
        kind, body = _ask(session, key, payload)
        assert kind == "err", (key, payload[:80])
        refused.append(ErrorReply.from_json(body).code)
    assert set(refused) <= DEMO_CODES, set(refused)
    rejected_key = keys.event("learner", "demo_rejected")
    assert wait_until(lambda: len(events.of(rejected_key)) == len(demos), 20)
    learner_view = client.learner_models()
    assert [(m.version, m.n_demos) for m in learner_view.models] == [(1, 0), (1, 0)]

    # Bad snapshots on quill/model/<char>: refused with an event; the held model stays (the
    # learner signed the file when it adopted it: a changed field breaks the signature).
    header, body = split((model_dir / snapshot_name("a")).read_bytes())
    changed = join({**header, "n_train": header["n_train"] + 1}, body)
    session.put(keys.model("a"), snapshot_message(changed).to_json())
    session.put(keys.model("b"), b"\x00not a snapshot")
    snap_key = keys.event("synthesizer", "snapshot_rejected")
    assert wait_until(lambda: len(events.of(snap_key)) >= 2, 20)
    assert {e["code"] for e in events.of(snap_key)} == {"bad_signature", "bad_json"}
    assert {c: (m.version, m.hash) for c, m in client.models().items()} == {
        c: (m.version, m.hash) for c, m in held.items()
    }

    # Concurrent good queries: every reply is the one asked for (same as drawn in-process).
    local, _ = load_dir(model_dir)
    asks = [
        SynthRequest(char=rng.choice("ab"), count=rng.randrange(1, 6), seed=rng.randrange(10**6))
        for _ in range(64)
    ]
    mismatches = []

    def check(req: SynthRequest) -> None:
        kind, body = _ask(session, keys.SYNTH, req.to_json())
        reply = SynthReply.from_json(body) if kind == "ok" else None
        expect = synthesize(local[req.char].model, req.count, req.seed)
        if reply is None or reply.char != req.char or not _same(reply, expect):
            mismatches.append((req.char, req.count, req.seed, kind))

    with ThreadPoolExecutor(8) as pool:
        list(pool.map(check, asks))
    assert mismatches == []
    assert synth.alive() and learner.alive()

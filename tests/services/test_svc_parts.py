"""The service parts in-process: request parsing, model cache, demonstration store, retraining."""

from __future__ import annotations

import json
import threading
import time

import numpy as np
import pytest
from quill.messages.base import MessageError
from quill.messages.demo import Demonstration
from quill.messages.trajectory import StrokeMsg

# --- synthesis requests ------------------------------------------------------------------


def _code(fn, *args) -> str:
    with pytest.raises(MessageError) as info:
        fn(*args)
    return info.value.code


def test_selector_form_parses_every_parameter():
    from quill_services.synthesizer.requests import parse

    req = parse("quill/synth/a", "count=3&deform=slant:0.5,size=-0.2;seed=1&height=20", b"")
    assert (req.char, req.count, req.seed, req.height_mm) == ("a", 3, 1, 20.0)
    assert [(d.kind, d.amount) for d in req.deform] == [("slant", 0.5), ("size", -0.2)]
    assert parse("quill/synth/%3F", "", b"").char == "?"
    assert parse("quill/synth/b", "deform=proportion%3D0.5%401", b"").deform[0].target == 1


@pytest.mark.parametrize(
    ("key", "params", "payload", "code"),
    [
        ("quill/synth/a", "count=65", b"", "too_large"),
        ("quill/synth/a", "count=99999999999999999999", b"", "invalid"),
        ("quill/synth/a", "count=0", b"", "invalid"),
        ("quill/synth/a", "count=1.5", b"", "invalid"),
        ("quill/synth/a", "count=1&count=2", b"", "invalid"),
        ("quill/synth/a", "colour=red", b"", "invalid"),
        ("quill/synth/a", "deform=wobble:0.5", b"", "invalid"),
        ("quill/synth/a", "deform=slant:5", b"", "invalid"),
        ("quill/synth/a", "seed=-1", b"", "invalid"),
        ("quill/synth/a", "height=nan", b"", "invalid"),
        ("quill/synth/a", "speed=inf", b"", "invalid"),
        ("quill/synth/a", "count", b"", "invalid"),
        ("quill/synth/a", "x=" + "9" * 5000, b"", "too_large"),
        ("quill/synth/ab", "", b"", "invalid"),
        ("quill/synth/*", "", b"", "invalid"),
        ("quill/synth/a/b", "", b"", "invalid"),
        ("quill/synth", "count=1", b"", "invalid"),
        ("quill/synth", "", b"", "invalid"),
        ("quill/synth", "", b"{", "bad_json"),
        ("quill/synth", "", b"\xff\xfe", "bad_json"),
        ("quill/synth", "", b"[" * 60_000, "bad_json"),
        ("quill/synth", "", b'{"char": ' * 5000 + b"1" + b"}" * 5000, "bad_json"),
        ("quill/synth", "", b'{"char": "a", "count": 1000}', "too_large"),
        ("quill/synth", "", b'{"char": "a", "count": "3"}', "invalid"),
        ("quill/synth", "", b'{"char": 7}', "invalid"),
        ("quill/synth", "", b'{"char": "a", "extra": 1}', "invalid"),
        ("quill/synth", "", b'{"char": "a", "schema_version": 9}', "invalid"),
        ("quill/synth", "", b" " * 70_000, "too_large"),
        ("quill/synth/a", "count=2", b'{"char": "a"}', "invalid"),
        ("quill/synth/b", "", b'{"char": "a"}', "invalid"),
    ],
)
def test_bad_requests_get_a_code(key, params, payload, code):
    from quill_services.synthesizer.requests import parse

    assert _code(parse, key, params, payload) == code


def test_json_request_round_trip():
    from quill.messages.synth import DeformSpec, SynthRequest
    from quill_services.synthesizer.requests import parse

    req = SynthRequest(char="a", count=2, seed=5, deform=[DeformSpec(kind="slant", amount=0.4)])
    assert parse("quill/synth", "", req.to_json()) == req


# --- model cache -------------------------------------------------------------------------


@pytest.fixture(scope="module")
def snapshot_bytes(trained_models, signer):
    """The trained snapshots of 'a' and 'b', signed by the test learner key."""
    from quill.model_store import snapshot_name
    from quill.snapshot import sign

    return {c: sign((trained_models / snapshot_name(c)).read_bytes(), signer) for c in "ab"}


@pytest.fixture
def cache(signer):
    from quill_services.synthesizer.model_cache import ModelCache, SnapshotTrust

    return ModelCache(SnapshotTrust.of(signer.verifier()))


def _wire(payload: bytes, **changes) -> bytes:
    from quill.wire import snapshot_message

    msg = snapshot_message(payload)
    return msg.model_copy(update=changes).to_json() if changes else msg.to_json()


def _newer(payload: bytes, version: int, signer=None) -> bytes:
    """The same model re-encoded as another version (a valid, different snapshot), signed by
    `signer` when given."""
    from quill.model_store import from_bytes, to_bytes
    from quill.snapshot import sign

    lm = from_bytes(payload)
    fresh = to_bytes(lm.model, version, lm.snapshot.params, [np.zeros(3)])
    return fresh if signer is None else sign(fresh, signer)


def test_cache_keeps_the_old_model_when_a_new_one_is_bad(snapshot_bytes, cache, signer):
    from quill.snapshot import join, sign, split

    a = snapshot_bytes["a"]
    assert cache.offer("quill/model/a", _wire(a)).outcome == "loaded"
    held = cache.get("a").snapshot.hash
    header, body = split(a)
    tampered = join({**header, "n_train": header["n_train"] + 1}, body)  # the signature fails
    resigned = sign(tampered, signer)  # tampered, then signed by the learner: the hash fails
    bad = [
        (_wire(tampered), "bad_signature"),
        (_wire(resigned), "bad_snapshot"),
        (b"\x00garbage", "bad_json"),
        (b'{"schema": "quill.ModelSnapshot"}', "invalid"),
        (_wire(snapshot_bytes["b"]), "wrong_key"),
    ]
    for payload, code in bad:
        status = cache.offer("quill/model/a", payload)
        assert (status.outcome, status.code) == ("rejected", code), status
        assert cache.get("a").snapshot.hash == held and status.held_version == 1
    assert cache.offer("quill/model/a", _wire(a)).outcome == "duplicate"
    v3 = _newer(a, 3, signer)
    assert cache.offer("quill/model/a", _wire(v3)).outcome == "loaded"
    assert cache.offer("quill/model/a", _wire(_newer(a, 2, signer))).outcome == "stale"
    assert cache.get("a").snapshot.version == 3
    assert [m.char for m in cache.infos()] == ["a"]


def test_forged_snapshots_are_refused_and_never_shadow_the_real_next_version(
    snapshot_bytes, cache, signer
):
    """Issue 14, defect 1: the model of 'b' as 'a' v999 (hash recomputed) was loaded and made
    the learner's real v2 stale. Unsigned and foreign-signed snapshots are refused now."""
    from quill.signing import Signer, generate
    from quill.snapshot import seal, split

    a, b = snapshot_bytes["a"], snapshot_bytes["b"]
    assert cache.offer("quill/model/a", _wire(a)).outcome == "loaded"
    header, body = split(_newer(b, 999))  # b's model, relabelled 'a' v999, hash recomputed
    unsigned = seal({**header, "char": "a"}, body)
    foreign = sign_with(unsigned, Signer(generate()))
    for forged in (unsigned, foreign):
        status = cache.offer("quill/model/a", _wire(forged))
        assert (status.outcome, status.code) == ("rejected", "bad_signature"), status
        assert "signature" in status.message or "not signed" in status.message
    assert cache.get("a").snapshot.version == 1
    real_next = _newer(a, 2, signer)
    assert cache.offer("quill/model/a", _wire(real_next)).outcome == "loaded"
    assert cache.get("a").snapshot.version == 2


def sign_with(payload: bytes, signer) -> bytes:
    from quill.snapshot import sign

    return sign(payload, signer)


def test_a_synthesizer_without_a_trusted_key_refuses_unless_insecure(snapshot_bytes, tmp_path):
    from quill.signing import PUBLIC_NAME, save_public_key
    from quill_services.synthesizer.model_cache import ModelCache, SnapshotTrust

    a = snapshot_bytes["a"]
    key = tmp_path / PUBLIC_NAME
    strict = ModelCache(SnapshotTrust(key))
    status = strict.offer("quill/model/a", _wire(a))
    assert (status.outcome, status.code) == ("rejected", "bad_signature")
    assert "no trusted learner key" in status.message and str(key) in status.message
    insecure = ModelCache(SnapshotTrust(key, insecure=True))
    assert insecure.offer("quill/model/a", _wire(a)).outcome == "loaded"
    # The key appears (the learner created it after this synthesizer started): used from then.
    from quill.signing import generate

    save_public_key(key, generate().public_key())
    status = strict.offer("quill/model/a", _wire(a))
    assert (status.outcome, status.code) == ("rejected", "bad_signature")


# --- demonstrations ----------------------------------------------------------------------


def _demo(char: str = "a", n: int = 40, strokes: int = 1, scale: float = 20.0, **kw):
    out, t0 = [], 0.0
    for j in range(strokes):
        t = t0 + np.linspace(0.0, 0.6, n)
        th = np.linspace(0.0, 2 * np.pi * 0.9, n)
        x, y = scale * (1 + np.cos(th)) + 5 * j, scale * (1 + np.sin(th))
        out.append(StrokeMsg.from_arrays(t, x, y))
        t0 = t[-1] + 0.2
    return Demonstration(char=char, strokes=out, writer="child-1", source="tablet", **kw)


def test_demo_checks_refuse_with_a_reason():
    from quill_services.learner.demonstrations import DemoError, check

    known = {"a": [1, 2]}
    check(_demo(), known)
    cases = [
        (_demo(char="q"), "unknown_char"),
        (_demo(strokes=3), "invalid"),
        (_demo(n=5), "too_short"),
        (_demo(n=6000), "too_large"),
        (_demo(scale=0.1), "invalid"),  # a dot
        (_demo(scale=5000), "invalid"),  # off the sheet
    ]
    fast = _demo()
    fast.strokes[0].t[:] = (np.asarray(fast.strokes[0].t) * 1e-3).tolist()
    cases.append((fast, "invalid"))
    overlap = _demo(strokes=2)
    overlap.strokes[1].t[:] = overlap.strokes[0].t
    cases.append((overlap, "invalid"))
    for demo, code in cases:
        with pytest.raises(DemoError) as info:
            check(demo, known)
        assert info.value.code == code, (code, str(info.value))
        assert str(info.value)


def test_demo_store_is_atomic_bounded_and_reloads(tmp_path):
    from quill_services.learner.demonstrations import DemoError, DemoStore

    store = DemoStore(tmp_path / "demos", max_per_char=2)
    first = store.add(_demo(), "quill/demo/a")
    assert first.new and first.n_demos == 1
    assert not store.add(_demo(), "quill/demo/a").new  # the same strokes again
    store.add(_demo(scale=21.0), "quill/demo/a")
    with pytest.raises(DemoError) as info:
        store.add(_demo(scale=22.0), "quill/demo/a")
    assert info.value.code == "store_full"
    files = sorted((tmp_path / "demos").rglob("*"))
    assert not [f for f in files if f.name.endswith(".tmp")]
    record = json.loads((tmp_path / "demos" / "char-0061" / f"{first.demo_id}.json").read_text())
    assert record["provenance"]["writer"] == "child-1" and record["key"] == "quill/demo/a"
    (tmp_path / "demos" / "char-0061" / "broken.json").write_text("{not json")
    again = DemoStore(tmp_path / "demos")
    errors = again.load()
    assert list(errors) == [str(tmp_path / "demos" / "char-0061" / "broken.json")]
    assert again.ids("a") == store.ids("a")
    samples = again.samples("a")
    assert [s.source for s in samples] == ["demo", "demo"]
    assert samples[0].writer == "demo:child-1" and samples[0].strokes[0].t is not None


# --- retraining queue --------------------------------------------------------------------


def test_retrainer_coalesces_and_reruns_a_char_asked_during_its_run():
    from quill_services.learner.retrain import Retrainer

    started, release, runs = threading.Event(), threading.Event(), []

    def train(char: str) -> None:
        runs.append(char)
        if char == "a" and runs.count("a") == 1:
            started.set()
            release.wait(10)

    r = Retrainer(train, max_pending=2)
    assert r.request("a")
    assert started.wait(10)
    assert r.request("a") and r.request("a")  # during its run: one more run, coalesced
    assert r.request("b") is True
    assert r.request("c") is False  # the queue holds 2
    release.set()
    deadline = time.monotonic() + 10
    while not r.idle() and time.monotonic() < deadline:
        time.sleep(0.01)
    assert runs == ["a", "a", "b"]
    r.close()
    assert r.request("a") is False


def test_a_retrain_that_cannot_store_is_retried_with_back_off_then_given_up():
    """Issue 14, defect 4: a failed save died with a traceback, no event, no retry."""
    from quill.transport import wait_until
    from quill_services.learner.retrain import Retrainer, RetryLater

    runs, retries, gave_up = [], [], []

    def train(char: str) -> None:
        runs.append((char, time.monotonic()))
        if char == "a" or len(runs) < 3:
            raise RetryLater(f"cannot save {char!r}: read-only")

    r = Retrainer(
        train,
        retries=3,
        backoff_s=0.05,
        max_backoff_s=0.1,
        on_retry=lambda c, n, d, why: retries.append((c, n, d, why)),
        on_give_up=lambda c, n, why: gave_up.append((c, n, why)),
    )
    try:
        r.request("b")  # fails twice, then saves
        assert wait_until(lambda: r.idle(), 10)
        assert [c for c, _ in runs] == ["b", "b", "b"]
        assert [(c, n, d) for c, n, d, _ in retries] == [("b", 1, 0.05), ("b", 2, 0.1)]
        assert runs[1][1] - runs[0][1] >= 0.05  # waited its back-off
        r.request("a")  # never saves: 1 + 3 tries, then given up (bounded)
        assert wait_until(lambda: gave_up, 10)
        assert gave_up == [("a", 4, "cannot save 'a': read-only")]
        assert [n for c, n, _, _ in retries if c == "a"] == [1, 2, 3]
        assert wait_until(lambda: r.idle(), 10) and "a" not in r.pending()
    finally:
        r.close()


def test_rate_limiter_gives_each_source_a_burst_then_a_rate():
    from quill_services.learner.rate_limit import RateLimiter

    now = [0.0]
    limiter = RateLimiter(rate=2.0, burst=3, max_sources=2, clock=lambda: now[0])
    assert [limiter.take("tablet") for _ in range(3)] == [0.0, 0.0, 0.0]
    assert limiter.take("tablet") == pytest.approx(0.5)
    assert limiter.take("dialogue") == 0.0  # its own bucket
    now[0] = 0.5
    assert limiter.take("tablet") == 0.0 and limiter.take("tablet") > 0
    for i in range(5):  # at most max_sources buckets are kept
        limiter.take(f"junk{i}")
    assert len(limiter._buckets) == 2


def test_recent_outcomes_runs_one_request_id_once_even_when_concurrent():
    from quill.transport.recent import RecentOutcomes

    recent: RecentOutcomes[str] = RecentOutcomes(4)
    entered, release, runs = threading.Event(), threading.Event(), []

    def slow() -> str:
        runs.append(1)
        entered.set()
        release.wait(10)
        return "first"

    results = []
    first = threading.Thread(target=lambda: results.append(recent.run("x", slow, bool)))
    first.start()
    assert entered.wait(10)
    second = threading.Thread(target=lambda: results.append(recent.run("x", slow, bool)))
    second.start()
    release.set()
    first.join(10)
    second.join(10)
    assert runs == [1] and sorted(results) == [("first", False), ("first", True)]


def test_event_json_is_a_valid_event_with_both_bodies():
    from quill.messages.events import ErrorReply, Event
    from quill.messages.synth import SynthRequest
    from quill.transport import event_json

    req = SynthRequest(char="a", seed=1)
    ok = Event.from_json(
        event_json("synthesizer", "synth", "quill/synth", req.to_json(), b'{"x":1}', None, 2)
    )
    assert ok.ok and ok.request == req.to_dict() and ok.reply == {"x": 1} and ok.omitted == []
    err = ErrorReply(code="invalid", message="no")
    bad = Event.from_json(event_json("synthesizer", "synth", "quill/synth/a?x=1", None, None, err))
    assert not bad.ok and bad.error == err and bad.request is None and bad.key.endswith("x=1")
    huge = event_json("s", "synth", "k", b"{}", b'"' + b"x" * (1 << 21) + b'"', None, 1)
    huge_event = Event.from_json(huge)
    assert huge_event.omitted == ["reply"] and huge_event.reply is None
    assert huge_event.request == {}


def test_synthesizer_says_no_model_then_unknown_char(snapshot_bytes, signer):
    from quill.messages.synth import DeformSpec, SynthRequest
    from quill_services.synthesizer.model_cache import SnapshotTrust
    from quill_services.synthesizer.options import SynthOptions
    from quill_services.synthesizer.service import Synthesizer

    trust = SnapshotTrust.of(signer.verifier())
    synth = Synthesizer(None, SynthOptions(), trust)  # handle() needs no session
    try:
        assert _code(synth.handle, SynthRequest(char="a")) == "no_model"
        synth.cache.offer("quill/model/a", _wire(snapshot_bytes["a"]))
        assert _code(synth.handle, SynthRequest(char="b")) == "unknown_char"
        slanted = SynthRequest(char="a", count=2, deform=[DeformSpec(kind="slant", amount=0.5)])
        reply = synth.handle(slanted)
        assert len(reply.trajectories) == 2 and reply.seed is not None
        assert reply.model_version == 1 and reply.deform == slanted.deform
    finally:
        synth.work.close()
        synth.intake.close()


def test_client_strokes_without_time_get_a_100_hz_clock():
    from quill.client import strokes_of

    strokes = strokes_of([{"x": [0, 1, 2], "y": [0, 0, 1]}, {"x": [5, 6], "y": [1, 2]}])
    assert strokes[0].t == [0.0, 0.01, 0.02]
    assert strokes[1].t[0] == pytest.approx(0.27)

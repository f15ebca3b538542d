"""Trust (issue 14) with the learner and synthesizer as real processes on loopback.

- Forged snapshots (the model of 'b' as 'a' v999 with the hash recomputed, unsigned; the same
  signed by a foreign key; the genuine one with a raised version) are refused with an event,
  and the learner's real next version is loaded after them (figure forged_snapshots_accepted).
- Model files: an unsigned one is signed and served, a foreign-signed one is not served.
- A repeated demonstration request id is acknowledged once and stored once; events carry no
  strokes and no writer name; a source over its rate limit is told `rate_limited`.
- Storage faults: a model folder that cannot be created (a path under a regular file: the
  tests may run as root, where chmod does not stop writes) keeps the learner not ready with a
  reason, and it becomes ready once the folder can be written; a retrain whose snapshot cannot
  be saved (a directory where the file goes, a real failing write) is a failure event and is
  retried with back-off until it succeeds.
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pytest
from quill import keys
from quill.messages.demo import Demonstration
from quill.model_store import snapshot_name
from quill.transport import RequestError, wait_until
from svc_harness import TIMEOUT, start_learner, start_synthesizer
from test_svc_lifecycle import Events


def _genuine(model_dir) -> dict[str, bytes]:
    return {c: (model_dir / snapshot_name(c)).read_bytes() for c in "ab"}


def test_forged_snapshots_are_refused_and_the_real_next_version_loads(spawn, env, client):
    from quill.trust_probes import forged_snapshots_accepted

    events = Events(client.session)
    start_learner(spawn, env)
    start_synthesizer(spawn, env)
    held = client.wait_for_models("ab", timeout=30)
    result = forged_snapshots_accepted(client.session, _genuine(Path(env["QUILL_MODEL_DIR"])))
    print(f"forged_snapshots_accepted={result.accepted} of {result.sent}: {result.codes}")
    assert result.sent == 6 and result.accepted == 0 and result.unanswered == 0, result
    assert result.codes == {"bad_signature": 6}
    assert {c: m.hash for c, m in client.models().items()} == {c: m.hash for c, m in held.items()}
    # The learner's real v2 is not "stale" behind a forged v999.
    letter = client.synth("a", seed=2).trajectories[0]
    client.teach("a", letter, writer="child-1")
    assert wait_until(lambda: client.models()["a"].version == 2, 90, interval=0.1)
    loaded = events.of(keys.event("synthesizer", "snapshot_loaded"))
    assert [(e["char"], e["version"]) for e in loaded if e["char"] == "a"][-1] == ("a", 2)


def test_model_files_unsigned_are_adopted_foreign_ones_not_served(spawn, env, client):
    from quill.signing import Signer, generate
    from quill.snapshot import decode, sign

    model_dir = Path(env["QUILL_MODEL_DIR"])
    b_file = model_dir / snapshot_name("b")
    b_file.write_bytes(sign(b_file.read_bytes(), Signer(generate())))  # another learner's
    events = Events(client.session)
    start_learner(spawn, env)
    assert set(client.learner_models().by_char()) == {"a"}
    assert decode((model_dir / snapshot_name("a")).read_bytes()).signed_by  # adopted: signed
    assert wait_until(lambda: events.of(keys.event("learner", "failed")), 10)
    (fault,) = events.of(keys.event("learner", "failed"))
    assert fault["code"] == "bad_signature" and str(b_file) in fault["message"]


def _letter(client, char: str = "a", seed: int = 1):
    return client.synth(char, seed=seed).trajectories[0]


def test_a_repeated_demonstration_id_is_acknowledged_once_and_stored_once(spawn, env, client):
    from quill.client import strokes_of

    events = Events(client.session)
    start_learner(spawn, env)
    start_synthesizer(spawn, env)
    client.wait_for_models("ab", timeout=30)
    strokes = strokes_of(_letter(client))
    demo = Demonstration(
        char="a", strokes=strokes, writer="Ada Lovelace", source="tablet", request_id="req-1"
    )
    first = client.send_demo(demo)
    other = client.synth("a", seed=5).trajectories[0].strokes  # other strokes, same id
    again = client.send_demo(demo.model_copy(update={"strokes": other}))
    assert first == again and first.status == "accepted" and first.request_id == "req-1"
    assert client.learner_models().by_char()["a"].n_demos == 1
    stored = list((Path(env["QUILL_MODEL_DIR"]) / "demonstrations").glob("char-*/*.json"))
    assert len(stored) == 1
    accepted = keys.event("learner", "demo_accepted")
    assert wait_until(lambda: len(events.of(keys.event("learner", "demo"))) == 2, 10)
    demo_events = events.of(keys.event("learner", "demo"))
    assert [e["repeat"] for e in demo_events] == [False, True]
    assert len(events.of(accepted)) == 1
    # No event of the learner carries strokes or the writer's name.
    with pytest.raises(RequestError):
        client.teach("a", [{"x": [0, 1], "y": [0, 1]}], writer="Ada Lovelace")
    assert wait_until(lambda: events.of(keys.event("learner", "demo_rejected")), 10)
    learner_events = [json.dumps(b) for k, b in events.rows if k.startswith("quill/events/learner")]
    assert learner_events and not any("Ada Lovelace" in e for e in learner_events)
    assert not any('"strokes"' in e for e in learner_events)
    request = demo_events[0]["request"]
    assert request["request_id"] == "req-1" and request["char"] == "a"
    assert request["source"] == "tablet" and request["n_strokes"] == len(strokes)


def test_a_source_over_its_rate_limit_is_told_so(spawn, env, client):
    env = {**env, "QUILL_DEMO_BURST": "2", "QUILL_DEMO_RATE": "0.01"}
    start_learner(spawn, env)
    start_synthesizer(spawn, env)
    client.wait_for_models("ab", timeout=30)
    for seed in (1, 2):
        assert client.teach("a", _letter(client, seed=seed)).status == "accepted"
    with pytest.raises(RequestError) as info:
        client.teach("a", _letter(client, seed=3))
    assert info.value.code == "rate_limited" and "tablet" in info.value.message
    ack = client.teach("a", _letter(client, seed=3), source="dialogue")  # its own budget
    assert ack.status == "accepted" and ack.n_demos == 3


def test_an_unwritable_model_folder_keeps_the_learner_not_ready_with_a_reason(
    spawn, env, client, tmp_path
):
    blocker = tmp_path / "blocker"
    blocker.write_text("a file where a folder should be")
    env = {**env, "QUILL_MODEL_DIR": str(blocker / "models")}
    events = Events(client.session)
    learner = spawn(["-m", "quill_services.learner"], env)
    failed, status = keys.event("learner", "failed"), keys.event("learner", "status")
    assert wait_until(lambda: len(events.of(failed)) >= 2 and events.of(status), TIMEOUT)
    first, second = events.of(failed)[:2]
    assert first["stage"] == "storage" and first["code"] == "storage_error"
    assert str(blocker) in first["message"] and first["retry_in_s"] > 0
    assert second["attempt"] == first["attempt"] + 1  # retried, with back-off
    assert second["retry_in_s"] >= first["retry_in_s"]
    assert events.of(status)[0]["ready"] is False and events.of(status)[0]["reason"]
    assert "learner" not in client.alive() and learner.proc.poll() is None
    blocker.unlink()  # the operator fixes the folder: the learner comes up on its own
    learner.wait_alive("learner", TIMEOUT)
    assert wait_until(lambda: any(s["ready"] for s in events.of(status)), TIMEOUT)


def test_a_retrain_that_cannot_save_is_reported_and_retried(spawn, env, client):
    model_dir = Path(env["QUILL_MODEL_DIR"])
    events = Events(client.session)
    start_learner(spawn, env)
    start_synthesizer(spawn, env)
    client.wait_for_models("ab", timeout=30)
    target = model_dir / snapshot_name("a")
    target.unlink()
    (target / "in-the-way").mkdir(parents=True)  # saving char-0061.snap now fails
    client.teach("a", _letter(client))
    failed = keys.event("learner", "failed")
    assert wait_until(lambda: len(events.of(failed)) >= 2, 120)
    faults = events.of(failed)
    assert {f["stage"] for f in faults} == {"retrain"} and faults[0]["char"] == "a"
    assert str(model_dir) in faults[0]["message"] and faults[1]["attempt"] == 2
    assert faults[1]["retry_in_s"] > faults[0]["retry_in_s"]
    assert client.models()["a"].version == 1  # nothing unsaved was published
    shutil.rmtree(target)  # space again: the next retry saves and publishes v2
    assert wait_until(lambda: client.models()["a"].version == 2, 120, interval=0.1)
    assert target.is_file()
    retrained = events.of(keys.event("learner", "retrained"))
    assert [(e["version"], e["ok"]) for e in retrained] == [(2, True)]


def test_only_demonstrations_signed_by_their_source_key_are_taken(spawn, env, tmp_path, uji_v1):
    """With trusted source keys the learner takes a demonstration only when the key of the
    source it names signed it: unsigned, another key under the same name, an untrusted source
    and a letter changed after signing are all `unauthorized`, and none is stored; the
    changed copy, sent first under the genuine request id, does not claim that id."""
    from quill.client import QuillClient, strokes_of
    from quill.config import load_settings
    from quill.signing import keygen

    trusted, rogue = tmp_path / "sources", tmp_path / "rogue"
    keygen(trusted, name="tablet")
    keygen(rogue, name="tablet")
    env = {**env, "QUILL_DEMO_TRUSTED_KEYS": str(trusted)}
    start_learner(spawn, env)
    letter = next(s for s in uji_v1.samples if s.char == "a")

    def client_with(key: Path | None) -> QuillClient:
        extra = {"QUILL_DEMO_KEY": str(key)} if key else {}
        return QuillClient(load_settings({**env, **extra}), timeout=15.0)

    refused = {}
    for name, key, source in (
        ("unsigned", None, "tablet"),
        ("another key", rogue / "tablet.key", "tablet"),
        ("untrusted source", trusted / "tablet.key", "dialogue"),
    ):
        with client_with(key) as quill, pytest.raises(RequestError) as info:
            quill.teach("a", letter.strokes, source=source)
        refused[name] = (info.value.code, info.value.message)
    with client_with(trusted / "tablet.key") as quill:
        signed = quill.sign_demo(
            Demonstration(char="a", strokes=strokes_of(letter.strokes), request_id="r-1")
        )
        with pytest.raises(RequestError) as info:
            quill.send_demo(signed.model_copy(update={"writer": "someone-else"}))
        refused["changed after signing"] = (info.value.code, info.value.message)
        assert quill.learner_models().by_char()["a"].n_demos == 0
        ack = quill.send_demo(signed)
    print(refused)
    assert {code for code, _ in refused.values()} == {"unauthorized"}
    assert "sign them" in refused["unsigned"][1]
    assert "not by source 'tablet'" in refused["another key"][1]
    assert "not trusted" in refused["untrusted source"][1]
    assert "does not verify" in refused["changed after signing"][1]
    assert ack.status == "accepted" and ack.n_demos == 1

"""A multi-host deployment in network namespaces: TLS + user/password + the router's ACL.

Hosts (namespaces on one bridge): router, learner, synth1, synth2, control (controller and
recorder) and this test process as the client host (`quill.bench.multihost`). Checks the
forged-snapshot and unauthorized-demo attacks fail across hosts, a letter flows end to end,
killing one synthesizer fails no client query, a restarted router is rejoined within 5 s and
a late synthesizer gets the latest models, and a cut link heals. Root and `ip netns` needed.
"""

from __future__ import annotations

import json
import shutil

import pytest
import zenoh
from quill import keys
from quill.bench import multihost
from quill.transport import RequestError, alive_services, request, wait_until

pytestmark = [pytest.mark.multihost, pytest.mark.timeout(240)]

REASON = multihost.netns_unavailable()
if REASON:
    pytest.skip(f"multi-host test skipped: {REASON}", allow_module_level=True)

FIGURES: dict[str, float] = {}


@pytest.fixture(scope="module")
def dep(tmp_path_factory, trained_models, uji_v1_dir):
    """The deployment, up and serving 'a' and 'b'; torn down (namespaces deleted) after."""
    from quill.client import QuillClient

    folder = tmp_path_factory.mktemp("lab")
    models = folder / "models"  # a private copy: the learner writes into its folder
    shutil.copytree(trained_models, models)
    deployment = multihost.build(folder, models, [uji_v1_dir])
    try:
        deployment.start_router()
        deployment.start_services()
        with QuillClient(deployment.settings("viewer"), timeout=30.0) as quill:
            names = {"router", *deployment.services()}
            deployment.wait_alive(quill.session, names, multihost.SERVICE_TIMEOUT_S)
            quill.wait_for_models("ab", timeout=60)
        yield deployment
    finally:
        deployment.close()
        deployment.lab.close()
    print("\nmulti-host figures:", json.dumps(FIGURES))


def _client(dep, user: str, **overrides):
    from quill.client import QuillClient

    return QuillClient(dep.settings(user, **overrides), timeout=20.0)


def _synth_models(session: zenoh.Session, name: str) -> dict | None:
    """What the synthesizer called `name` holds ({char: version}), or None if it is silent."""
    from quill.messages.model import ModelsQuery, ModelsReply

    replies = session.get(
        keys.SYNTH_MODELS,
        payload=ModelsQuery().to_json(),
        target=zenoh.QueryTarget.ALL,
        timeout=2.0,
    )
    for reply in replies:
        if reply.ok is not None:
            got = ModelsReply.from_json(reply.ok.payload.to_bytes())
            if got.service == name:
                return {c: m.version for c, m in got.by_char().items()}
    return None


def test_the_hosts_are_separate(dep):
    assert {"learner", "synth1", "synth2", "control", "client"} <= set(dep.lab.hosts)
    namespaces = {dep.lab.netns(h) for h in ("router", "learner", "synth1", "synth2", "control")}
    assert len(namespaces) == 5
    assert dep.endpoint.startswith("tls/")


def test_a_letter_flows_end_to_end(dep):
    """Dialogue manager (client host) -> synthesizer (another host) -> controller (a third)."""
    from quill.messages.controller import WriteRequest, WriteResult
    from quill.messages.recorder import RecorderControl, RecorderStatus

    with _client(dep, "dialogue") as quill:
        reply = quill.synth("a", count=1, seed=3)
        letter = reply.trajectories[0]
        assert letter.char == "a" and sum(len(s.x) for s in letter.strokes) > 10
        result = request(
            quill.session,
            keys.controller("write"),
            WriteRequest(trajectory=letter, request_id="e2e-1"),
            WriteResult,
            timeout=60.0,
        )
        assert result.ok and result.char == "a" and result.ink, result.fault_detail
        status = request(
            quill.session, keys.RECORDER_CONTROL, RecorderControl(), RecorderStatus, timeout=10
        )
        assert status.recording


def test_wrong_password_and_plain_tcp_are_refused(dep):
    from quill.client import QuillClient

    with pytest.raises(ConnectionError, match="could not connect"):
        QuillClient(dep.settings("viewer", password="guess", connect_timeout_s=1.5)).open()
    plain = dep.endpoint.replace("tls/", "tcp/")
    with pytest.raises(ConnectionError, match="could not connect"):
        QuillClient(dep.settings("viewer", connect=[plain], connect_timeout_s=1.5)).open()


def test_unauthorized_puts_are_not_delivered(dep):
    """Forged snapshot, demonstrations, arm and recorder commands from an identity with no role."""
    outcome = multihost.unauthorized_puts(dep)
    FIGURES["unauthorized_puts_accepted"] = outcome["accepted"]
    print("\nunauthorized puts:", json.dumps(outcome))
    assert outcome["accepted"] == 0, outcome["attacks"]
    with _client(dep, "viewer") as quill:
        held = quill.models()
        assert held["a"].version < 999
        assert quill.synthesize("a", count=1, seed=1)[0].char == "a"


def test_killing_one_synthesizer_fails_no_query(dep):
    outcome = multihost.failover(dep, victim="synthesizer-1", clients=8)
    FIGURES["failover_failed_queries"] = outcome["failed"]
    print("\nfailover:", json.dumps(outcome))
    assert outcome["killed"] and outcome["after_kill"] >= 160, outcome
    assert set(outcome["served_before_kill"]) >= {"synthesizer-1", "synthesizer-2"}, outcome
    assert outcome["failed"] == 0, outcome
    dep.start_synthesizer("synthesizer-1", "synth1")
    with _client(dep, "viewer") as quill:
        dep.wait_alive(quill.session, {"synthesizer-1"}, multihost.SERVICE_TIMEOUT_S)
        # Alive is not ready: until it holds every model, a replica answers `no_model`, and a
        # client takes the first reply, good or not (see the report on quill.transport.request).
        held = lambda: set(_synth_models(quill.session, "synthesizer-1") or {}) == {"a", "b"}  # noqa: E731
        assert wait_until(held, 30, 0.2)


def test_router_restart_is_rejoined_and_a_late_synthesizer_gets_the_latest_models(dep):
    with _client(dep, "tablet") as quill:
        letter = quill.synthesize("b", count=1, seed=11)[0]
        ack = quill.teach("b", letter, writer="multihost")
        assert ack.status == "accepted" and ack.retrain_queued
        newer = ack.current_version + 1
        assert wait_until(lambda: quill.learner_models().by_char()["b"].version >= newer, 90, 0.2)
        latest = {c: m.version for c, m in quill.learner_models().by_char().items()}
    outcome = multihost.router_restart(dep)
    FIGURES["router_restart_recover_s"] = outcome["recover_s"]
    print("\nrouter restart:", json.dumps(outcome))
    assert outcome["recover_s"] <= 5.0, outcome
    dep.start_synthesizer("synthesizer-3", "synth2")  # joins after the restart
    with _client(dep, "viewer") as quill:
        dep.wait_alive(quill.session, {"synthesizer-3"}, multihost.SERVICE_TIMEOUT_S)
        assert wait_until(lambda: _synth_models(quill.session, "synthesizer-3") == latest, 30, 0.2)
        for name in ("synthesizer-1", "synthesizer-2"):
            assert wait_until(lambda n=name: _synth_models(quill.session, n) == latest, 30, 0.2)


def test_a_cut_link_heals(dep):
    with _client(dep, "viewer") as quill:
        assert "synthesizer-2" in alive_services(quill.session)
        dep.lab.link("synth2", up=False)
        try:
            gone = wait_until(lambda: "synthesizer-2" not in alive_services(quill.session), 20)
            assert gone, "the router never noticed the cut link (lease)"
            quill.synthesize("a", count=1, seed=2)  # the other replicas keep serving
        finally:
            dep.lab.link("synth2", up=True)
        dep.wait_alive(quill.session, {"synthesizer-2"}, 30)
        assert wait_until(lambda: _synth_models(quill.session, "synthesizer-2") is not None, 20)
        try:
            quill.synthesize("b", count=1, seed=5)
        except RequestError as exc:  # pragma: no cover - the assertion below says it
            pytest.fail(f"synthesis after the link came back: {exc}")

"""Roles by zenoh access control (quill.access) and the refusal of an insecure listen."""

from __future__ import annotations

import json
import threading
from pathlib import Path

import pytest
import zenoh
from quill import keys
from quill.access import GRANTS, ROLES, AccessError, access_control, load_roles, router_config
from quill.config import ConfigError, Settings, load_settings
from quill.ports import free_port_range
from quill.transport import wait_until
from quill.transport.config import check_listen, entries, is_loopback, zenoh_config

# --- the insecure-listen refusal -----------------------------------------------------------


@pytest.mark.parametrize(
    "endpoint",
    ["tcp/127.0.0.1:7447", "tcp/127.9.0.1:1", "tcp/[::1]:7447", "tcp/localhost:7447"],
)
def test_loopback_listen_needs_nothing(endpoint):
    assert is_loopback(endpoint)
    check_listen(Settings(), [endpoint])
    zenoh_config(Settings(mode="router", listen=[endpoint]))


@pytest.mark.parametrize(
    "endpoint", ["tcp/0.0.0.0:7447", "tcp/[::]:7447", "tcp/10.1.2.3:7447", "tcp/router:7447"]
)
def test_open_listen_without_tls_and_auth_is_refused(endpoint):
    assert not is_loopback(endpoint)
    with pytest.raises(ConfigError, match="QUILL_ALLOW_INSECURE=1") as err:
        zenoh_config(Settings(mode="router", listen=[endpoint]))
    message = str(err.value)
    assert "\n" not in message and endpoint in message and "QUILL_TLS_CERT" in message
    zenoh_config(Settings(mode="router", listen=[endpoint], allow_insecure=True))  # explicit


def test_tls_alone_or_auth_alone_is_not_enough(tmp_path):
    cert, key, users = tmp_path / "c.pem", tmp_path / "k.pem", tmp_path / "users.txt"
    tls = {"tls_cert": cert, "tls_key": key}
    with pytest.raises(ConfigError, match="QUILL_AUTH_DICTIONARY"):
        check_listen(Settings(mode="router", **tls), ["tls/0.0.0.0:7447"])
    with pytest.raises(ConfigError, match="tls/ endpoint"):
        check_listen(Settings(mode="router", auth_dictionary=users), ["tcp/0.0.0.0:7447"])
    with pytest.raises(ConfigError, match="tls/ endpoint"):  # a tls locator needs the files
        check_listen(Settings(mode="router", auth_dictionary=users), ["tls/0.0.0.0:7447"])
    check_listen(Settings(mode="router", auth_dictionary=users, **tls), ["tls/0.0.0.0:7447"])
    check_listen(Settings(mode="router", tls_mtls=True, **tls), ["quic/10.0.0.1:7447"])


def test_a_raw_zenoh_listen_override_is_checked_too():
    with pytest.raises(ConfigError, match="0.0.0.0"):
        entries(Settings(zenoh={"listen/endpoints": ["tcp/0.0.0.0:7447"]}))
    with pytest.raises(ConfigError, match="10.0.0.1"):
        entries(Settings(zenoh={"listen/endpoints": {"router": ["tcp/10.0.0.1:7447"]}}))
    entries(Settings(zenoh={"listen/endpoints": {"peer": ["tcp/127.0.0.1:7447"]}}))


def test_the_insecure_flag_comes_from_the_environment():
    settings = load_settings({"QUILL_ALLOW_INSECURE": "1", "QUILL_LISTEN": "tcp/0.0.0.0:1"})
    assert settings.allow_insecure
    entries(settings)
    with pytest.raises(ConfigError, match="refusing to listen on tcp/0.0.0.0:1"):
        entries(load_settings({"QUILL_LISTEN": "tcp/0.0.0.0:1"}))


def test_the_default_peer_and_client_need_nothing():
    entries(Settings())  # embedded peers listen on loopback slots
    entries(Settings(mode="client", connect=["tls/router:7447"]))  # a client listens nowhere


# --- the policy -----------------------------------------------------------------------------


def test_policy_denies_by_default_and_grants_each_role():
    acl = access_control()
    assert acl["enabled"] and acl["default_permission"] == "deny"
    rule_ids = {r["id"] for r in acl["rules"]}
    subject_ids = {s["id"] for s in acl["subjects"]}
    assert len(rule_ids) == len(acl["rules"]) and len(subject_ids) == len(acl["subjects"])
    for policy in acl["policies"]:
        assert set(policy["rules"]) <= rule_ids and set(policy["subjects"]) <= subject_ids
    by_id = {p["id"]: p for p in acl["policies"]}
    assert set(by_id) == {"everyone", *ROLES}
    # Only the learner may put on the model keys; only its ingress rules name them for put.
    model_putters = {
        role
        for role, grants in GRANTS.items()
        for g in grants
        if "put" in g.messages and any(k.startswith("quill/model") for k in g.key_exprs)
    }
    assert model_putters == {"learner"}
    write = keys.controller("write")
    askers = {
        role
        for role, grants in GRANTS.items()
        for g in grants
        if "query" in g.messages and write in g.key_exprs
    }
    assert askers == {"tablet", "dialogue"}
    ingress = [r for r in acl["rules"] if r["flows"] == ["ingress"]]
    assert all(r["permission"] == "allow" for r in acl["rules"]) and ingress
    json.dumps(acl)  # JSON-able, for a zenohd config file


def test_roles_file(tmp_path):
    path = tmp_path / "roles.yaml"
    path.write_text(
        "learner: {usernames: [trainer], cert_common_names: [learner.quill]}\n"
        "tablet: {usernames: [pad-1, pad-2]}\n"
    )
    roles = load_roles(path)
    assert roles.identities["learner"].cert_common_names == ("learner.quill",)
    acl = access_control(roles)
    subjects = {s["id"]: s for s in acl["subjects"]}
    assert subjects["learner-users"] == {"id": "learner-users", "usernames": ["trainer"]}
    assert subjects["learner-certs"]["cert_common_names"] == ["learner.quill"]
    policies = {p["id"]: p for p in acl["policies"]}
    assert "synthesizer" not in policies  # a role left out has no member
    assert policies["learner"]["subjects"] == ["learner-users", "learner-certs"]
    path.write_text("admin: {usernames: [root]}\n")
    with pytest.raises(AccessError, match="unknown role 'admin'"):
        load_roles(path)


def test_router_config_is_a_nested_zenohd_config(tmp_path):
    users = tmp_path / "users.txt"
    settings = Settings(
        listen=["tls/0.0.0.0:7447"],
        tls_cert=tmp_path / "c.pem",
        tls_key=tmp_path / "k.pem",
        auth_dictionary=users,
        acl=True,
    )
    doc = router_config(settings)
    assert doc["mode"] == "router" and doc["listen"]["endpoints"] == ["tls/0.0.0.0:7447"]
    assert doc["transport"]["auth"]["usrpwd"]["dictionary_file"] == str(users)
    assert doc["access_control"]["default_permission"] == "deny"
    with pytest.raises(ConfigError, match="refusing"):
        router_config(Settings(listen=["tcp/0.0.0.0:7447"], acl=True))


# --- the policy enforced by a real router (loopback, in process) -------------------------


USERS = {role: f"pw-{role}" for role in (*ROLES, "viewer")}


@pytest.fixture
def acl_router(tmp_path):
    """A router with the default roles on a loopback port, and `connect(user)` sessions."""
    users = tmp_path / "users.txt"
    users.write_text("".join(f"{u}:{p}\n" for u, p in USERS.items()))
    endpoint = f"tcp/127.0.0.1:{free_port_range(1)}"
    router = zenoh.open(
        zenoh_config(Settings(mode="router", listen=[endpoint], auth_dictionary=users, acl=True))
    )
    sessions = [router]

    def connect(user: str) -> zenoh.Session:
        settings = Settings(
            mode="client", connect=[endpoint], user=user, password=USERS.get(user, "nope")
        )
        session = zenoh.open(zenoh_config(settings))
        sessions.append(session)
        return session

    yield connect
    for session in reversed(sessions):
        session.close()


def _received(session: zenoh.Session, key_expr: str) -> tuple[list, zenoh.Subscriber]:
    got: list[tuple[str, bytes]] = []
    lock = threading.Lock()

    def on(sample: zenoh.Sample) -> None:
        with lock:
            got.append((str(sample.key_expr), sample.payload.to_bytes()))

    return got, session.declare_subscriber(key_expr, on)


def test_only_the_learner_puts_models_and_only_senders_put_demos(acl_router):
    watcher = acl_router("synthesizer")
    got, _sub = _received(watcher, "quill/**")
    learner, viewer, tablet = acl_router("learner"), acl_router("viewer"), acl_router("tablet")
    # Wait until the subscription reached the router (a legitimate put arrives).
    assert wait_until(lambda: (learner.put(keys.model("a"), b"legit"), got)[1], 10, interval=0.1)
    viewer.put(keys.model("a"), b"forged")
    viewer.put(keys.demo("a"), b"junk")
    tablet.put(keys.demo("b"), b"demo")  # allowed: the control that the watcher would see it
    assert wait_until(lambda: (keys.demo("b"), b"demo") in got, 10)
    learner.put(keys.model("b"), b"after")
    assert wait_until(lambda: (keys.model("b"), b"after") in got, 10)
    assert (keys.model("a"), b"forged") not in got and (keys.demo("a"), b"junk") not in got


def _answer(session: zenoh.Session, key: str) -> zenoh.Queryable:
    return session.declare_queryable(key, lambda q: (q.reply(q.key_expr, b"ok"), q.drop()))


def _ask(session: zenoh.Session, key: str, timeout: float = 1.0) -> list[bytes]:
    return [r.ok.payload.to_bytes() for r in session.get(key, timeout=timeout) if r.ok]


def test_only_senders_drive_the_arm_and_everyone_may_synthesize(acl_router):
    controller, synth = acl_router("controller"), acl_router("synthesizer")
    _write = _answer(controller, keys.controller("write"))
    _synth = _answer(synth, keys.synth("a"))
    dialogue, viewer = acl_router("dialogue"), acl_router("viewer")
    assert wait_until(lambda: _ask(dialogue, keys.controller("write")) == [b"ok"], 10)
    assert wait_until(lambda: _ask(viewer, keys.synth("a")) == [b"ok"], 10)
    assert _ask(viewer, keys.controller("write")) == []  # the query never reaches it
    # A rogue queryable on a synthesis key (a viewer posing as the synthesizer) gets nothing.
    rogue = acl_router("viewer")
    _fake = _answer(rogue, keys.synth("b"))
    assert _ask(dialogue, keys.synth("b")) == []


def test_a_wrong_password_is_refused(acl_router):
    with pytest.raises(zenoh.ZError):
        acl_router("intruder")


def test_router_config_is_valid_for_zenoh(tmp_path):
    doc = router_config(
        Settings(
            listen=["tls/[::]:7447"],
            tls_root_ca=tmp_path / "ca.pem",
            tls_cert=tmp_path / "c.pem",
            tls_key=tmp_path / "k.pem",
            auth_dictionary=tmp_path / "users.txt",
        )
    )
    zenoh.Config.from_json5(json.dumps(doc))  # zenohd reads the same schema


def test_compose_deploys_with_tls_users_and_roles():
    import yaml
    from quill.access import ROLES

    root = Path(__file__).resolve().parents[1] / "compose"
    services = yaml.safe_load((root / "docker-compose.yml").read_text())["services"]
    router = services.pop("router")
    assert router["command"][:2] == ["-c", "/secrets/router.json"]
    assert "tls/[::]:7447" in router["command"]
    mounted = {v.split(":")[1] for v in router["volumes"]}
    assert {"/secrets/router.json", "/secrets/users.txt", "/secrets/router-key.pem"} <= mounted
    assert {"learner", "synthesizer", "synthesizer-2", "controller", "recorder"} <= set(services)
    for name, svc in services.items():
        env = svc["environment"]
        assert env["QUILL_CONNECT"].startswith("tls/") and env["QUILL_TLS_ROOT_CA"], name
        (env_file,) = svc["env_file"]
        role = env_file.removeprefix("secrets/").removesuffix(".env")
        assert role in ROLES and name.startswith(role), (name, env_file)
        assert "QUILL_PASSWORD" not in env and "QUILL_USER" not in env  # from the secrets


def test_pki_and_users(tmp_path):
    from quill.access import make_pki, make_users

    pki = make_pki(tmp_path / "pki", ["router", "10.0.0.1"])
    assert pki.ca.read_text().startswith("-----BEGIN CERTIFICATE-----")
    assert (pki.key.stat().st_mode & 0o777) == 0o600
    table = make_users(tmp_path / "users", ("learner", "tablet"))
    lines = table.read_text().splitlines()
    assert [line.split(":")[0] for line in lines] == ["learner", "tablet"]
    env = (tmp_path / "users" / "tablet.env").read_text()
    assert "QUILL_USER=tablet\n" in env and lines[1].split(":", 1)[1] in env


def test_roles_by_certificate_common_name_with_mutual_tls(tmp_path):
    """Identities by TLS client certificate: only the certificate named for the learner
    publishes models; another valid certificate only reads."""
    from quill.access import make_pki

    pki = make_pki(tmp_path, ["localhost"], clients=("learner.lab", "kiosk.lab"))
    roles = tmp_path / "roles.yaml"
    roles.write_text("learner: {cert_common_names: [learner.lab]}\n")
    endpoint = f"tls/localhost:{free_port_range(1)}"
    tls = {"tls_root_ca": pki.ca, "tls_mtls": True}
    router = zenoh.open(
        zenoh_config(
            Settings(
                mode="router",
                listen=[endpoint],
                tls_cert=pki.cert,
                tls_key=pki.key,
                acl=True,
                acl_roles=roles,
                **tls,
            )
        )
    )
    sessions = [router]
    try:

        def connect(cn: str) -> zenoh.Session:
            cert, key = tmp_path / f"{cn}.pem", tmp_path / f"{cn}-key.pem"
            settings = Settings(
                mode="client", connect=[endpoint], tls_cert=cert, tls_key=key, **tls
            )
            sessions.append(zenoh.open(zenoh_config(settings)))
            return sessions[-1]

        watcher, kiosk = connect("kiosk.lab"), connect("kiosk.lab")
        got, _sub = _received(watcher, "quill/model/*")  # a put is delivered locally: not kiosk
        learner = connect("learner.lab")
        put = lambda: (learner.put(keys.model("a"), b"legit"), got)[1]  # noqa: E731
        assert wait_until(put, 10, interval=0.1)
        kiosk.put(keys.model("b"), b"forged")
        learner.put(keys.model("a"), b"after")
        assert wait_until(lambda: (keys.model("a"), b"after") in got, 10)
        assert wait_until(lambda: (keys.model("b"), b"forged") in got, 1.0) is False
    finally:
        for session in reversed(sessions):
            session.close()

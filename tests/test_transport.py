"""Shared zenoh layer across real OS processes on loopback: embedded peers, router, shutdown.

Child processes run this file as a script (`python tests/test_transport.py ROLE`); they take
commands on stdin and report JSON lines on stdout, so every wait is on a condition.
"""

from __future__ import annotations

import json
import os
import queue
import re
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
from proc_harness import JsonProc
from quill.ports import free_port_range

ROOT = Path(__file__).resolve().parents[1]
TIMEOUT = 30.0


# --- child side --------------------------------------------------------------------------


_out = threading.Lock()


def _emit(**row: object) -> None:
    with _out:
        sys.stdout.write(json.dumps(row) + "\n")
        sys.stdout.flush()


def child_main(role: str, name: str) -> int:
    """A test process: a service with a subscriber, an echo queryable and a liveliness watch."""
    from quill import transport
    from quill.messages.base import MessageError
    from quill.messages.events import ErrorReply

    if role == "router":
        return transport.run_router()
    with transport.ServiceRunner(name) as runner:
        session = runner.session
        session.declare_subscriber(
            "quill/test/**",
            lambda s: _emit(
                ev="sample",
                key=str(s.key_expr),
                data=s.payload.to_string(),
                ts=transport.sample_time_ns(s),
            ),
        )
        transport.watch_alive(session, lambda svc, up: _emit(ev="alive", service=svc, up=up))

        def echo(req: ErrorReply, key: str) -> ErrorReply:
            if req.code == "fail":
                raise MessageError("refused", "asked to fail")
            return ErrorReply(code=req.code, message=f"{name}:{req.message}")

        transport.serve(session, name, "echo", f"quill/test/echo/{name}", ErrorReply, echo)
        _emit(ev="ready", zid=str(session.zid()))
        threading.Thread(target=_commands, args=(runner, name), daemon=True).start()
        runner.wait()
    _emit(ev="closed")
    return 0


def _commands(runner, name: str) -> None:
    """Serve stdin commands: put KEY DATA | get KEY MESSAGE | info | stop."""
    from quill import transport
    from quill.messages.events import ErrorReply

    session = runner.session
    for line in sys.stdin:
        cmd, *rest = line.strip().split(maxsplit=2)
        if cmd == "put":
            session.put(rest[0], rest[1].strip())
        elif cmd == "get":
            t0 = time.monotonic()
            try:
                rep = transport.request(
                    session,
                    rest[0],
                    ErrorReply(code="ok", message=rest[1]),
                    ErrorReply,
                    timeout=5.0,
                )
                _emit(ev="reply", code=rep.code, message=rep.message)
            except transport.RequestError as exc:
                _emit(
                    ev="reply_error",
                    code=exc.code,
                    message=str(exc),
                    t=round(time.monotonic() - t0, 3),
                )
        elif cmd == "info":
            info = session.info
            _emit(
                ev="info",
                peers=[str(z) for z in info.peers_zid()],
                routers=[str(z) for z in info.routers_zid()],
                alive=sorted(transport.alive_services(session)),
            )
        elif cmd == "stop":
            runner.stop()


# --- test side ---------------------------------------------------------------------------


class Child(JsonProc):
    """This file run as a child in a role, speaking JSON lines, taking commands on stdin."""

    def __init__(self, args: list[str], env: dict[str, str]) -> None:
        super().__init__(args, env, stdin=True)
        self.name = args[-1]

    def wait_info(self, predicate, timeout: float = TIMEOUT) -> dict:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            self.send("info")
            row = self.expect(ev="info")
            if predicate(row):
                return row
            time.sleep(0.1)
        raise AssertionError(f"{self.name}: condition on info never held; last {row}")


@pytest.fixture
def proc_class() -> type[Child]:
    return Child


@pytest.fixture
def spawn(spawn):
    """spawn(role, name, **env): this file as a child (tests/conftest.py's spawn kills it)."""

    def _spawn(role: str, name: str, **env: str) -> Child:
        return spawn([__file__, role, name], {**os.environ, **env})

    return _spawn


@pytest.fixture
def embedded_env() -> dict[str, str]:
    return {
        "QUILL_MODE": "peer",
        "QUILL_PORT_BASE": str(free_port_range(6)),
        "QUILL_PEER_SLOTS": "6",
    }


def test_three_embedded_peers_see_each_other(spawn, embedded_env):
    names = ("alpha", "beta", "gamma")
    kids = [spawn("peer", n, **embedded_env) for n in names]
    for kid in kids:
        kid.expect(ev="ready")
    for kid in kids:
        row = kid.wait_info(lambda r: set(names) <= set(r["alive"]) and len(r["peers"]) == 2)
        assert not row["routers"]
    kids[0].send("put quill/test/hello from-alpha")
    for kid in kids:
        row = kid.expect(ev="sample", key="quill/test/hello")
        assert row["data"] == "from-alpha"
        assert row["ts"] and abs(row["ts"] - time.time_ns()) < 60e9
    kids[1].send("get quill/test/echo/gamma ping")
    assert kids[1].expect(ev="reply")["message"] == "gamma:ping"


def test_query_across_processes_and_no_reply(spawn, embedded_env):
    a, b = spawn("peer", "alpha", **embedded_env), spawn("peer", "beta", **embedded_env)
    for kid in (a, b):
        kid.expect(ev="ready")
    a.wait_info(lambda r: {"alpha", "beta"} <= set(r["alive"]))
    a.send("get quill/test/echo/beta hi")
    assert a.expect(ev="reply")["message"] == "beta:hi"
    a.send("get quill/test/echo/nobody hi")
    assert a.expect(ev="reply_error")["code"] == "no_service"  # nothing was sent


def test_error_reply_and_event_in_process(embedded_env):
    from quill import keys, transport
    from quill.config import load_settings
    from quill.messages.base import MessageError
    from quill.messages.events import ErrorReply, Event

    settings = load_settings(embedded_env)
    events: queue.Queue[Event] = queue.Queue()

    def handler(req: ErrorReply, key: str) -> ErrorReply:
        if req.code == "fail":
            raise MessageError("refused", "asked to fail")
        return req

    with transport.ServiceRunner("probe", settings, signals=False) as runner:
        s = runner.session
        s.declare_subscriber(
            keys.event("probe", "echo"),
            lambda smp: events.put(Event.from_json(smp.payload.to_bytes())),
        )
        transport.serve(s, "probe", "echo", "quill/test/probe", ErrorReply, handler)
        ok = transport.request(s, "quill/test/probe", ErrorReply(code="a", message="b"), ErrorReply)
        assert (ok.code, ok.message) == ("a", "b")
        ev = events.get(timeout=5)
        assert ev.ok and ev.request["code"] == "a" and ev.reply["message"] == "b"
        with pytest.raises(transport.RequestError) as err:
            transport.request(
                s, "quill/test/probe", ErrorReply(code="fail", message=""), ErrorReply
            )
        assert err.value.code == "refused"
        ev = events.get(timeout=5)
        assert not ev.ok and ev.error.code == "refused"
        s.put("quill/test/x", b"")  # no crash on an unrelated put
        for r in s.get("quill/test/probe", payload=b"{not json", timeout=5):
            assert ErrorReply.from_json(r.err.payload.to_bytes()).code == "bad_json"
        assert not events.get(timeout=5).ok


def test_liveliness_disappears_when_a_process_is_killed(spawn, embedded_env):
    watcher = spawn("peer", "watcher", **embedded_env)
    watcher.expect(ev="ready")
    victim = spawn("peer", "victim", **embedded_env)
    victim.expect(ev="ready")
    watcher.expect(ev="alive", service="victim", up=True)
    victim.proc.kill()
    victim.proc.wait(5)
    t0 = time.monotonic()
    watcher.expect(ev="alive", service="victim", up=False, timeout=15)
    assert time.monotonic() - t0 < 15
    reborn = spawn("peer", "victim", **embedded_env)  # takes the freed slot again
    reborn.expect(ev="ready")
    watcher.expect(ev="alive", service="victim", up=True)


def test_restarted_lower_slot_is_reached_again(spawn, embedded_env):
    first = spawn("peer", "first", **embedded_env)
    first.expect(ev="ready")
    second = spawn("peer", "second", **embedded_env)  # higher slot: it dials "first"
    second.expect(ev="ready")
    second.expect(ev="alive", service="first", up=True)
    first.proc.kill()
    first.proc.wait(5)
    second.expect(ev="alive", service="first", up=False)
    again = spawn("peer", "again", **embedded_env)  # takes the freed lowest slot
    again.expect(ev="ready")
    second.expect(ev="alive", service="again", up=True)  # "second" re-dialled it
    again.send("put quill/test/after-restart hi")
    assert second.expect(ev="sample", key="quill/test/after-restart")["data"] == "hi"


def test_wait_matching_needs_a_subscriber(embedded_env):
    from quill import transport
    from quill.config import load_settings

    with transport.ServiceRunner("lonely", load_settings(embedded_env), signals=False) as r:
        pub = r.session.declare_publisher("quill/test/nobody")
        assert not transport.wait_matching(pub, 0.3)
        r.session.declare_subscriber("quill/test/**", lambda _s: None)
        assert transport.wait_matching(pub, 5)


def test_router_topology_two_clients(spawn):
    port = free_port_range(1)
    endpoint = f"tcp/127.0.0.1:{port}"
    router = spawn("router", "router", QUILL_LISTEN=endpoint)
    env = {"QUILL_MODE": "client", "QUILL_CONNECT": endpoint}
    router.wait_alive("router", TIMEOUT, env=env)
    c1, c2 = spawn("peer", "client-one", **env), spawn("peer", "client-two", **env)
    for kid in (c1, c2):
        kid.expect(ev="ready")
        row = kid.wait_info(lambda r: {"client-one", "client-two", "router"} <= set(r["alive"]))
        assert row["routers"] and not row["peers"]
    c1.send("put quill/test/via-router one")
    assert c2.expect(ev="sample", key="quill/test/via-router")["data"] == "one"
    c2.send("get quill/test/echo/client-one two")
    assert c2.expect(ev="reply")["message"] == "client-one:two"
    for kid in (c1, c2, router):
        assert kid.stop() == 0


def test_client_without_router_fails_clearly(spawn):
    port = free_port_range(1)
    kid = spawn(
        "peer",
        "lonely",
        QUILL_MODE="client",
        QUILL_CONNECT=f"tcp/127.0.0.1:{port}",
        QUILL_CONNECT_TIMEOUT="0.5",
    )
    assert kid.wait(TIMEOUT) != 0
    assert "could not connect to a zenoh router" in "\n".join(kid.err)


def test_sigterm_and_sigint_close_cleanly(spawn, embedded_env):
    a, b = spawn("peer", "alpha", **embedded_env), spawn("peer", "beta", **embedded_env)
    for kid in (a, b):
        kid.expect(ev="ready")
    a.wait_info(lambda r: {"alpha", "beta"} <= set(r["alive"]))
    assert b.stop(signal.SIGTERM) == 0
    b.expect(ev="closed")
    a.expect(ev="alive", service="beta", up=False)
    assert a.stop(signal.SIGINT) == 0
    a.expect(ev="closed")
    for kid in (a, b):  # no process left behind, not even a zombie child of ours
        assert kid.proc.poll() is not None
        assert not Path(f"/proc/{kid.proc.pid}").exists()


def _make_certs(tmp: Path) -> tuple[Path, Path, Path]:
    def run(args: str) -> None:
        subprocess.run(["openssl", *args.split()], cwd=tmp, check=True, capture_output=True)

    key = "-newkey ec -pkeyopt ec_paramgen_curve:prime256v1 -nodes"
    run(f"req -x509 {key} -keyout ca.key -out ca.pem -days 2 -subj /CN=quill-test-ca")
    run(f"req {key} -keyout srv.key -out srv.csr -subj /CN=localhost")
    (tmp / "ext.cnf").write_text("subjectAltName=DNS:localhost,IP:127.0.0.1\n")
    run(
        "x509 -req -in srv.csr -CA ca.pem -CAkey ca.key -CAcreateserial -out srv.pem -days 2 "
        "-extfile ext.cnf"
    )
    return tmp / "ca.pem", tmp / "srv.pem", tmp / "srv.key"


def test_router_with_tls_and_password(spawn, tmp_path):
    if subprocess.run(["which", "openssl"], capture_output=True).returncode != 0:
        pytest.skip("openssl is not installed; cannot make test certificates")
    ca, cert, key = _make_certs(tmp_path)
    (tmp_path / "users.txt").write_text("quill:s3cret\n")
    endpoint = f"tls/localhost:{free_port_range(1)}"
    router = spawn(
        "router",
        "router",
        QUILL_LISTEN=endpoint,
        QUILL_TLS_ROOT_CA=str(ca),
        QUILL_TLS_CERT=str(cert),
        QUILL_TLS_KEY=str(key),
        QUILL_AUTH_DICTIONARY=str(tmp_path / "users.txt"),
        QUILL_USER="quill",
        QUILL_PASSWORD="s3cret",
    )
    env = {
        "QUILL_MODE": "client",
        "QUILL_CONNECT": endpoint,
        "QUILL_TLS_ROOT_CA": str(ca),
        "QUILL_USER": "quill",
        "QUILL_CONNECT_TIMEOUT": "1.5",
    }
    wait_env = {**env, "QUILL_PASSWORD": "s3cret", "QUILL_CONNECT_TIMEOUT": str(TIMEOUT)}
    router.wait_alive("router", TIMEOUT, env=wait_env)
    good = spawn("peer", "good", QUILL_PASSWORD="s3cret", **env)
    good.expect(ev="ready")
    good.wait_info(lambda r: "router" in r["alive"])
    bad = spawn("peer", "bad", QUILL_PASSWORD="wrong", **env)
    assert bad.proc.wait(TIMEOUT) != 0
    notls = spawn(
        "peer",
        "plain",
        QUILL_MODE="client",
        QUILL_PASSWORD="s3cret",
        QUILL_USER="quill",
        QUILL_CONNECT_TIMEOUT="1",
        QUILL_CONNECT=endpoint.replace("tls/", "tcp/"),
    )
    assert notls.proc.wait(TIMEOUT) != 0
    assert good.stop() == 0 and router.stop() == 0


def test_work_queue_is_bounded():
    from quill.transport import WorkQueue

    started, gate = threading.Event(), threading.Event()
    work = WorkQueue("t", maxsize=2, workers=1)
    done: list[int] = []
    assert work.submit(lambda: (started.set(), gate.wait(10)))
    assert started.wait(5)
    accepted = [work.submit(lambda i=i: done.append(i)) for i in range(5)]
    assert accepted == [True, True, False, False, False] and work.rejected == 3
    gate.set()
    work.close()
    assert done == [0, 1]


def test_settings_from_file_and_env(tmp_path):
    from quill.config import ConfigError, load_settings

    cfg = tmp_path / "quill.yaml"
    cfg.write_text("mode: client\nconnect: [tcp/r:7447]\nrecorder: {exclude: [quill/x/**]}\n")
    s = load_settings({"QUILL_CONFIG": str(cfg), "QUILL_PASSWORD": "p", "QUILL_USER": "u"})
    assert s.mode == "client" and s.connect == ["tcp/r:7447"]
    assert s.recorder.exclude == ["quill/x/**"] and s.recorder.include == ["quill/**"]
    assert s.redacted()["password"] == "***"
    s = load_settings(
        {
            "QUILL_CONFIG": str(cfg),
            "QUILL_MODE": "peer",
            "QUILL_RECORD_INCLUDE": "quill/a/**,quill/b/**",
            "QUILL_DATA": "/a:/b",
        }
    )
    assert s.mode == "peer" and s.recorder.include == ["quill/a/**", "quill/b/**"]
    assert s.recorder.exclude == ["quill/x/**"] and [str(p) for p in s.data] == ["/a", "/b"]
    with pytest.raises(ConfigError, match="mode"):
        load_settings({"QUILL_MODE": "satellite"})
    with pytest.raises(ConfigError, match="boolean"):
        load_settings({"QUILL_TLS_MTLS": "maybe"})
    (tmp_path / "bad.yaml").write_text("- a list\n")
    with pytest.raises(ConfigError, match="mapping"):
        load_settings({"QUILL_CONFIG": str(tmp_path / "bad.yaml")})


def test_env_vars_lists_exactly_what_config_reads():
    from quill import config

    source = Path(config.__file__).read_text()
    body = source.split("ENV_VARS", 2)[2]  # everything after the table itself
    read = set(re.findall(r'"(QUILL_[A-Z_]+)"', body))
    assert read == set(config.ENV_VARS)


def test_compose_files_only_set_variables_quill_reads():
    from quill.config import ENV_VARS

    files = list((ROOT / "compose").glob("*.y*ml")) if (ROOT / "compose").exists() else []
    if not files:
        pytest.skip("no compose files yet")
    import yaml

    for path in files:
        doc = yaml.safe_load(path.read_text()) or {}
        for name, svc in (doc.get("services") or {}).items():
            env = svc.get("environment") or {}
            names = env.keys() if isinstance(env, dict) else [e.split("=", 1)[0] for e in env]
            unknown = {n for n in names if n.startswith("QUILL_")} - set(ENV_VARS)
            assert not unknown, f"{path.name}:{name} sets {unknown}, which quill does not read"


def test_keys_validate_and_round_trip():
    from quill import keys

    for ch in "a/*%$#?é7":
        assert keys.char_of(keys.model(ch)) == ch
        assert "*" not in keys.demo(ch) and keys.validate(keys.synth(ch))
    for bad in ("", "ab", " ", "\t"):
        with pytest.raises(keys.KeyExprError):
            keys.model(bad)
    with pytest.raises(keys.KeyExprError):
        keys.alive("Bad Name")
    with pytest.raises(keys.KeyExprError):
        keys.controller("fly")
    with pytest.raises(keys.KeyExprError):
        keys.validate("quill/*/x")
    assert keys.event("recorder", "control") == "quill/events/recorder/control"
    assert keys.service_of_alive(keys.alive("synthesizer")) == "synthesizer"


if __name__ == "__main__":
    sys.exit(child_main(sys.argv[1], sys.argv[2]))

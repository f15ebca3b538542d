"""Deployment: the compose file, the router topology end to end, `quill up` under SIGINT."""

from __future__ import annotations

import json
import re
import signal
import subprocess
import sys

import pytest
import yaml
from quill.ports import free_port_range
from quill.transport import wait_until
from svc_harness import ROOT, pid_gone, quill_env

COMPOSE = ROOT / "compose"
SERVICES = ("learner", "synthesizer", "controller", "recorder", "tablet")


@pytest.fixture(scope="module")
def compose() -> dict:
    return yaml.safe_load((COMPOSE / "docker-compose.yml").read_text())


def test_compose_file_matches_the_cli_and_the_settings(compose, capsys):
    from quill.cli import main
    from quill.config import ENV_VARS

    services = compose["services"]
    router = services["router"]
    assert router["image"].startswith("eclipse/zenoh")
    assert any("7447" in str(arg) for arg in router["command"])
    for name in SERVICES:
        svc = services[name]
        command = svc["command"]
        assert command[0] == "quill", name
        capsys.readouterr()
        # --help after the options: the command exists and parses them (else exit 2)
        assert main([*command[1:], "--help"]) == 0, capsys.readouterr().err
        assert f"quill {command[1]}" in capsys.readouterr().out, name
        env = svc["environment"]
        assert set(env) <= set(ENV_VARS), set(env) - set(ENV_VARS)
        assert env["QUILL_MODE"] == "client"
        assert env["QUILL_CONNECT"] == "tls/router:7447"  # TLS + user/password + ACL
        assert "router" in svc["depends_on"]
        assert svc["build"]["dockerfile"] == "compose/Dockerfile"
    assert {"models", "recordings"} <= set(compose["volumes"])
    mounts = {
        re.sub(r":(ro|rw)$", "", m).rsplit(":", 1)[1]
        for name in SERVICES
        for m in services[name].get("volumes", [])
    }
    assert {"/models", "/recordings", "/data"} <= mounts
    dockerfile = (COMPOSE / "Dockerfile").read_text()
    assert re.search(r"^FROM python:3\.11-slim", dockerfile, re.M)
    assert "uv sync --frozen" in dockerfile
    assert (COMPOSE / "README.md").exists()


def test_router_topology_end_to_end(spawn, tmp_path, model_dir, uji_v1_dir):
    """A Python zenoh router, services in client mode, a client-mode client: a real query."""
    from quill.client import QuillClient
    from quill.config import load_settings

    endpoint = f"tcp/127.0.0.1:{free_port_range(1)}"
    router = spawn(["-m", "quill.transport.router"], quill_env(QUILL_LISTEN=endpoint))
    env = quill_env(
        QUILL_MODE="client",
        QUILL_CONNECT=endpoint,
        QUILL_MODEL_DIR=str(model_dir),
        QUILL_DATA=str(uji_v1_dir),
    )
    router.wait_alive("router", env=env)
    learner = spawn(["-m", "quill.cli", "learner"], env)
    synth = spawn(["-m", "quill.cli", "synthesizer"], env)
    learner.wait_alive("learner")
    synth.wait_alive("synthesizer")
    with QuillClient(load_settings(env), timeout=15.0) as quill:
        assert quill.session.info.routers_zid()  # connected through the router
        assert quill.alive() >= {"router", "learner", "synthesizer"}
        quill.wait_for_models("ab", timeout=30)
        letters = quill.synthesize("a", deform={"slant": 0.5}, count=2, seed=4)
        assert len(letters) == 2 and all(t.char == "a" for t in letters)
        for selector in ("quill/synth/b?count=3&seed=1", "quill/synth/b?count=3;seed=1"):
            replies = list(quill.session.get(selector, timeout=15.0))
            assert replies and replies[0].ok is not None
    # The command line, through the same running services.
    sample = tmp_path / "b.json"
    assert cli(env, "synth", "b", "--seed", "2", "--count", "2", "--out", sample) == ""
    doc = json.loads(sample.read_text())
    assert (doc["char"], doc["model"]["version"], len(doc["samples"])) == ("b", 1, 2)
    ack = json.loads(cli(env, "teach", "b", "--file", sample, "--sample", "1", "--writer", "cli"))
    assert (ack["schema"], ack["status"], ack["char"]) == ("quill.DemoAck", "accepted", "b")
    png = tmp_path / "a.png"
    out = cli(env, "synth", "a", "--deform", "slant=0.5", "--format", "png", "--out", png)
    assert out.startswith("wrote")
    assert png.read_bytes()[:4] == b"\x89PNG"
    for proc in (synth, learner, router):
        assert proc.stop(signal.SIGTERM) == 0


def cli(env: dict[str, str], *args) -> str:
    """Run `quill ARGS` in its own process; its stdout (fails the test on a non-zero exit)."""
    proc = subprocess.run(
        [sys.executable, "-m", "quill.cli", *map(str, args)],
        cwd=ROOT,
        env=env,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert proc.returncode == 0, (args, proc.stderr[-2000:])
    return proc.stdout.strip()


def test_quill_up_stops_every_service_on_sigint(spawn, env):
    up = spawn(["-m", "quill.cli", "up"], env)
    pids = {}
    for _ in SERVICES:
        m = up.expect(r"up: started (\w+) pid=(\d+)")
        pids[m.group(1)] = int(m.group(2))
    assert set(pids) == set(SERVICES)
    up.expect(r"up: all 5 services alive", timeout=180)
    up.proc.send_signal(signal.SIGINT)
    assert up.wait(60) == 0, up.err[-20:]
    stopped = up.expect(r"up: stopped \((.*)\)").group(1)
    assert all(f"{name}=0" in stopped for name in SERVICES), stopped
    assert wait_until(lambda: all(pid_gone(p) for p in pids.values()), 10)


def test_up_refuses_an_unknown_service(spawn, env):
    up = spawn(["-m", "quill.cli", "up", "--services", "learner", "nonesuch"], env)
    assert up.wait(60) == 2
    assert any("nonesuch" in line for line in up.err)
    assert not any(line.startswith("up: started") for line in up.out)

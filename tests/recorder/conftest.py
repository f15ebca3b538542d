"""Fixtures for recorder tests (helpers live in recorder_harness)."""

from __future__ import annotations

import os

import pytest
from recorder_harness import Proc

from shared.ports import free_port_range


@pytest.fixture
def quill_env(tmp_path) -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if not k.startswith("QUILL_")}
    env.update(
        QUILL_MODE="peer",
        QUILL_PORT_BASE=str(free_port_range(6)),
        QUILL_PEER_SLOTS="6",
        QUILL_RECORDINGS_DIR=str(tmp_path / "rec"),
    )
    return env


@pytest.fixture
def spawn():
    procs: list[Proc] = []

    def _spawn(args: list[str], env: dict[str, str]) -> Proc:
        proc = Proc(args, env)
        procs.append(proc)
        return proc

    yield _spawn
    for p in procs:
        if p.proc.poll() is None:
            p.proc.kill()
            p.proc.wait(10)


@pytest.fixture
def bus(quill_env):
    """An in-process zenoh session of the test itself, on the test's loopback slots."""
    from shared.config import load_settings
    from shared.transport import ServiceRunner

    with ServiceRunner("test-driver", load_settings(quill_env), signals=False) as runner:
        yield runner.session

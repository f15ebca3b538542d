"""Fixtures for recorder tests (helpers live in recorder_harness)."""

from __future__ import annotations

import pytest
from proc_harness import quill_env as clean_env
from quill.ports import free_port_range
from recorder_harness import Proc


@pytest.fixture
def quill_env(tmp_path) -> dict[str, str]:
    return clean_env(
        QUILL_MODE="peer",
        QUILL_PORT_BASE=str(free_port_range(6)),
        QUILL_PEER_SLOTS="6",
        QUILL_RECORDINGS_DIR=str(tmp_path / "rec"),
    )


@pytest.fixture
def proc_class() -> type[Proc]:
    """`spawn` (tests/conftest.py) starts JSON-line processes here."""
    return Proc


@pytest.fixture
def bus(quill_env):
    """An in-process zenoh session of the test itself, on the test's loopback slots."""
    from quill.config import load_settings
    from quill.transport import ServiceRunner

    with ServiceRunner("test-driver", load_settings(quill_env), signals=False) as runner:
        yield runner.session

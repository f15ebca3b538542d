"""Fixtures for the service tests: a small trained model folder, per-test ports, child processes."""

from __future__ import annotations

import shutil

import pytest
from quill.ports import free_port_range
from svc_harness import Proc, quill_env


@pytest.fixture(scope="session")
def signer():
    """A learner signing key of the test session (quill.signing)."""
    from quill.signing import Signer, generate

    return Signer(generate())


@pytest.fixture
def model_dir(tmp_path, trained_models):
    """A private copy of the trained folder (the learner writes into it)."""
    dest = tmp_path / "models"
    shutil.copytree(trained_models, dest)
    return dest


@pytest.fixture
def env(tmp_path, model_dir, uji_v1_dir) -> dict[str, str]:
    """Embedded mode on this test's own loopback ports, its own folders, UJI v1 as the data."""
    return quill_env(
        QUILL_MODE="peer",
        QUILL_PORT_BASE=str(free_port_range(10)),
        QUILL_PEER_SLOTS="10",
        QUILL_MODEL_DIR=str(model_dir),
        QUILL_RECORDINGS_DIR=str(tmp_path / "recordings"),
        QUILL_DATA=str(uji_v1_dir),
    )


@pytest.fixture
def proc_class() -> type[Proc]:
    """`spawn` (tests/conftest.py) starts regex-awaited service processes here."""
    return Proc


@pytest.fixture
def client(env):
    """A QuillClient of the test itself, on the test's loopback slots."""
    from quill.client import QuillClient
    from quill.config import load_settings

    with QuillClient(load_settings(env), timeout=15.0) as quill:
        yield quill

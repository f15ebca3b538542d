"""The five services and a headless Chromium, started once for the tablet tests."""

from __future__ import annotations

import shutil
from pathlib import Path

import pytest

ARTIFACTS = Path(__file__).resolve().parents[1] / "artifacts"


@pytest.fixture(scope="package")
def stack(tmp_path_factory, trained_models, uji_v1_dir):
    """learner, synthesizer, controller (real time), recorder and the gateway, as processes."""
    from quill.bench.tablet import TabletStack

    work = tmp_path_factory.mktemp("tablet")
    models = work / "models"
    shutil.copytree(trained_models, models)
    with TabletStack(models, work / "stack", env={"QUILL_DATA": str(uji_v1_dir)}) as running:
        yield running


@pytest.fixture(scope="package")
def chromium():
    if not Path("/usr/bin/chromium").exists():
        pytest.skip("Debian chromium is not installed (apt-get install -y chromium)")
    from quill.bench.tablet import browser

    with browser() as b:
        yield b


@pytest.fixture
def page(stack, chromium):
    """The tutor page, connected, with the models listed."""
    pg = chromium.new_page(viewport={"width": 1400, "height": 980})
    pg.goto(stack.url + "/")
    pg.wait_for_function("tablet.hello && tablet.hello.models.length >= 2", timeout=30_000)
    yield pg
    pg.close()


@pytest.fixture(scope="package")
def artifacts() -> Path:
    ARTIFACTS.mkdir(exist_ok=True)
    return ARTIFACTS

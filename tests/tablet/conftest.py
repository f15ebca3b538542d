"""The five services and a headless Chromium, started once for the tablet tests."""

from __future__ import annotations

import re
import shutil
from pathlib import Path

import pytest

ARTIFACTS = Path(__file__).resolve().parents[1] / "artifacts"


def uji_subset(src: Path, dest: Path, chars: str) -> Path:
    """UJI v1 files whose character segments are only those of `chars` (the pen data stays:
    segments name strokes by index), so the learner's first retrain fits its legibility
    guard on a few letters instead of all 62 symbols."""
    dest.mkdir(parents=True, exist_ok=True)
    for path in sorted(src.glob("UJIpenchars-*")):
        lines = [
            line
            for line in path.read_text().splitlines()
            if not (m := re.match(r'^\.SEGMENT CHARACTER \S+ \? "(.)"', line))
            or m.group(1) in chars
        ]
        (dest / path.name).write_text("\n".join(lines) + "\n")
    return dest


@pytest.fixture(scope="package")
def stack(tmp_path_factory, trained_models, uji_v1_dir):
    """learner, synthesizer, controller (real time), recorder and the gateway, as processes."""
    from quill.bench.tablet import TabletStack

    work = tmp_path_factory.mktemp("tablet")
    models = work / "models"
    shutil.copytree(trained_models, models)
    data = uji_subset(uji_v1_dir, work / "uji-ab", "ab")
    running = TabletStack(models, work / "stack", env={"QUILL_DATA": str(data)}).start()
    try:
        yield running
    finally:
        running.stop(kill=True)  # nothing of theirs is looked at after the tests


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

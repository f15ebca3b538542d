"""Shared fixtures: the real datasets in ../shared/data (read in place, never copied)."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
DATA = Path(os.environ.get("QUILL_DATA", ROOT.parent / "shared" / "data"))


def _need(path: Path) -> Path:
    if not path.exists():
        pytest.skip(f"real data not found at {path}; set QUILL_DATA to ../shared/data")
    return path


@pytest.fixture(scope="session")
def uji_v1_dir() -> Path:
    return _need(DATA / "uji-v1")


@pytest.fixture(scope="session")
def unipen_dir() -> Path:
    return _need(DATA / "unipen")


@pytest.fixture(scope="session")
def uji_v1(uji_v1_dir):
    from quill.datasets import load_paths

    return load_paths([uji_v1_dir])


@pytest.fixture
def proc_class():
    """The kind of child process `spawn` starts (folders with their own harness override it)."""
    from proc_harness import Proc

    return Proc


@pytest.fixture
def spawn(proc_class):
    """Start child processes `python ARGS`; any still running at teardown is killed."""
    procs = []

    def _spawn(args: list[str], env: dict[str, str]):
        proc = proc_class(args, env)
        procs.append(proc)
        return proc

    yield _spawn
    for p in procs:
        if p.proc.poll() is None:
            p.proc.kill()
            p.proc.wait(10)


TEST_CHARS = "ab"
TEST_PARAMS = {"kinematics": True, "n_estimators": 4, "random_state": 0}


@pytest.fixture(scope="session")
def trained_models(tmp_path_factory, uji_v1):
    """A model folder with 'a' and 'b' (kinematic, 4 trees) trained once per test session
    (the service and multi-host tests start their services on it)."""
    from quill import model_store
    from quill.training import select, train

    out = tmp_path_factory.mktemp("models")
    result = train(select(uji_v1.samples, TEST_CHARS), TEST_PARAMS, progress=False)
    assert set(result.snapshots) == set(TEST_CHARS), result.failed
    for char, payload in result.snapshots.items():
        model_store.save(out, payload, char)
    return out


@pytest.fixture(scope="session")
def study_model(tmp_path_factory, uji_v1):
    """20 characters of UJI writers 1-6 (no kinematics, 4 trees): the study tests' model."""
    from study_helpers import train_study_model

    return train_study_model(uji_v1, tmp_path_factory.mktemp("study-model"))


@pytest.fixture(scope="session")
def study_made(tmp_path_factory, study_model, uji_v1_dir):
    """A study made from `study_model` by `quill study make` (copy it before answering)."""
    from quill.cli import main

    out = tmp_path_factory.mktemp("study-made") / "study"
    args = ["study", "make", "--model", str(study_model), "--data", str(uji_v1_dir)]
    assert main([*args, "--out", str(out)]) == 0
    return out


WORDS = DATA.parent / "words" / "unipen"
LAYOUT_DONORS = ("kar",)  # 3,618 lowercase words of 32 writers


@pytest.fixture(scope="session")
def words_dir() -> Path:
    return _need(WORDS)


@pytest.fixture(scope="session")
def real_words(words_dir):
    """The words of one donor (quill.datasets.unipen_words)."""
    from quill.datasets.unipen_words import load_unipen_words

    return load_unipen_words(words_dir, donors=LAYOUT_DONORS)


@pytest.fixture(scope="session")
def word_layout(real_words):
    """A word layout learned once per session from 1,000 of those words."""
    from quill.word_layout import fit_layout

    return fit_layout(real_words.samples, max_words=1000)


@pytest.fixture(scope="session")
def chromium():
    """One headless Debian Chromium (Playwright's sync API) for every browser test: a second
    sync Playwright in the same process would find the first one's event loop running."""
    if not Path("/usr/bin/chromium").exists():
        pytest.skip(
            "Debian chromium is not installed (.ci/run installs it: apt-get install chromium)"
        )
    from quill.bench.tablet import browser

    with browser() as b:
        yield b

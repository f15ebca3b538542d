"""Import isolation: quill installed from its wheel into a fresh venv outside the checkout runs
`quill up` from a folder that holds stray `shared/` and `services/` packages, and its own
services (`quill_services.<name>`) start, not the strays."""

from __future__ import annotations

import shutil
import signal
import subprocess
import sys
from pathlib import Path

import pytest
from quill.transport import wait_until
from svc_harness import ROOT, quill_env

SERVICES = ("learner", "synthesizer", "controller", "recorder", "tablet")
STRAY = """from pathlib import Path
Path(__file__).resolve().parents[2].joinpath("STRAY-IMPORTED").write_text(__name__)
raise SystemExit("stray package imported")
"""


def _run(args: list[str], **kw) -> subprocess.CompletedProcess:
    proc = subprocess.run(args, capture_output=True, text=True, timeout=600, **kw)
    assert proc.returncode == 0, (args, proc.stdout[-2000:], proc.stderr[-2000:])
    return proc


@pytest.fixture(scope="module")
def installed(tmp_path_factory) -> Path:
    """A venv outside the checkout with quill's wheel and its locked dependencies."""
    uv = shutil.which("uv")
    assert uv, "uv is needed to build the wheel (pip install uv)"
    base = tmp_path_factory.mktemp("install")
    _run([uv, "build", "--wheel", "--out-dir", str(base / "dist"), str(ROOT)])
    wheel = next((base / "dist").glob("quill_handwriting-*.whl"))
    reqs = _run(
        [
            uv,
            "export",
            "--frozen",
            "--no-dev",
            "--no-emit-project",
            "--no-hashes",
            "-q",
            "--project",
            str(ROOT),
        ]
    ).stdout
    (base / "requirements.txt").write_text(reqs)
    venv = base / "venv"
    _run([uv, "venv", "-q", "--python", sys.executable, str(venv)])
    _run(
        [
            uv,
            "pip",
            "install",
            "-q",
            "--python",
            str(venv / "bin" / "python"),
            "-r",
            str(base / "requirements.txt"),
            str(wheel),
        ]
    )
    return venv


def test_wheel_holds_only_the_unique_roots(installed):
    site = next(installed.glob("lib/python*/site-packages"))
    assert (site / "quill" / "py.typed").exists()
    assert (site / "quill_services" / "learner").is_dir()
    assert not (site / "shared").exists() and not (site / "services").exists()


def test_quill_up_from_a_folder_with_stray_packages(installed, tmp_path, model_dir, uji_v1_dir):
    work = tmp_path / "elsewhere"
    for pkg in ("shared", "services", "services/learner", "services/synthesizer"):
        (work / pkg).mkdir(parents=True)
        (work / pkg / "__init__.py").write_text(STRAY)
    (work / "services" / "learner" / "__main__.py").write_text(STRAY)
    env = quill_env(
        QUILL_MODE="peer",
        QUILL_PORT_BASE=str(__import__("quill.ports").ports.free_port_range(10)),
        QUILL_PEER_SLOTS="10",
        QUILL_MODEL_DIR=str(model_dir),
        QUILL_RECORDINGS_DIR=str(tmp_path / "recordings"),
        QUILL_DATA=str(uji_v1_dir),
    )
    env.pop("PYTHONPATH", None)
    env.pop("VIRTUAL_ENV", None)
    log = tmp_path / "up.log"
    with open(log, "w") as out:
        up = subprocess.Popen(
            [str(installed / "bin" / "quill"), "up"],
            cwd=work,
            env=env,
            stdout=out,
            stderr=subprocess.STDOUT,
            text=True,
        )
    try:
        ready = wait_until(
            lambda: "all 5 services alive" in log.read_text() or up.poll() is not None,
            240,
            interval=0.2,
        )
        text = log.read_text()
        assert ready and up.poll() is None, text[-3000:]
        for name in SERVICES:
            assert f"started {name}" in text, text[-3000:]
        up.send_signal(signal.SIGINT)
        assert up.wait(60) == 0, log.read_text()[-3000:]
    finally:
        if up.poll() is None:
            up.kill()
            up.wait(10)
    assert not (work / "STRAY-IMPORTED").exists(), (work / "STRAY-IMPORTED").read_text()
    assert ROOT.as_posix() not in log.read_text()  # nothing ran from the checkout

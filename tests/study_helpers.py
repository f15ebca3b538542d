"""What the study tests share: a 20-character model of UJI writers 1-6, a study made from it
with the real `quill study make`, and the study page served by uvicorn in a thread."""

from __future__ import annotations

import socket
import threading
from contextlib import contextmanager
from pathlib import Path

from quill.transport.waiting import wait_until

STUDY_CHARS = "abcdefghijklmnopqrst"
TRAIN_WRITERS = [f"uji-w0{i}" for i in range(1, 7)]
HELD_OUT = ["uji-w07", "uji-w08", "uji-w09"]
CHROMIUM = "/usr/bin/chromium"
CHROMIUM_ARGS = [
    "--no-sandbox",
    "--disable-gpu",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--no-first-run",
]


def train_study_model(uji_v1, out: Path) -> Path:
    """20 characters, writers 1-6 only, a small ensemble without kinematics (0.2 s)."""
    from quill import model_store
    from quill.training import select, train

    samples = select(uji_v1.samples, STUDY_CHARS, TRAIN_WRITERS)
    result = train(samples, {"kinematics": False, "n_estimators": 4}, progress=False)
    assert set(result.snapshots) == set(STUDY_CHARS), result.failed
    for char, payload in result.snapshots.items():
        model_store.save(out, payload, char)
    return out


@contextmanager
def serve_study(study_dir: Path, publish=None):
    """The study routes mounted at /study on a tiny Starlette app, served by uvicorn in a
    thread on an ephemeral loopback port; yields the base URL."""
    import uvicorn
    from quill_services.tablet.study import study_routes
    from starlette.applications import Starlette
    from starlette.routing import Mount

    app = Starlette(routes=[Mount("/study", routes=study_routes(study_dir, publish))])
    sock = socket.socket()
    sock.bind(("127.0.0.1", 0))
    port = sock.getsockname()[1]
    config = uvicorn.Config(app, log_level="warning", lifespan="off", access_log=False)
    server = uvicorn.Server(config)
    thread = threading.Thread(target=server.run, kwargs={"sockets": [sock]}, daemon=True)
    thread.start()
    if not wait_until(lambda: server.started or not thread.is_alive(), 20) or not server.started:
        raise RuntimeError("the study server did not start")
    try:
        yield f"http://127.0.0.1:{port}/study/"
    finally:
        server.should_exit = True
        thread.join(10)
        sock.close()

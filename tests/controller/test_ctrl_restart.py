"""Exactly-once writes (issue 14, defect 3): a controller killed mid-letter and restarted within
the client's timeout does not write that letter again.

Before, `transport.request` re-sent a query that got zero replies; the restarted controller
then wrote the letter again from t = 0. Now the query that reached a controller is not sent
again (the client gets `no_reply`). Measured with quill.trust_probes (figure
`duplicate_writes`, 0).
"""

from __future__ import annotations

import os
import subprocess
import sys
import uuid
from pathlib import Path

import numpy as np
from quill.config import load_settings
from quill.messages.trajectory import StrokeMsg, Trajectory
from quill.ports import free_port_range
from quill.transport import open_session, wait_alive

ROOT = Path(__file__).resolve().parents[2]
SLOTS = 4


def _slow_line() -> Trajectory:
    """A 60 mm line over 4 s: long enough to kill the controller while it writes."""
    t = np.linspace(0.0, 4.0, 201)
    s = np.linspace(0.0, 1.0, 201)
    x = 60.0 * (10 * s**3 - 15 * s**4 + 6 * s**5)
    return Trajectory(char="-", strokes=[StrokeMsg.from_arrays(t, x, np.zeros_like(x))])


def test_a_write_interrupted_by_a_controller_restart_is_not_written_again():
    from quill.trust_probes import duplicate_writes_after_restart

    env = {k: v for k, v in os.environ.items() if not k.startswith("QUILL_")}
    env.update(QUILL_MODE="peer", QUILL_PORT_BASE=str(free_port_range(SLOTS)))
    env["QUILL_PEER_SLOTS"] = str(SLOTS)
    settings = load_settings(env=env)
    procs: list[subprocess.Popen] = []

    def start() -> None:
        procs.append(
            subprocess.Popen(
                [sys.executable, "-m", "quill_services.controller", "--realtime"],
                cwd=ROOT,
                env=env,
                stdout=subprocess.DEVNULL,
                stderr=subprocess.PIPE,
            )
        )

    session = open_session(settings)
    try:
        start()
        assert wait_alive(session, "controller", 120, cancel=lambda: procs[-1].poll() is not None)

        def kill() -> None:
            procs[-1].kill()
            procs[-1].wait(10)

        def restart() -> None:
            start()
            ok = wait_alive(session, "controller", 120, cancel=lambda: procs[-1].poll() is not None)
            assert ok, "the controller did not come back"

        got = duplicate_writes_after_restart(
            session, kill, restart, _slow_line(), str(uuid.uuid4()), timeout=150.0
        )
        print(
            f"duplicate_writes={got.duplicate_writes} client={got.client_code} "
            f"restart={got.kill_to_alive_s:.1f} s"
        )
        assert got.duplicate_writes == 0 and got.client_code == "no_reply", got
    finally:
        session.close()
        for proc in procs:
            if proc.poll() is None:
                proc.kill()
                proc.wait(10)

"""Child processes for tests: `python ARGS` in the project folder, output read by threads.

stdout lines go through `Proc.parse` into a queue (tests wait on it with a timeout); stdout and
stderr lines are also kept in `out` and `err` for error messages. Subclasses add the waits.
"""

from __future__ import annotations

import os
import queue
import signal
import subprocess
import sys
import threading
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]


def quill_env(**extra: str) -> dict[str, str]:
    """The test process's environment without any QUILL_* setting, plus `extra`."""
    env = {k: v for k, v in os.environ.items() if not k.startswith("QUILL_")}
    env["PYTHONUNBUFFERED"] = "1"
    env.update(extra)
    return env


class Proc:
    """A child process whose stdout lines are parsed into `lines` and kept in `out`."""

    def __init__(self, args: list[str], env: dict[str, str]) -> None:
        self.args = args
        self.proc = subprocess.Popen(
            [sys.executable, *args],
            cwd=ROOT,
            env=env,
            text=True,
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            stdin=subprocess.DEVNULL,
        )
        self.pid = self.proc.pid
        self.lines: queue.Queue[Any] = queue.Queue()
        self.out: list[str] = []
        self.err: list[str] = []
        threading.Thread(target=self._read, args=(self.proc.stdout, True), daemon=True).start()
        threading.Thread(target=self._read, args=(self.proc.stderr, False), daemon=True).start()

    def parse(self, line: str) -> Any:
        """What a stdout line is queued as (the line itself here)."""
        return line

    def _read(self, stream, is_out: bool) -> None:
        for raw in stream:
            line = raw.rstrip("\n")
            (self.out if is_out else self.err).append(line)
            if is_out:
                self.lines.put(self.parse(line))

    def alive(self) -> bool:
        return self.proc.poll() is None

    def stop(self, sig: int = signal.SIGTERM, timeout: float = 30.0) -> int:
        if self.proc.poll() is None:
            self.proc.send_signal(sig)
        return self.proc.wait(timeout)

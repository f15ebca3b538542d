"""Child processes for tests: `python ARGS` in the project folder, output read by threads.

stdout lines go through `Proc.parse` into a queue (tests wait on it with a timeout); stdout and
stderr lines are also kept in `out` and `err` for error messages. Subclasses add the waits.
A service child is ready when its liveliness token is visible: `Proc.wait_alive(service)`
(never a line it prints).
"""

from __future__ import annotations

import json
import os
import queue
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
JSON_TIMEOUT = 30.0  # s, default wait of JsonProc.expect
ALIVE_TIMEOUT = 120.0  # s, default wait of Proc.wait_alive (a cold start imports scikit-learn)


def quill_env(**extra: str) -> dict[str, str]:
    """The test process's environment without any QUILL_* setting, plus `extra`."""
    env = {k: v for k, v in os.environ.items() if not k.startswith("QUILL_")}
    env["PYTHONUNBUFFERED"] = "1"
    env.update(extra)
    return env


class Proc:
    """A child process whose stdout lines are parsed into `lines` and kept in `out`."""

    def __init__(self, args: list[str], env: dict[str, str], stdin: bool = False) -> None:
        self.args = args
        self.env = env
        self.proc = subprocess.Popen(
            [sys.executable, *args],
            cwd=ROOT,
            env=env,
            text=True,
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            stdin=subprocess.PIPE if stdin else subprocess.DEVNULL,
        )
        self.pid = self.proc.pid
        self.lines: queue.Queue[Any] = queue.Queue()
        self.out: list[str] = []
        self.err: list[str] = []
        self._readers = [
            threading.Thread(target=self._read, args=(stream, is_out), daemon=True)
            for stream, is_out in ((self.proc.stdout, True), (self.proc.stderr, False))
        ]
        for reader in self._readers:
            reader.start()

    def parse(self, line: str) -> Any:
        """What a stdout line is queued as (the line itself here; None: not queued)."""
        return line

    def _read(self, stream, is_out: bool) -> None:
        for raw in stream:
            line = raw.rstrip("\n")
            (self.out if is_out else self.err).append(line)
            if is_out and (item := self.parse(line)) is not None:
                self.lines.put(item)

    def wait_alive(
        self, service: str, timeout: float = ALIVE_TIMEOUT, env: dict[str, str] | None = None
    ) -> None:
        """Wait until `service`'s liveliness token is visible, from a session of `env` (default
        the child's own settings); fail at once if the child exits first."""
        from quill.config import load_settings
        from quill.transport import open_session, wait_alive

        session = open_session(load_settings(self.env if env is None else env))
        try:
            exited = lambda: self.proc.poll() is not None  # noqa: E731
            ok = wait_alive(session, service, timeout, cancel=exited)
        finally:
            session.close()
        if not ok:
            raise AssertionError(
                f"{self.args}: {service} not alive within {timeout} s (exit {self.proc.poll()}); "
                f"stdout: {self.out[-8:]}; stderr: {self.err[-15:]}"
            )

    def send(self, command: str) -> None:
        """One line to the child's stdin (started with stdin=True)."""
        self.proc.stdin.write(command + "\n")
        self.proc.stdin.flush()

    def wait(self, timeout: float) -> int:
        """The exit code, once the child has exited and all its output has been read."""
        code = self.proc.wait(timeout)
        for reader in self._readers:
            reader.join(timeout)
        return code

    def alive(self) -> bool:
        return self.proc.poll() is None

    def stop(self, sig: int = signal.SIGTERM, timeout: float = 30.0) -> int:
        if self.proc.poll() is None:
            self.proc.send_signal(sig)
        return self.proc.wait(timeout)


class JsonProc(Proc):
    """Stdout JSON lines as dicts (other non-blank lines as {"ev": "text", "text": ...});
    `expect` waits for a row matching the given fields ("text" by substring)."""

    def __init__(self, args: list[str], env: dict[str, str], stdin: bool = False) -> None:
        self.seen: list[dict] = []  # rows read but not yet matched by `expect`
        super().__init__(args, env, stdin)

    def parse(self, line: str) -> dict | None:
        if line.startswith("{"):
            try:
                return json.loads(line)
            except ValueError:
                pass
        return {"ev": "text", "text": line.strip()} if line.strip() else None

    def expect(self, timeout: float = JSON_TIMEOUT, **match: object) -> dict:
        def ok(row: dict) -> bool:
            return all(
                (str(v) in row.get("text", "")) if k == "text" else row.get(k) == v
                for k, v in match.items()
            )

        for row in self.seen:
            if ok(row):
                self.seen.remove(row)
                return row
        deadline = time.monotonic() + timeout
        while (left := deadline - time.monotonic()) > 0:
            try:
                row = self.lines.get(timeout=min(left, 0.5))
            except queue.Empty:
                if self.proc.poll() is not None and self.lines.empty():
                    break
                continue
            if ok(row):
                return row
            self.seen.append(row)
        err = "\n".join(self.err)[-2000:]
        raise AssertionError(
            f"{self.args}: no {match} within {timeout} s (exit {self.proc.poll()}); "
            f"saw {self.seen[-5:]}; stderr: {err}"
        )

    def rows(self, ev: str) -> list[dict]:
        """Every row of kind `ev` received so far (drains the queue)."""
        while True:
            try:
                self.seen.append(self.lines.get_nowait())
            except queue.Empty:
                break
        return [r for r in self.seen if r.get("ev") == ev]

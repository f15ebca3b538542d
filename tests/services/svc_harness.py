"""Service test harness: child processes, service start-up (awaited by liveliness), pid checks."""

from __future__ import annotations

import queue
import re
import time

from proc_harness import ROOT, quill_env
from proc_harness import Proc as BaseProc

__all__ = ["ROOT", "Proc", "quill_env", "start_learner", "start_synthesizer", "pid_gone"]

TIMEOUT = 90.0  # a cold start imports scikit-learn: slow on a loaded 2-core machine


class Proc(BaseProc):
    """A service child process; `expect` waits for a stdout line matching a pattern."""

    def expect(self, pattern: str, timeout: float = TIMEOUT) -> re.Match:
        """Wait for a stdout line matching the regex `pattern` (seen before or arriving)."""
        rx = re.compile(pattern)
        deadline = time.monotonic() + timeout
        while True:
            try:
                line = self.lines.get(timeout=max(0.0, min(0.5, deadline - time.monotonic())))
            except queue.Empty:
                if self.proc.poll() is not None and self.lines.empty():
                    break
                if time.monotonic() >= deadline:
                    break
                continue
            if m := rx.search(line):
                return m
        raise AssertionError(
            f"{self.args}: no line /{pattern}/ within {timeout} s (exit {self.proc.poll()}); "
            f"stdout: {self.out[-8:]}; stderr: {self.err[-15:]}"
        )


def start_learner(spawn, env: dict[str, str], *args: str) -> Proc:
    proc = spawn(["-m", "quill_services.learner", *args], env)
    proc.wait_alive("learner", TIMEOUT)
    return proc


def start_synthesizer(spawn, env: dict[str, str], *args: str) -> Proc:
    proc = spawn(["-m", "quill_services.synthesizer", *args], env)
    proc.wait_alive("synthesizer", TIMEOUT)
    return proc


def pid_gone(pid: int) -> bool:
    """True if no process (other than a zombie) has this pid."""
    try:
        with open(f"/proc/{pid}/stat") as fh:
            return fh.read().split(") ", 1)[1].startswith("Z")
    except FileNotFoundError:
        return True

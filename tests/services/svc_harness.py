"""Service test harness: free loopback ports, child processes with line-read output, waits."""

from __future__ import annotations

import os
import queue
import re
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
TIMEOUT = 90.0  # a cold start imports scikit-learn: slow on a loaded 2-core machine


def quill_env(**extra: str) -> dict[str, str]:
    """The test process's environment without any QUILL_* setting, plus `extra`."""
    env = {k: v for k, v in os.environ.items() if not k.startswith("QUILL_")}
    env["PYTHONUNBUFFERED"] = "1"
    env.update(extra)
    return env


class Proc:
    """A child process; its stdout and stderr lines are collected for `expect`."""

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
        self.lines: queue.Queue[str] = queue.Queue()
        self.out: list[str] = []
        self.err: list[str] = []
        threading.Thread(target=self._read, args=(self.proc.stdout, True), daemon=True).start()
        threading.Thread(target=self._read, args=(self.proc.stderr, False), daemon=True).start()

    def _read(self, stream, is_out: bool) -> None:
        for line in stream:
            (self.out if is_out else self.err).append(line.rstrip("\n"))
            if is_out:
                self.lines.put(line.rstrip("\n"))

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

    def alive(self) -> bool:
        return self.proc.poll() is None

    def stop(self, sig: int = signal.SIGTERM, timeout: float = 30.0) -> int:
        if self.proc.poll() is None:
            self.proc.send_signal(sig)
        return self.proc.wait(timeout)


def start_learner(spawn, env: dict[str, str], *args: str) -> Proc:
    proc = spawn(["-m", "services.learner", *args], env)
    proc.expect(r"learner: ready ")
    return proc


def start_synthesizer(spawn, env: dict[str, str], *args: str) -> Proc:
    proc = spawn(["-m", "services.synthesizer", *args], env)
    proc.expect(r"answering quill/synth")
    return proc


def pid_gone(pid: int) -> bool:
    """True if no process (other than a zombie) has this pid."""
    try:
        with open(f"/proc/{pid}/stat") as fh:
            return fh.read().split(") ", 1)[1].startswith("Z")
    except FileNotFoundError:
        return True

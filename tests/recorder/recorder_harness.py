"""Recorder test harness: child processes speaking JSON lines, recorder start-up, MCAP reads."""

from __future__ import annotations

import json
import queue
import time
from pathlib import Path

from mcap.reader import make_reader
from proc_harness import ROOT
from proc_harness import Proc as BaseProc

__all__ = ["ROOT", "Proc", "start_recorder", "actor", "read_mcap", "recordings"]
ACTORS = Path(__file__).with_name("actors.py")
TIMEOUT = 30.0


class Proc(BaseProc):
    """A child process whose stdout JSON lines (other lines as {"ev": "text"}) are queued."""

    def __init__(self, args: list[str], env: dict[str, str]) -> None:
        self.seen: list[dict] = []  # rows read but not yet matched by `expect`
        super().__init__(args, env)

    def parse(self, line: str) -> dict:
        if line.startswith("{"):
            try:
                return json.loads(line)
            except ValueError:
                pass
        return {"ev": "text", "text": line.strip()}

    def expect(self, timeout: float = TIMEOUT, **match: object) -> dict:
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


def start_recorder(spawn, env: dict[str, str]) -> Proc:
    rec = spawn(["-m", "services.recorder"], env)
    rec.expect(ev="text", text="recorder: recording to")
    return rec


def actor(spawn, env: dict[str, str], role: str, arg: str) -> Proc:
    return spawn([str(ACTORS), role, arg], env)


def read_mcap(path: Path) -> list[tuple]:
    """All (schema, channel, message) of `path`, CRCs checked, in log-time order."""
    with open(path, "rb") as stream:
        return list(make_reader(stream, validate_crcs=True).iter_messages(log_time_order=True))


def recordings(env: dict[str, str]) -> list[Path]:
    return sorted(Path(env["QUILL_RECORDINGS_DIR"]).glob("*.mcap"))

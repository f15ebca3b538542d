"""Recorder test harness: child processes speaking JSON lines, recorder start-up, MCAP reads."""

from __future__ import annotations

from pathlib import Path

from mcap.reader import make_reader
from proc_harness import ROOT
from proc_harness import JsonProc as Proc

__all__ = ["ROOT", "Proc", "start_recorder", "actor", "read_mcap", "recordings"]
ACTORS = Path(__file__).with_name("actors.py")


def start_recorder(spawn, env: dict[str, str]) -> Proc:
    rec = spawn(["-m", "quill_services.recorder"], env)
    rec.wait_alive("recorder")
    return rec


def actor(spawn, env: dict[str, str], role: str, arg: str) -> Proc:
    return spawn([str(ACTORS), role, arg], env)


def read_mcap(path: Path) -> list[tuple]:
    """All (schema, channel, message) of `path`, CRCs checked, in log-time order."""
    with open(path, "rb") as stream:
        return list(make_reader(stream, validate_crcs=True).iter_messages(log_time_order=True))


def recordings(env: dict[str, str]) -> list[Path]:
    return sorted(Path(env["QUILL_RECORDINGS_DIR"]).glob("*.mcap"))

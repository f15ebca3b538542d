"""Recorder control (queries on `quill/recorder/control`) and its status reply."""

from __future__ import annotations

from typing import Literal

from pydantic import Field

from quill.messages.base import Message

__all__ = ["HEALTH_OK", "HEALTH_WRITE_ERROR", "RecorderControl", "RecorderStatus", "RecorderProbe"]

HEALTH_OK = 0
HEALTH_WRITE_ERROR = 1


class RecorderControl(Message):
    """Ask the recorder to start, stop or rotate a session, or just report its status."""

    SCHEMA = "quill.RecorderControl"
    action: Literal["start", "stop", "rotate", "status"] = "status"
    label: str = Field(default="", max_length=64, pattern=r"^[A-Za-z0-9_.-]*$")


class RecorderStatus(Message):
    """Recorder state; `health` is 0 when fine, non-zero after a write error (`last_error`)."""

    SCHEMA = "quill.RecorderStatus"
    recording: bool
    session_id: str = ""
    path: str = ""
    messages: int = 0
    bytes: int = 0
    dropped: int = 0
    raw: int = 0
    files: list[str] = Field(default_factory=list)
    health: int = HEALTH_OK
    last_error: str = ""


class RecorderProbe(Message):
    """A numbered probe message for recorder benchmarks and tests (`pad` sets its size)."""

    SCHEMA = "quill.RecorderProbe"
    seq: int = Field(ge=0)
    sent_ns: int = 0
    pad: str = Field(default="", max_length=65536)

"""Durable answers of a study: JSON lines appended with fsync, and the rules of answering.

`participants.jsonl` gets one `StudyStart` per participant, `responses.jsonl` one
`StudyResponse` per answer; each line is written whole, flushed and fsynced before the
answer is acknowledged (a torn last line from a crash is skipped on reading and never glued
to the next record). `ResponseStore.answer` enforces the protocol for any client, not only
the page: a participant must have started, answers come in that participant's order
(`participant_order`), each item once: no skipping, no going back.
"""

from __future__ import annotations

import json
import os
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import TypeVar

from quill.messages.base import Message, MessageError
from quill.messages.study import (
    Questionnaire,
    StudyAnswer,
    StudyItem,
    StudyResponse,
    StudySession,
    StudyStart,
)
from quill.study.questionnaire import StudyError, participant_order

__all__ = [
    "RESPONSES_FILE",
    "PARTICIPANTS_FILE",
    "append_line",
    "read_lines",
    "ResponseStore",
]

RESPONSES_FILE = "responses.jsonl"
PARTICIPANTS_FILE = "participants.jsonl"

M = TypeVar("M", bound=Message)


def append_line(path: Path, payload: bytes) -> None:
    """Append one JSON line durably: written, flushed and fsynced (the folder too, the first
    time); a torn last line left by a crash is ended first, so it stays one bad line."""
    if b"\n" in payload:
        payload = json.dumps(json.loads(payload), separators=(",", ":")).encode()
    new = not path.exists()
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_APPEND, 0o644)
    try:
        if not new and path.stat().st_size > 0:
            with open(path, "rb") as fh:
                fh.seek(-1, os.SEEK_END)
                if fh.read(1) != b"\n":
                    payload = b"\n" + payload
        os.write(fd, payload + b"\n")
        os.fsync(fd)
    finally:
        os.close(fd)
    if new:
        dfd = os.open(path.parent, os.O_RDONLY)
        try:
            os.fsync(dfd)
        finally:
            os.close(dfd)


def read_lines(path: Path, model: type[M]) -> tuple[list[M], int]:
    """Every valid record of a JSON-lines file, and how many lines were not (torn, edited)."""
    if not path.exists():
        return [], 0
    good: list[M] = []
    bad = 0
    for line in path.read_bytes().splitlines():
        if not line.strip():
            continue
        try:
            good.append(model.from_json(line))
        except MessageError:
            bad += 1
    return good, bad


class ResponseStore:
    """The answers of one study folder; thread-safe; the files are the state (a restarted
    gateway picks up where every participant was)."""

    def __init__(self, study_dir: Path, questionnaire: Questionnaire) -> None:
        self.dir = Path(study_dir)
        self.q = questionnaire
        self.responses_path = self.dir / RESPONSES_FILE
        self.participants_path = self.dir / PARTICIPANTS_FILE
        self._lock = threading.Lock()
        self._started: set[str] = set()
        self._answered: dict[str, list[str]] = {}
        starts, _ = read_lines(self.participants_path, StudyStart)
        self._started = {s.participant for s in starts}
        responses, _ = read_lines(self.responses_path, StudyResponse)
        for r in responses:
            if r.study_id == self.q.study_id:
                done = self._answered.setdefault(r.participant, [])
                if r.item_id not in done:
                    done.append(r.item_id)

    def order(self, participant: str) -> list[StudyItem]:
        """This participant's items and options, in order (recomputed: nothing kept per id
        that has not started)."""
        return participant_order(self.q, participant)

    def session(self, participant: str) -> StudySession:
        with self._lock:
            return StudySession(
                study_id=self.q.study_id,
                participant=participant,
                started=participant in self._started,
                answered=len(self._answered.get(participant, [])),
                items=self.order(participant),
            )

    def start(self, start: StudyStart) -> bool:
        """Record a participant's start (and demographics) once; False if already started."""
        with self._lock:
            if start.participant in self._started:
                return False
            stamped = start.model_copy(update={"started_at": time.time()})
            append_line(self.participants_path, stamped.to_json())
            self._started.add(start.participant)
            return True

    def answer(self, ans: StudyAnswer) -> StudyResponse:
        """Store one answer if it is this participant's next; StudyError (code says why) if not."""
        with self._lock:
            pid = ans.participant
            if pid not in self._started:
                raise StudyError("start the study first", code="not_started")
            order = self.order(pid)
            done = self._answered.setdefault(pid, [])
            if ans.item_id in done:
                raise StudyError(
                    "this character is answered already; answers cannot be changed",
                    code="answered",
                )
            if len(done) >= len(order):
                raise StudyError("every character is answered already", code="finished")
            expected = order[len(done)]
            if ans.item_id != expected.item_id:
                raise StudyError(
                    "answer the characters in the order shown; none may be skipped",
                    code="not_next",
                )
            shown = [o.sample_id for o in expected.options]
            if ans.options != shown:
                raise StudyError(
                    "the options are not the ones this participant was shown", code="bad_options"
                )
            response = StudyResponse(
                study_id=self.q.study_id,
                participant=pid,
                position=len(done),
                item_id=ans.item_id,
                char=expected.char,
                chosen=ans.chosen,
                confidence=ans.confidence,
                options=ans.options,
                plays=ans.plays,
                elapsed_ms=ans.elapsed_ms,
                answered_at=time.time(),
            )
            append_line(self.responses_path, response.to_json())
            done.append(ans.item_id)
            return response

    def __iter__(self) -> Iterator[StudyResponse]:
        return iter(read_lines(self.responses_path, StudyResponse)[0])

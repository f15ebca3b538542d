"""The recording engine: bounded backlog from zenoh callbacks to one writer thread; sessions.

Only the writer thread touches the open file. Control (start/stop/rotate/flush/status) is queued
to it and takes effect after every sample offered before the request has been written, so a stop
keeps everything received before it; with `after` marks (`RecordedMark`) it waits further, up to
`wait_s`, until the file holds each message they name: what a client's services published after
their replies, which can arrive after the client's stop. `on_recording(bool)` is told when a
file opens and when the last one closes (the service announces it to the controllers). Write
errors (disk full, unwritable folder) stop the session, set `health` non-zero, log, and call
`on_error`.
"""

from __future__ import annotations

import collections
import contextlib
import errno
import logging
import queue
import threading
import time
from collections.abc import Callable
from concurrent.futures import Future
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from quill.config import Settings, redact
from quill.errors import one_line
from quill.messages.base import MessageError
from quill.messages.events import ErrorReply
from quill.messages.recorder import (
    HEALTH_OK,
    HEALTH_WRITE_ERROR,
    RecordedMark,
    RecorderStatus,
)

from quill_services.recorder.session import RecordingFile, new_session_id

log = logging.getLogger("quill.recorder")

Item = tuple[str, bytes, int, Any]  # key, payload, receive ns, zenoh timestamp or ns or None


@dataclass
class Command:
    """A control action due once the backlog reached `mark` and, until `deadline`, `marks`."""

    mark: int
    action: Callable[[], Any]
    future: Future
    marks: list[RecordedMark] = field(default_factory=list)
    deadline: float = 0.0
    queued: float = 0.0


MAX_RECORD_BYTES = 16 * 1024 * 1024
_BATCH = 1024
_IDLE_S = 0.005
_NOT_WRITABLE = {
    errno.EACCES,
    errno.EPERM,
    errno.EROFS,
    errno.ENOTDIR,
    errno.EISDIR,
    errno.ENOENT,
    errno.EEXIST,
}


class Backlog:
    """Bounded FIFO (messages and bytes) between callbacks and the writer; counts drops."""

    def __init__(self, max_msgs: int, max_bytes: int) -> None:
        self.max_msgs, self.max_bytes = max_msgs, max_bytes
        self._items: collections.deque[Item] = collections.deque()
        self._lock = threading.Lock()
        self._bytes_in = 0
        self._bytes_out = 0  # written by the taker only
        self.offered = 0
        self.taken = 0  # written by the taker only
        self.dropped = 0

    def offer(self, item: Item) -> bool:
        size = len(item[1])
        with self._lock:
            if (
                len(self._items) >= self.max_msgs
                or size > MAX_RECORD_BYTES
                or self._bytes_in - self._bytes_out + size > self.max_bytes
            ):
                self.dropped += 1
                return False
            self._bytes_in += size
            self.offered += 1
            self._items.append(item)
        return True

    def take(self, limit: int) -> list[Item]:
        items = self._items
        out = [items.popleft() for _ in range(min(limit, len(items)))]
        self._bytes_out += sum(len(item[1]) for item in out)
        self.taken += len(out)
        return out

    def __len__(self) -> int:
        return len(self._items)


def _publish_ns(stamp: Any, fallback: int) -> int:
    if stamp is None:
        return fallback
    if isinstance(stamp, int):
        return stamp
    return stamp.get_time_as_ntp64().as_nanos()


def _error_code(exc: OSError) -> str:
    if exc.errno in (errno.ENOSPC, errno.EDQUOT):
        return "disk_full"
    return "not_writable" if exc.errno in _NOT_WRITABLE else "write_failed"


class Recorder:
    """Sessions of MCAP files fed by `offer`; see the module docstring."""

    def __init__(
        self,
        settings: Settings,
        info: dict[str, Any] | None = None,
        on_error: Callable[[ErrorReply], None] | None = None,
        on_recording: Callable[[bool], None] | None = None,
    ) -> None:
        self.settings = settings
        self.folder = Path(settings.recordings_dir)
        self.backlog = Backlog(settings.recorder.queue_max_msgs, settings.recorder.queue_max_bytes)
        self._info = dict(info or {})
        self._on_error = on_error or (lambda _err: None)
        self._on_recording = on_recording or (lambda _on: None)
        self._waited: tuple[list[str], float] = ([], 0.0)  # marks missing, ms waited
        self._commands: queue.Queue[Command] = queue.Queue(64)
        self._pending: collections.deque[Command] = collections.deque()  # writer thread only
        self._file: RecordingFile | None = None
        self._label = ""
        self.files: list[str] = []
        self.health = HEALTH_OK
        self.last_error = ""
        self.errors = 0
        self.unrecordable = 0
        self._closing = False
        self._thread = threading.Thread(target=self._run, name="recorder-writer", daemon=True)
        self._thread.start()

    # --- called from any thread ---------------------------------------------------------

    def offer(self, key: str, payload: bytes, log_ns: int, stamp: Any = None) -> bool:
        """Hand one sample to the writer; False if the backlog is full (counted as dropped)."""
        return self.backlog.offer((key, payload, log_ns, stamp))

    def _call(
        self,
        action: Callable[[], Any],
        timeout: float = 30.0,
        after: list[RecordedMark] | None = None,
        wait_s: float = 0.0,
    ) -> Any:
        future: Future = Future()
        now = time.monotonic()
        command = Command(
            self.backlog.offered, action, future, list(after or []), now + wait_s, now
        )
        self._commands.put(command, timeout=timeout)
        return future.result(timeout + wait_s)

    def start(self, label: str = "") -> RecorderStatus:
        return self._call(lambda: self._start(label, new_session_id(), 1))

    def stop(self, after: list[RecordedMark] | None = None, wait_s: float = 0.0) -> RecorderStatus:
        """Stop once `after` is recorded (at most `wait_s` later); see the module docstring."""
        return self._call(self._stop, after=after, wait_s=wait_s)

    def rotate(
        self, after: list[RecordedMark] | None = None, wait_s: float = 0.0
    ) -> RecorderStatus:
        return self._call(self._rotate, after=after, wait_s=wait_s)

    def flush(self, after: list[RecordedMark] | None = None, wait_s: float = 0.0) -> RecorderStatus:
        """Write what is recorded to disk (once `after` is recorded): a reader then sees it."""
        return self._call(self._flush_status, after=after, wait_s=wait_s)

    def status(self) -> RecorderStatus:
        return self._call(self._status)

    def control(
        self,
        action: str,
        label: str = "",
        after: list[RecordedMark] | None = None,
        wait_s: float = 10.0,
    ) -> RecorderStatus:
        """Run a control action; raise MessageError if it left the recorder failed."""
        before = self.errors
        status = {
            "start": lambda: self.start(label),
            "stop": lambda: self.stop(after, wait_s),
            "rotate": lambda: self.rotate(after, wait_s),
            "flush": lambda: self.flush(after, wait_s),
            "status": self.status,
        }[action]()
        if self.errors > before:
            raise MessageError("write_error", self.last_error)
        return status

    def close(self, timeout: float = 30.0) -> None:
        """Write everything still queued, finish the file, stop the writer thread."""
        if self._thread.is_alive():
            self._call(self._stop_and_exit, timeout)
        self._thread.join(timeout)

    @property
    def exit_code(self) -> int:
        return HEALTH_WRITE_ERROR if self.errors else HEALTH_OK

    # --- writer thread ------------------------------------------------------------------

    def _run(self) -> None:
        flush_s = self.settings.recorder.flush_s
        last_flush = time.monotonic()
        while not self._closing:
            batch = self.backlog.take(_BATCH)
            for item in batch:
                self._record(item)
            self._run_due_commands()
            now = time.monotonic()
            if now - last_flush >= flush_s:
                self._flush()
                last_flush = now
            if not batch:
                time.sleep(_IDLE_S)

    def _due(self, command: Command) -> bool:
        """Due once the backlog is written up to its mark and its marks are recorded (or
        its deadline passed); sets what the status reports of the wait."""
        if command.mark > self.backlog.taken:
            return False
        current = self._file
        missing = [m for m in command.marks if current is None or not current.recorded(m)]
        now = time.monotonic()
        if missing and now < command.deadline:
            return False
        if command.marks:
            self._waited = ([m.describe() for m in missing], (now - command.queued) * 1e3)
            if missing:
                log.warning("control after %.0f ms with marks missing: %s", *self._waited[::-1])
        return True

    def _run_due_commands(self) -> None:
        with contextlib.suppress(queue.Empty):
            while True:
                self._pending.append(self._commands.get_nowait())
        while self._pending and self._due(self._pending[0]):
            command = self._pending.popleft()
            try:
                command.future.set_result(command.action())
            except Exception as exc:
                command.future.set_exception(exc)
            finally:
                self._waited = ([], 0.0)

    def _record(self, item: Item) -> None:
        if self._file is None:
            return
        key, payload, log_ns, stamp = item
        try:
            self._file.add(key, payload, log_ns, _publish_ns(stamp, log_ns))
        except OSError as exc:
            self._fail(exc)
        except Exception:  # a bug must not kill the writer thread; the sample is lost
            self.unrecordable += 1
            if self.unrecordable <= 10:
                log.exception("could not record a sample on %s", key)

    def _flush(self) -> None:
        if self._file is not None:
            try:
                self._file.flush()
            except OSError as exc:
                self._fail(exc)

    def _fail(self, exc: OSError) -> None:
        where = self._file.path if self._file is not None else self.folder
        self.errors += 1
        self.health = HEALTH_WRITE_ERROR
        self.last_error = (
            f"recording to {where} failed: {exc.strerror or exc}; the session is stopped. "
            "Free disk space or fix the folder (QUILL_RECORDINGS_DIR), then send "
            "{'action': 'start'} to quill/recorder/control"
        )
        log.error(self.last_error)
        if self._file is not None:
            self._file.abandon()
            self.files.append(str(self._file.path))
            self._file = None
            self._announce(False)
        try:
            self._on_error(ErrorReply(code=_error_code(exc), message=one_line(self.last_error)))
        except Exception:
            log.exception("could not report the recorder error")

    def _start(self, label: str, session_id: str, part: int) -> RecorderStatus:
        if self._file is not None:
            return self._status()
        self._label = label
        info = redact({**self._info, "label": label, "config": self.settings.redacted()})
        try:
            self._file = RecordingFile.create(
                self.folder,
                session_id,
                part,
                self.settings.recorder.chunk_bytes,
                info,
                self.settings.recorder.demos,
            )
        except OSError as exc:
            self._fail(exc)
            return self._status()
        self._announce(True)
        self.health, self.last_error = HEALTH_OK, ""
        log.info("recording session %s to %s", session_id, self._file.path)
        return self._status()

    def _announce(self, recording: bool) -> None:
        try:
            self._on_recording(recording)
        except Exception:  # the recording goes on; controllers then just run fast
            log.exception("could not announce recording=%s", recording)

    def _flush_status(self) -> RecorderStatus:
        self._flush()
        return self._status()

    def _finish(self, rotating: bool = False) -> None:
        current, self._file = self._file, None
        if current is None:
            return
        if not rotating:
            self._announce(False)
        stats = {
            "messages": current.writer.message_count,
            "raw": current.raw,
            "dropped_total": self.backlog.dropped,
        }
        try:
            current.close(stats)
        except OSError as exc:
            self._file = current
            self._fail(exc)
            return
        self.files.append(str(current.path))
        log.info("finished %s (%d messages)", current.path, stats["messages"])

    def _stop(self) -> RecorderStatus:
        self._finish()
        return self._status()

    def _rotate(self) -> RecorderStatus:
        if self._file is None:
            return self._start(self._label, new_session_id(), 1)
        session_id, part = self._file.session_id, self._file.part + 1
        self._finish(rotating=True)
        return self._start(self._label, session_id, part)

    def _stop_and_exit(self) -> RecorderStatus:
        self._finish()
        self._closing = True
        return self._status()

    def _status(self) -> RecorderStatus:
        current = self._file
        return RecorderStatus(
            recording=current is not None,
            session_id=current.session_id if current else "",
            path=str(current.path) if current else "",
            messages=current.writer.message_count if current else 0,
            bytes=current.writer.bytes_written if current else 0,
            dropped=self.backlog.dropped,
            raw=current.raw if current else 0,
            files=list(self.files[-100:]),
            health=self.health,
            last_error=one_line(self.last_error),
            missing=self._waited[0],
            waited_ms=round(self._waited[1], 3),
        )

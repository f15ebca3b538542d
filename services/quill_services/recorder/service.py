"""The recorder service: subscribes to the configured keys and records them (see Recorder).

Include patterns (default `quill/**`) each get a subscriber; a key matched by several is
recorded once; exclude patterns win. Liveliness changes are recorded as `quill.Liveliness`
messages on `quill/alive/<service>`. Control: queries on `quill/recorder/control`, answered
on a zenoh session of their own, so a query never waits behind the recorded traffic queued on
the main session's link (a flood once held `status` for 13.9 s) (`RecorderControl` ->
`RecorderStatus`; `after` marks make a stop wait for the messages a
client knows were sent, see quill.messages.recorder). While a file is open the recorder holds
the liveliness token `quill/recorder/recording/<zenoh id>`: controllers then write in real time
(quill_services.controller.service), so recordings keep the robot's timing. Write errors are
published as `ErrorReply` on `quill/events/recorder/error`; the exit status is non-zero after
one.
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable

import zenoh
from quill import keys
from quill.config import RecorderSettings, Settings, load_settings
from quill.messages.events import ErrorReply, Liveliness
from quill.messages.recorder import RecorderControl, RecorderStatus
from quill.transport import ServiceRunner, WorkQueue, open_session, serve, watch_alive

from quill_services.recorder.recorder import Recorder

log = logging.getLogger("quill.recorder")
SERVICE = "recorder"
_MAX_ROUTES = 65536


class KeyFilter:
    """Which subscriber owns a key: the first include pattern matching it, unless excluded."""

    def __init__(self, config: RecorderSettings) -> None:
        self.include = [zenoh.KeyExpr(p) for p in config.include]
        self.exclude = [zenoh.KeyExpr(p) for p in config.exclude]
        self._owner: dict[str, int] = {}

    def owner(self, key: str) -> int:
        """Index of the owning include pattern, or -1 when the key is not recorded."""
        found = self._owner.get(key)
        if found is None:
            if len(self._owner) >= _MAX_ROUTES:
                self._owner.clear()
            found = self._owner[key] = self._compute(key)
        return found

    def _compute(self, key: str) -> int:
        if any(ex.includes(key) for ex in self.exclude):
            return -1
        return next((i for i, inc in enumerate(self.include) if inc.includes(key)), -1)


def _on_sample(recorder: Recorder, keys_: KeyFilter, index: int) -> Callable[[zenoh.Sample], None]:
    def callback(sample: zenoh.Sample) -> None:
        key = str(sample.key_expr)
        if keys_.owner(key) == index:
            recorder.offer(key, sample.payload.to_bytes(), time.time_ns(), sample.timestamp)

    return callback


def _on_alive(recorder: Recorder, keys_: KeyFilter) -> Callable[[str, bool], None]:
    def callback(service: str, alive: bool) -> None:
        key = keys.alive(service)
        if keys_.owner(key) >= 0:
            payload = Liveliness(service=service, alive=alive).to_json()
            recorder.offer(key, payload, time.time_ns())

    return callback


def _control(recorder: Recorder) -> Callable[[RecorderControl, str], RecorderStatus]:
    def handler(request: RecorderControl, _key: str) -> RecorderStatus:
        return recorder.control(request.action, request.label, request.after, request.wait_s)

    return handler


class RecordingToken:
    """The liveliness token `quill/recorder/recording/<id>`, held while a file is open."""

    def __init__(self, session: zenoh.Session) -> None:
        self.session = session
        self.key = keys.recording(str(session.zid()))
        self._token: zenoh.LivelinessToken | None = None
        self._lock = threading.Lock()

    def __call__(self, recording: bool) -> None:
        with self._lock:
            if recording and self._token is None:
                self._token = self.session.liveliness().declare_token(self.key)
            elif not recording and self._token is not None:
                self._token.undeclare()
                self._token = None


def _reporter(session: zenoh.Session) -> Callable[[ErrorReply], None]:
    def report(error: ErrorReply) -> None:
        session.put(keys.event(SERVICE, "error"), error.to_json())

    return report


def run(settings: Settings | None = None) -> int:
    """Run the recorder until SIGINT/SIGTERM; 0 if every write succeeded, else non-zero."""
    settings = settings or load_settings()
    with ServiceRunner(SERVICE, settings, ready=False) as runner:
        session = runner.session
        recorder = Recorder(
            settings,
            {"zenoh_id": str(session.zid())},
            _reporter(session),
            RecordingToken(session),
        )
        runner.add_closer(recorder.close)
        recorder.start()
        filt = KeyFilter(settings.recorder)
        subscribers = [
            session.declare_subscriber(str(expr), _on_sample(recorder, filt, i))
            for i, expr in enumerate(filt.include)
        ]
        subscribers.append(watch_alive(session, _on_alive(recorder, filt)))
        work = WorkQueue("recorder-control", maxsize=16)
        control = open_session(settings)  # its own link (module docstring)
        runner.add_closer(control.close)
        serve(
            control,
            SERVICE,
            "control",
            keys.RECORDER_CONTROL,
            RecorderControl,
            _control(recorder),
            work,
        )
        runner.add_closer(lambda: _undeclare(subscribers, work))
        runner.ready()
        status = recorder.status()
        log.info("recorder up; recording to %s", status.path or "(not recording)")
        print(
            f"recorder: recording to {status.path or '(nothing: see the error above)'}", flush=True
        )
        runner.wait()
    return recorder.exit_code


def _undeclare(subscribers: list, work: WorkQueue) -> None:
    for sub in subscribers:
        sub.undeclare()
    work.close()

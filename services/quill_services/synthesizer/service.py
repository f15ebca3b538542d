"""The synthesizer service: holds the newest valid snapshot per character, answers synthesis.

Snapshots come from an AdvancedSubscriber on `quill/model/*` with history and late publisher
detection (it gets the learner's cached latest snapshot of every character, whichever of the
two starts first) and heartbeat recovery (a missed publication is fetched again). Each one is
verified off the zenoh thread (model_cache.py); the outcome is an event
`quill/events/<name>/snapshot_{loaded,duplicate,stale,rejected}` (`SnapshotStatus`).

Queries on `quill/synth` (JSON `SynthRequest`) and `quill/synth/<char>?count=..&deform=..`
(requests.py) get a `SynthReply` or an `ErrorReply` (`bad_json`, `invalid`, `too_large`,
`out_of_range`, `too_long`, `unknown_char`, `no_model`, `busy`, `internal`; limits in
quill.messages.synth), run on a small bounded WorkQueue, and each
publishes an `Event` on `quill/events/<name>/synth`. `quill/synthesizer/models` lists what it
holds. It keeps serving what it holds while the learner is down.
"""

from __future__ import annotations

import logging
import secrets
import time

import zenoh
import zenoh.ext as zext
from quill import keys
from quill.config import Settings, load_settings
from quill.messages.base import Message, MessageError
from quill.messages.events import ErrorReply, Event
from quill.messages.model import SYNTH_MODELS_KEY, ModelsQuery, ModelsReply, SnapshotStatus
from quill.messages.synth import MAX_SEED, SynthReply, SynthRequest
from quill.messages.trajectory import MAX_LETTER_S
from quill.synthesis import synthesize
from quill.transport import (
    MAX_EVENT_BODY_BYTES,
    ServiceRunner,
    WorkQueue,
    publish_event,
    serve,
)
from quill.wire import deformity_of

from quill_services.synthesizer import requests
from quill_services.synthesizer.model_cache import ModelCache
from quill_services.synthesizer.options import SynthOptions

log = logging.getLogger("quill.synthesizer")
SNAPSHOT_QUEUE = 256
MAX_EVENT_KEY = 2048


def event_json(
    service: str,
    key: str,
    request: bytes | None,
    reply: bytes | None,
    error: ErrorReply | None,
    duration_ms: float,
) -> bytes:
    """The `Event` of one synthesis query, splicing in the JSON already encoded for the reply
    (what transport.publish_event builds, without re-encoding a large reply)."""
    omitted: list[str] = []

    def body(name: str, raw: bytes | None) -> bytes:
        if raw is not None and len(raw) > MAX_EVENT_BODY_BYTES:
            omitted.append(name)
            return b"null"
        return b"null" if raw is None else raw

    request_part, reply_part = body("request", request), body("reply", reply)
    head = Event(
        service=service,
        what="synth",
        key=key,
        ok=error is None,
        error=error,
        duration_ms=duration_ms,
        time_ns=time.time_ns(),
        omitted=omitted,
    ).model_dump_json(by_alias=True, exclude={"request", "reply"})
    return b"".join(
        [head.encode()[:-1], b',"request":', request_part, b',"reply":', reply_part, b"}"]
    )


class Synthesizer:
    """Snapshot intake, synthesis queries and the models listing of one synthesizer."""

    def __init__(self, session: zenoh.Session, options: SynthOptions) -> None:
        self.session = session
        self.name = options.name
        self.cache = ModelCache()
        self.work = WorkQueue(f"{self.name}-synth", maxsize=options.queue, workers=options.workers)
        self.intake = WorkQueue(f"{self.name}-snapshots", maxsize=SNAPSHOT_QUEUE, workers=1)
        self._entities: list = []

    def declare(self) -> None:
        self._entities = [
            zext.declare_advanced_subscriber(
                self.session,
                f"{keys.ROOT}/model/*",
                self._on_snapshot,
                history=zext.HistoryConfig(detect_late_publishers=True, max_samples=1),
                recovery=zext.RecoveryConfig(periodic_queries=None, heartbeat=True),
            ),
            self.session.declare_queryable(keys.SYNTH, self._on_query),
            self.session.declare_queryable(f"{keys.SYNTH}/*", self._on_query),
            serve(self.session, self.name, "models", SYNTH_MODELS_KEY, ModelsQuery, self._models),
        ]

    def close(self) -> None:
        for entity in self._entities:
            entity.undeclare()
        self.work.close(timeout=5.0)
        self.intake.close(timeout=5.0)

    # -- snapshots --

    def _on_snapshot(self, sample: zenoh.Sample) -> None:
        key, payload = str(sample.key_expr), sample.payload.to_bytes()
        if not self.intake.submit(lambda: self._offer(key, payload)):
            status = SnapshotStatus(outcome="rejected", code="busy", message=f"dropped ({key})")
            self._event("snapshot_rejected", status)

    def _offer(self, key: str, payload: bytes) -> None:
        status = self.cache.offer(key, payload)
        if status.outcome == "rejected":
            log.warning("refused a snapshot on %s: %s: %s", key, status.code, status.message)
        elif status.outcome == "loaded":
            log.info("holding %r v%d (%s)", status.char, status.version, status.hash[:12])
        self._event(f"snapshot_{status.outcome}", status)

    # -- queries --

    def _on_query(self, query: zenoh.Query) -> None:
        if not self.work.submit(lambda: self.answer(query)):
            busy = ErrorReply(code="busy", message=f"{self.name} is busy; retry in a moment")
            try:
                query.reply_err(busy.to_json())
            finally:
                query.drop()
            publish_event(self.session, self.name, "synth", str(query.key_expr), None, None, busy)

    def answer(self, query: zenoh.Query) -> None:
        """Parse, synthesize, reply (ok or error), then publish the event."""
        started = time.perf_counter()
        key, selector = str(query.key_expr), str(query.selector)[:MAX_EVENT_KEY]
        request: SynthRequest | None = None
        error: ErrorReply | None = None
        reply_json: bytes | None = None
        try:
            payload = query.payload.to_bytes() if query.payload is not None else b""
            request = requests.parse(key, str(query.parameters), payload)
            reply_json = self.handle(request).to_json()
        except MessageError as exc:
            error = ErrorReply(code=exc.code, message=str(exc)[:4096])
        except Exception as exc:  # a bug must not take the service down
            log.exception("synthesis on %s failed", key)
            error = ErrorReply(code="internal", message=f"{type(exc).__name__}: {exc}"[:4096])
        try:
            if reply_json is not None:
                query.reply(query.key_expr, reply_json)
            else:
                query.reply_err((error or ErrorReply(code="internal", message="")).to_json())
        finally:
            query.drop()
        ms = (time.perf_counter() - started) * 1e3
        request_json = None if request is None else request.to_json()
        event = event_json(self.name, selector, request_json, reply_json, error, ms)
        self._put(keys.event(self.name, "synth"), event)

    def handle(self, request: SynthRequest) -> SynthReply:
        """Draw the letters of `request` with the held model of its character."""
        loaded = self.cache.get(request.char)
        if loaded is None:
            if not len(self.cache):
                raise MessageError(
                    "no_model", "no model has reached the synthesizer yet; is the learner up?"
                )
            have = "".join(self.cache.chars())
            raise MessageError("unknown_char", f"no model of {request.char!r} (has: {have})")
        seed = request.seed if request.seed is not None else secrets.randbelow(MAX_SEED)
        deform = [deformity_of(d) for d in request.deform]
        started = time.perf_counter()
        try:
            trajectories = synthesize(
                loaded.model, request.count, seed, deform, request.height_mm, request.speed
            )
        except ValueError as exc:
            raise MessageError("invalid", str(exc)) from None
        for traj in trajectories:  # speed is bounded; a model's own timing must be too
            span = traj.duration_s
            if span > MAX_LETTER_S:
                raise MessageError(
                    "too_long",
                    f"{request.char!r} at speed {request.speed:g} would last {span:.3g} s; at "
                    f"most {MAX_LETTER_S:g} s: ask a higher speed",
                )
        snap = loaded.snapshot
        return SynthReply(
            char=request.char,
            model_version=snap.version,
            model_hash=snap.hash,
            seed=seed,
            deform=request.deform,
            trajectories=trajectories,
            compute_ms=(time.perf_counter() - started) * 1e3,
        )

    # -- listing and events --

    def _models(self, _request: ModelsQuery, _key: str) -> ModelsReply:
        return ModelsReply(service=self.name, models=self.cache.infos())

    def _event(self, what: str, message: Message) -> None:
        self._put(keys.event(self.name, what), message.to_json())

    def _put(self, key: str, payload: bytes) -> None:
        try:
            self.session.put(key, payload)
        except zenoh.ZError as exc:  # the session is closing; the reply already went out
            log.debug("event %s not published: %s", key, exc)


def run(options: SynthOptions | None = None, settings: Settings | None = None) -> int:
    """Serve until SIGINT/SIGTERM (module docstring)."""
    options = options or SynthOptions()
    settings = settings or load_settings()
    with ServiceRunner(options.name, settings) as runner:
        synth = Synthesizer(runner.session, options)
        runner.add_closer(synth.close)
        synth.declare()
        print(f"{options.name}: answering {keys.SYNTH} and {keys.SYNTH}/<char>", flush=True)
        runner.wait()
    return 0

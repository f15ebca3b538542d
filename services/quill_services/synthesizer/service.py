"""The synthesizer service: holds the newest valid snapshot per character, answers synthesis.

Snapshots come from an AdvancedSubscriber on `quill/model/*` with history and late publisher
detection (it gets the learner's cached latest snapshot of every character, whichever of the
two starts first) and heartbeat recovery (a missed publication is fetched again). Each one is
verified off the zenoh thread (model_cache.py): first the learner's Ed25519 signature against
the trusted public key (`Settings.snapshot_trusted_key`, default
`<model_dir>/.keys/learner.pub`; quill.signing), so an unsigned or foreign snapshot is refused
(`bad_signature`) and no forged version can shadow a real one. The outcome is an event
`quill/events/<name>/snapshot_{loaded,duplicate,stale,rejected}` (`SnapshotStatus`).

Queries on `quill/synth` (JSON `SynthRequest`) and `quill/synth/<char>?count=..&deform=..`
(requests.py) get a `SynthReply` or an `ErrorReply` (`bad_json`, `invalid`, `too_large`,
`out_of_range`, `too_long`, `unknown_char`, `no_model`, `busy`, `internal`; limits in
quill.messages.synth), run on a small bounded WorkQueue through the request/reply helper of
quill.transport.rpc, and each publishes an `Event` on `quill/events/<name>/synth`.
`quill/synthesizer/models` lists what it holds. Queries on `quill/check` (`OrderCheckRequest`)
judge a letter's stroke count, order and direction with the held model (quill.stroke_order)
and get an `OrderCheckReply`. It keeps serving what it holds while the
learner is down. It is ready when its liveliness token `quill/alive/<name>` is visible (every
key above is declared by then).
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
from quill.messages.check import OrderCheckReply, OrderCheckRequest
from quill.messages.model import SYNTH_MODELS_KEY, ModelsQuery, ModelsReply, SnapshotStatus
from quill.messages.synth import MAX_SEED, SynthReply, SynthRequest
from quill.messages.trajectory import MAX_LETTER_S
from quill.preprocessing import prepare
from quill.signing import trusted_key_path
from quill.stroke_order import check_order
from quill.synthesis import synthesize
from quill.transport import Endpoint, ServiceRunner, WorkQueue, serve
from quill.transport.events import publish
from quill.wire import deformity_of, order_check_reply, sample_of

from quill_services.synthesizer import requests
from quill_services.synthesizer.model_cache import ModelCache, SnapshotTrust
from quill_services.synthesizer.options import SynthOptions

log = logging.getLogger("quill.synthesizer")
SNAPSHOT_QUEUE = 256


class Synthesizer:
    """Snapshot intake, synthesis queries and the models listing of one synthesizer."""

    def __init__(self, session: zenoh.Session, options: SynthOptions, trust: SnapshotTrust) -> None:
        self.session = session
        self.name = options.name
        self.cache = ModelCache(trust)
        self.work = WorkQueue(f"{self.name}-synth", maxsize=options.queue, workers=options.workers)
        self.intake = WorkQueue(f"{self.name}-snapshots", maxsize=SNAPSHOT_QUEUE, workers=1)
        self.queries = Endpoint(
            session,
            self.name,
            "synth",
            self._synth,
            decode=lambda call: requests.parse(call.key, call.parameters, call.payload),
            work=self.work,
        )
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
            *self.queries.declare(keys.SYNTH, f"{keys.SYNTH}/*"),
            serve(self.session, self.name, "models", SYNTH_MODELS_KEY, ModelsQuery, self._models),
            serve(
                self.session,
                self.name,
                "check",
                keys.CHECK,
                OrderCheckRequest,
                self._check,
                self.work,
            ),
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

    def _synth(self, request: SynthRequest, _key: str) -> SynthReply:
        return self.handle(request)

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

    def _check(self, request: OrderCheckRequest, _key: str) -> OrderCheckReply:
        """Judge the stroke count, order and direction of the letter in `request`."""
        loaded = self.cache.get(request.char)
        if loaded is None:
            have = "".join(self.cache.chars()) or "none"
            raise MessageError("unknown_char", f"no model of {request.char!r} (has: {have})")
        letter = prepare(sample_of(request.letter))
        if letter is None:
            raise MessageError("invalid", "a stroke has fewer than 8 points")
        return order_check_reply(check_order(loaded.model, letter), loaded.snapshot.version)

    # -- listing and events --

    def _models(self, _request: ModelsQuery, _key: str) -> ModelsReply:
        return ModelsReply(service=self.name, models=self.cache.infos())

    def _event(self, what: str, message: Message) -> None:
        publish(self.session, keys.event(self.name, what), message.to_json())


def run(options: SynthOptions | None = None, settings: Settings | None = None) -> int:
    """Serve until SIGINT/SIGTERM (module docstring)."""
    options = options or SynthOptions()
    settings = settings or load_settings()
    with ServiceRunner(options.name, settings, ready=False) as runner:
        key = trusted_key_path(settings.snapshot_trusted_key, settings.model_dir)
        trust = SnapshotTrust(key, insecure=settings.insecure_snapshots)
        synth = Synthesizer(runner.session, options, trust)
        runner.add_closer(synth.close)
        synth.declare()
        runner.ready()
        print(f"{options.name}: answering {keys.SYNTH} and {keys.SYNTH}/<char>", flush=True)
        runner.wait()
    return 0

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
A `SynthRequest` with `word` is drawn by quill.word_synthesis from the held models of its
letters and the word layout read at start from `<model_dir>/words-layout.json`
(quill.word_layout): `unknown_char` names the letters it has no model of, `no_layout` says how
to learn the layout. `quill/synthesizer/models` lists what it holds. It keeps serving what it
holds while the learner is down. It is ready when its liveliness token `quill/alive/<name>`
is visible (every key above is declared by then).
"""

from __future__ import annotations

import hashlib
import logging
import secrets
import time

import numpy as np
import zenoh
import zenoh.ext as zext
from quill import keys
from quill.config import Settings, load_settings
from quill.messages.base import Message, MessageError
from quill.messages.model import SYNTH_MODELS_KEY, ModelsQuery, ModelsReply, SnapshotStatus
from quill.messages.synth import MAX_SEED, SynthReply, SynthRequest, WordLetters
from quill.messages.trajectory import MAX_LETTER_S
from quill.signing import trusted_key_path
from quill.synthesis import synthesize
from quill.transport import Endpoint, ServiceRunner, WorkQueue, serve
from quill.transport.events import publish
from quill.wire import deformity_of, letter_deformity_of
from quill.word_layout import LayoutError, WordLayout, load_layout
from quill.word_synthesis import WordError, synthesize_word

from quill_services.synthesizer import requests
from quill_services.synthesizer.model_cache import ModelCache, SnapshotTrust
from quill_services.synthesizer.options import SynthOptions

log = logging.getLogger("quill.synthesizer")
SNAPSHOT_QUEUE = 256


class Synthesizer:
    """Snapshot intake, synthesis queries and the models listing of one synthesizer."""

    def __init__(
        self,
        session: zenoh.Session,
        options: SynthOptions,
        trust: SnapshotTrust,
        layout: WordLayout | LayoutError | None = None,
    ) -> None:
        self.session = session
        self.layout = layout  # the word layout, or why there is none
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
        """Draw the letters of `request` with the held model of its character (or the words
        with the held models of their letters)."""
        if request.word is not None:
            return self.handle_word(request)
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

    def handle_word(self, request: SynthRequest) -> SynthReply:
        """Draw `request.count` words `request.word` (quill.word_synthesis)."""
        word = request.word or ""
        if not isinstance(self.layout, WordLayout):
            why = self.layout or "no word layout was given"
            raise MessageError("no_layout", f"cannot write words: {why}")
        held = {c: self.cache.get(c) for c in set(word)}
        missing = sorted(c for c, lm in held.items() if lm is None)
        if missing:
            if not len(self.cache):
                raise MessageError(
                    "no_model", "no model has reached the synthesizer yet; is the learner up?"
                )
            have = "".join(self.cache.chars())
            raise MessageError(
                "unknown_char",
                f"no model of {', '.join(map(repr, missing))} for the word {word!r} "
                f"(has: {have}); train them with `quill train --chars {''.join(missing)}`",
            )
        models = {c: lm.model for c, lm in held.items()}
        seed = request.seed if request.seed is not None else secrets.randbelow(MAX_SEED)
        deform = [letter_deformity_of(d) for d in request.deform]
        rng = np.random.default_rng(seed)
        started = time.perf_counter()
        words, trajectories = [], []
        try:
            for s in rng.integers(0, MAX_SEED, size=request.count).tolist():
                res = synthesize_word(
                    models,
                    self.layout,
                    word,
                    s if request.count > 1 else seed,
                    deform,
                    request.height_mm,
                    request.speed,
                    request.join,
                )
                trajectories.append(res.word)
                words.append(
                    WordLetters(
                        letters=res.letters(),
                        joined=res.joined,
                        baseline_mm=res.baseline_mm,
                        x_height_mm=res.x_height_mm,
                        model_versions={c: lm.snapshot.version for c, lm in held.items()},
                    )
                )
        except WordError as exc:
            raise MessageError(exc.code, str(exc)) from None
        except ValueError as exc:
            raise MessageError("invalid", str(exc)) from None
        for traj in trajectories:
            if traj.duration_s > MAX_LETTER_S:
                raise MessageError(
                    "too_long",
                    f"{word!r} at speed {request.speed:g} would last {traj.duration_s:.3g} s; at "
                    f"most {MAX_LETTER_S:g} s: ask a higher speed or a shorter word",
                )
        digest = hashlib.sha256("".join(held[c].snapshot.hash for c in sorted(held)).encode())
        return SynthReply(
            char="",
            word=word,
            model_version=max(lm.snapshot.version for lm in held.values()),
            model_hash=digest.hexdigest(),
            seed=seed,
            deform=request.deform,
            trajectories=trajectories,
            words=words,
            compute_ms=(time.perf_counter() - started) * 1e3,
        )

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
        try:
            layout: WordLayout | LayoutError = load_layout(settings.model_dir)
        except LayoutError as exc:
            layout = exc
            log.info("words off: %s", exc)
        synth = Synthesizer(runner.session, options, trust, layout)
        runner.add_closer(synth.close)
        synth.declare()
        runner.ready()
        print(f"{options.name}: answering {keys.SYNTH} and {keys.SYNTH}/<char>", flush=True)
        runner.wait()
    return 0

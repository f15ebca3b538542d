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
quill.messages.synth), through the request/reply helper of quill.transport.rpc: one plain
letter (`answered_inline`) on the zenoh thread that brought the query when nothing else is
being answered, anything more (a batch, deformities, a word, or while others are served) on
a small bounded WorkQueue; each publishes an `Event` on `quill/events/<name>/synth`.
A `SynthRequest` with `word` is drawn by quill.word_synthesis from the held models of its
letters and the word layout read at start from `<model_dir>/words-layout.json`
(quill.word_layout): `unknown_char` names the letters it has no model of, `no_layout` says how
to learn the layout. `quill/synthesizer/models` lists what it holds. Queries on `quill/check`
(`OrderCheckRequest`) judge a letter's stroke count, order and direction with the held model
(quill.stroke_order) and get an `OrderCheckReply`. It keeps serving what it
holds while the learner is down. A request with `encoding="binary"` is answered in
quill.messages.synth_binary (its event carries the JSON header only), each point's
covariance only with `cov`.
A request with `writer` (issue 16.3) is drawn with that writer's adapted model, received on
`quill/model/<char>/writer/<id>` (a second AdvancedSubscriber, verified the same way); when
the synthesizer holds none, the general model draws it and the reply says so
(`writer_model` false, `note`). A word is that writer's when every letter of it is.

Readiness: its liveliness token `quill/alive/<name>` is visible once every key above is
declared; `quill/ready/<name>/<char>` once it can serve `char` (declared after the model is
held), and `quill/ready/<name>` once it holds at least one model and every model the learner
holds or is reading from disk (its `LoadPlan` on `quill/learner/plan`; with no plan,
PLAN_GRACE_S after the first model: an older learner or a replay). A request for a character
the plan says is on its way (or whose snapshot is being verified) is
answered `loading` with `retry_in_s`, the estimate of when it will be served.
"""

from __future__ import annotations

import hashlib
import logging
import secrets
import threading
import time
from collections.abc import Callable

import numpy as np
import zenoh
import zenoh.ext as zext
from quill import keys
from quill.config import Settings, load_settings
from quill.messages import synth_binary
from quill.messages.base import Message, MessageError, construct
from quill.messages.check import OrderCheckReply, OrderCheckRequest
from quill.messages.model import SYNTH_MODELS_KEY, ModelsQuery, ModelsReply, SnapshotStatus
from quill.messages.readiness import LoadPlan, ModelLoading
from quill.messages.synth import MAX_SEED, SynthReply, SynthRequest, WordLetters
from quill.messages.trajectory import MAX_LETTER_S
from quill.model_store import LoadedModel
from quill.preprocessing import prepare
from quill.signing import trusted_key_path
from quill.stroke_order import check_order
from quill.synthesis import synthesize
from quill.transport import Endpoint, ServiceRunner, WorkQueue, serve
from quill.transport.events import publish
from quill.wire import deformity_of, letter_deformity_of, order_check_reply, sample_of
from quill.word_layout import LayoutError, WordLayout, load_layout
from quill.word_synthesis import WordError, synthesize_word

from quill_services.synthesizer import requests
from quill_services.synthesizer.model_cache import ModelCache, SnapshotTrust, char_of
from quill_services.synthesizer.options import SynthOptions

log = logging.getLogger("quill.synthesizer")
SNAPSHOT_QUEUE = 256
VERIFY_PRIOR_S = 1.0  # seconds to verify a snapshot, until one was measured
PLAN_GRACE_S = 5.0  # with models but no learner plan this long after the first: ready anyway


class Synthesizer:
    """Snapshot intake, synthesis queries and the models listing of one synthesizer."""

    def __init__(
        self,
        session: zenoh.Session,
        options: SynthOptions,
        trust: SnapshotTrust,
        layout: WordLayout | LayoutError | None = None,
        serving: Callable[[str | None], bool] | None = None,
    ) -> None:
        self.session = session
        self.layout = layout  # the word layout, or why there is none
        self.serving = serving or (lambda _char: True)
        self.plan: LoadPlan | None = None
        self._plan_at = 0.0  # monotonic time the plan arrived
        self._arriving: dict[str, float] = {}  # char -> when its snapshot came (verifying)
        self._verify_s: list[float] = []
        self._ready = False
        self._ready_lock = threading.Lock()
        self._first_model_at: float | None = None
        self._closed = threading.Event()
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
            encode=encode_reply,
            inline=answered_inline,
        )
        self._entities: list = []

    def declare(self) -> None:
        threading.Thread(target=self._ready_without_plan, name="synth-ready", daemon=True).start()
        self._entities = [
            zext.declare_advanced_subscriber(
                self.session,
                f"{keys.ROOT}/model/*",
                self._on_snapshot,
                history=zext.HistoryConfig(detect_late_publishers=True, max_samples=1),
                recovery=zext.RecoveryConfig(periodic_queries=None, heartbeat=True),
            ),
            zext.declare_advanced_subscriber(
                self.session,
                keys.WRITER_MODELS_ALL,
                self._on_snapshot,
                history=zext.HistoryConfig(detect_late_publishers=True, max_samples=1),
                recovery=zext.RecoveryConfig(periodic_queries=None, heartbeat=True),
            ),
            zext.declare_advanced_subscriber(
                self.session,
                keys.LEARNER_PLAN,
                self._on_plan,
                history=zext.HistoryConfig(detect_late_publishers=True, max_samples=1),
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
        self._closed.set()
        for entity in self._entities:
            entity.undeclare()
        self.work.close(timeout=5.0)
        self.intake.close(timeout=5.0)

    # -- snapshots --

    def _on_snapshot(self, sample: zenoh.Sample) -> None:
        key, payload = str(sample.key_expr), sample.payload.to_bytes()
        char = char_of(key)
        general = key == keys.model(char) if char else False  # not a writer's model
        if general and self.cache.get(char) is None:
            self._arriving.setdefault(char, time.monotonic())
        if not self.intake.submit(lambda: self._offer(key, payload)):
            status = SnapshotStatus(outcome="rejected", code="busy", message=f"dropped ({key})")
            self._event("snapshot_rejected", status)

    def _offer(self, key: str, payload: bytes) -> None:
        started = time.monotonic()
        status = self.cache.offer(key, payload)
        if status.writer is not None:  # a writer's model: no readiness, no loading estimate
            self._event(f"snapshot_{status.outcome}", status)
            return
        self._arriving.pop(status.char, None)
        if status.outcome == "loaded":
            self._verify_s = [*self._verify_s[-15:], time.monotonic() - started]
            self.serving(status.char)
            self._check_ready()
        if status.outcome == "rejected":
            log.warning("refused a snapshot on %s: %s: %s", key, status.code, status.message)
        elif status.outcome == "loaded":
            log.info("holding %r v%d (%s)", status.char, status.version, status.hash[:12])
        self._event(f"snapshot_{status.outcome}", status)

    # -- readiness --

    def _on_plan(self, sample: zenoh.Sample) -> None:
        try:
            plan = LoadPlan.from_json(sample.payload.to_bytes())
        except MessageError as exc:
            log.warning("ignored a bad plan on %s: %s", sample.key_expr, exc)
            return
        self.take_plan(plan)

    def take_plan(self, plan: LoadPlan) -> None:
        """Use `plan` (the learner's newest) for readiness and `loading` estimates."""
        self.plan, self._plan_at = plan, time.monotonic()
        self._check_ready()

    def _check_ready(self) -> None:
        """Declare `quill/ready/<name>` once every model the learner holds is held here."""
        with self._ready_lock:
            if self._ready or not len(self.cache):
                return
            plan = self.plan
            if plan is None:
                first = self._first_model_at = self._first_model_at or time.monotonic()
                if time.monotonic() - first < PLAN_GRACE_S:
                    return
            elif not {*plan.by_state("held"), *plan.by_state("loading")} <= set(self.cache.chars()):
                return
            self._ready = self.serving(None)
        if self._ready:
            log.info("ready: holding %s", "".join(self.cache.chars()))

    def _ready_without_plan(self) -> None:
        """Check readiness again once the plan's grace period after the first model passed."""
        while not self._ready and not self._closed.wait(0.5):
            if self._first_model_at is not None:
                self._check_ready()

    def _verify_estimate(self) -> float:
        return (
            float(sum(self._verify_s) / len(self._verify_s)) if self._verify_s else VERIFY_PRIOR_S
        )

    def _missing(self, char: str) -> MessageError:
        """Why `char` cannot be served now: `loading` (with an estimate) if it is on its way,
        else `no_model` (nothing held yet) or `unknown_char`."""
        verify = self._verify_estimate()
        if char in self._arriving:
            waited = time.monotonic() - self._arriving.get(char, time.monotonic())
            return ModelLoading(char, max(0.1, verify - waited), "its snapshot is being verified")
        plan = self.plan
        coming = plan.coming() if plan is not None else {}
        if char in coming:
            eta = coming[char]
            if eta is None:
                return ModelLoading(char, None, "the learner is training it")
            left = max(0.0, eta - (time.monotonic() - self._plan_at)) + verify
            state = next(c.state for c in plan.chars if c.char == char) if plan else "held"
            why = {
                "held": "the learner has published it",
                "loading": "the learner is reading it from disk",
                "training": "the learner is training it",
            }.get(state, "queued for training at the learner")
            return ModelLoading(char, left, why)
        if plan is not None and not plan.complete:
            return ModelLoading(char, None, "the learner is still reading its data")
        if not len(self.cache):
            return MessageError(
                "no_model", "no model has reached the synthesizer yet; is the learner up?"
            )
        have = "".join(self.cache.chars())
        return MessageError("unknown_char", f"no model of {char!r} (has: {have})")

    # -- queries --

    def _synth(self, request: SynthRequest, _key: str) -> SynthReply:
        return self.handle(request)

    def handle(self, request: SynthRequest) -> SynthReply:
        """Draw the letters of `request` with the held model of its character (or the words
        with the held models of their letters)."""
        if request.word is not None:
            return self.handle_word(request)
        loaded, mine, note = self._model_for(request.char, request.writer)
        seed = request.seed if request.seed is not None else secrets.randbelow(MAX_SEED)
        deform = [deformity_of(d) for d in request.deform]
        started = time.perf_counter()
        try:
            trajectories = synthesize(
                loaded.model,
                request.count,
                seed,
                deform,
                request.height_mm,
                request.speed,
                covariance=request.cov,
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
        # built from checked values (the request's, the model's, letters from_points made):
        # no second validation of every stroke on the way out
        return construct(
            SynthReply,
            char=request.char,
            model_version=snap.version,
            model_hash=snap.hash,
            seed=seed,
            deform=request.deform,
            trajectories=trajectories,
            compute_ms=(time.perf_counter() - started) * 1e3,
            writer=request.writer,
            writer_model=mine,
            note=note,
        )

    def _model_for(self, char: str, writer: str | None) -> tuple[LoadedModel, bool, str]:
        """(model, whether it is `writer`'s adapted one, a note when it is not) for `char`;
        the general model when the writer has none here (MessageError if neither is held)."""
        if writer is not None:
            mine = self.cache.get(char, writer)
            if mine is not None:
                return mine, True, ""
        loaded = self.cache.get(char)
        if loaded is None:
            raise self._missing(char)
        if writer is None:
            return loaded, False, ""
        held = self.cache.writers().get(writer)
        why = (
            f"writer {writer!r} has no adapted model of {char!r} here"
            if held
            else f"no adapted models of writer {writer!r} here (the learner adapts once it "
            f"holds 3 of their letters: QuillClient.teach(..., writer=ID, adapt=True))"
        )
        return loaded, False, f"{why}; drawn with the general model"

    def handle_word(self, request: SynthRequest) -> SynthReply:
        """Draw `request.count` words `request.word` (quill.word_synthesis)."""
        word = request.word or ""
        if not isinstance(self.layout, WordLayout):
            why = self.layout or "no word layout was given"
            raise MessageError("no_layout", f"cannot write words: {why}")
        held = {c: self.cache.get(c) for c in set(word)}
        mine = {c: self.cache.get(c, request.writer) for c in held} if request.writer else {}
        held.update({c: lm for c, lm in mine.items() if lm is not None})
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
            writer=request.writer,
            writer_model=bool(mine) and all(lm is not None for lm in mine.values()),
            note=_word_note(request.writer, mine),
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


def _word_note(writer: str | None, mine: dict) -> str:
    """Which letters of a word the writer's models did not draw ("" if all did)."""
    general = sorted(c for c, lm in mine.items() if lm is None)
    if writer is None or not general:
        return ""
    return f"writer {writer!r} has no adapted model of {''.join(general)}: general models drew them"


def answered_inline(request: SynthRequest) -> bool:
    """Whether `request` is answered on the zenoh thread that brought it: one letter, not
    deformed, not a word (a fraction of a millisecond, bounded by the model's stroke count);
    batches, deformed letters and words go to the bounded work queue."""
    return request.word is None and request.count == 1 and not request.deform


def encode_reply(request: SynthRequest, reply: SynthReply) -> tuple[bytes, bytes]:
    """The reply in the encoding the request asked for, and the JSON its event carries (the
    binary reply's header: the event never encodes the letters a second time)."""
    if request.encoding == "binary":
        return synth_binary.encode(reply, cov=request.cov)
    raw = reply.to_json()
    return raw, raw


def run(options: SynthOptions | None = None, settings: Settings | None = None) -> int:
    """Serve until SIGINT/SIGTERM (module docstring)."""
    options = options or SynthOptions()
    settings = settings or load_settings()
    with ServiceRunner(options.name, settings, ready=False, serving_later=True) as runner:
        key = trusted_key_path(settings.snapshot_trusted_key, settings.model_dir)
        trust = SnapshotTrust(key, insecure=settings.insecure_snapshots)
        try:
            layout: WordLayout | LayoutError = load_layout(settings.model_dir)
        except LayoutError as exc:
            layout = exc
            log.info("words off: %s", exc)
        synth = Synthesizer(runner.session, options, trust, layout, runner.serving)
        runner.add_closer(synth.close)
        synth.declare()
        runner.ready()
        print(f"{options.name}: answering {keys.SYNTH} and {keys.SYNTH}/<char>", flush=True)
        runner.wait()
    return 0

"""The learner service: models on disk, published for late joiners, improved by demonstrations.

On start it loads every snapshot in its model folder and trains the characters it lacks from
the configured data (rich progress on stderr), and those whose snapshot is of the old format
(format 1, which held the training letters). Beside every snapshot it saves its training store
entry (quill.train_store: the letters, partitions and provenance, which never go on the bus).
Each character's snapshot goes out as a `ModelSnapshot` on `quill/model/<char>` through a
zenoh.ext AdvancedPublisher with a one-sample cache, publisher detection and sequence numbers:
an AdvancedSubscriber with history and late publisher detection (the synthesizer) gets the
latest snapshot of every character whether it joins before or after the learner, and per-
publisher sequencing means snapshots of different characters never shadow one another (with
timestamp-only tracking they do).

Demonstrations arrive on `quill/demo/<char>` as a put or a query (`Demonstration` -> `DemoAck`
or an error reply). A good one is stored with its provenance (demonstrations.py) and the
character is retrained in the background (retrain.py) on the original data plus every accepted
demonstration, then published as version + 1 (the snapshot file holds the version). A retrain
does nothing twice: the original letters are prepared once (`OriginalData.prepared`), the
guard's recognizer is fitted once, and the lognormal extraction of every anchor the new fit
shares with an earlier one (most of them, after one more demonstration) comes from the
process's memo (quill.kinematic_model.EXTRACTIONS: the solver's own results, the model is the
one a fresh fit makes, bit for bit). A bad one
changes nothing and is reported on `quill/events/learner/demo_rejected`. `quill/learner/models`
lists what the learner holds. A restart resumes from disk: same versions, no retraining, except
for demonstrations stored but not yet in a model (learner-state.json says which are in).

Signing: every snapshot the learner saves or publishes carries its Ed25519 signature
(quill.signing; private key `Settings.snapshot_key`, default `<model_dir>/.keys/learner.key`,
created on first start). Synthesizers refuse snapshots without it. A file in the model folder
whose signature does not verify with this key (forged, modified, another learner's) is not
served; an unsigned one (as `quill train` writes them) is signed and rewritten, unless
`Settings.adopt_unsigned` is false. Every refusal is a `ServiceFault` event (`failed`).

Storage faults: before it serves, the learner checks that it can write its model folder, its
demonstrations folder and its key. If it cannot (read-only, missing, full), it publishes a
`ServiceFault` on `quill/events/learner/failed` and a `ServiceStatus` (not ready, why) on
`quill/events/learner/status`, does not declare its liveliness token, and tries again with a
back-off (0.5 s doubling to 30 s) until it can. A retrain whose result cannot be saved is a
`failed` event too and is retried with back-off (at most 6 times, retrain.py); a demonstration
that cannot be stored is answered `storage_error` (nothing acknowledged).

Demonstrations: each carries a `request_id` (the client sets a uuid); a repeated id gets the
first outcome again and stores nothing (quill.transport.recent, last 1024 ids). With trusted
source keys (`Settings.demo_trusted_keys`; sources.py) only demonstrations signed by the key
of the source they name are taken (`unauthorized` otherwise). Each source is rate-limited
(`Settings.demo_rate_per_s`, `demo_burst`; rate_limit.py): over the limit the answer is
`rate_limited`. Events name a demonstration by request id, character and source
(`DemoSummary`, `DemoAck`, `DemoRejected`), never with its strokes or the writer's name.

Readiness: the liveliness token `quill/alive/learner` appears once the storage check passed,
the stored snapshots are published and the keys above answer; once the characters it lacked
are trained too, the learner declares `quill/ready/learner` and publishes its `ModelsReply` on
`quill/events/learner/ready`. Meanwhile its `LoadPlan` on `quill/learner/plan` (plan.py;
kept for late joiners) says which characters it holds, trains and queues, with estimates.
Demonstrations go through the request/reply helper of quill.transport.rpc (`Endpoint`), puts
and queries alike.
"""

from __future__ import annotations

import json
import logging
import re
import sys
import threading
import time
from collections.abc import Iterator, Sequence
from pathlib import Path

import zenoh
import zenoh.ext as zext
from quill import keys, train_store
from quill.config import Settings, load_settings
from quill.errors import QuillError, one_line
from quill.guard import READER_PER_CHAR, Reader, fit_reader
from quill.messages.base import Message
from quill.messages.demo import MAX_DEMO_BYTES, DemoAck, Demonstration, DemoRejected, DemoSummary
from quill.messages.events import ErrorReply, ServiceFault, ServiceStatus
from quill.messages.model import (
    LEARNER_MODELS_KEY,
    AdaptReport,
    ModelSnapshot,
    ModelsQuery,
    ModelsReply,
    RetrainReport,
)
from quill.model_store import (
    LoadedModel,
    from_bytes,
    save,
    snapshot_name,
    snapshot_paths,
    to_bytes,
)
from quill.preprocessing import Prepared, prepare_all
from quill.samples import Sample, per_char
from quill.signing import Signer, SigningKeyError, learner_key_path
from quill.snapshot import OldSnapshotError, SnapshotError, is_signed, sign, write_atomic
from quill.training import DEFAULT_PARAMS, fit_parallel, guarded_snapshot, train_prepared
from quill.transport import Call, Endpoint, Outcome, ServiceRunner, WorkQueue, serve
from quill.wire import model_info, snapshot_message

from quill_services.learner.demonstrations import DemoError, DemoStore, check
from quill_services.learner.options import LearnerOptions
from quill_services.learner.plan import PlanTracker
from quill_services.learner.rate_limit import RateLimiter
from quill_services.learner.retrain import Retrainer, RetryLater
from quill_services.learner.sources import SourceKeys
from quill_services.learner.writers import WRITERS_DIR, WriterLetters

log = logging.getLogger("quill.learner")
SERVICE = "learner"
STATE_FILE = "learner-state.json"
STATE_FORMAT = "quill.learner-state"
HEARTBEAT_S = 1.0  # sporadic heartbeat: a subscriber that missed the last snapshot recovers it
DEMO_QUEUE = 32
REMEMBERED_REQUESTS = 1024  # demonstration request ids answered again with the first outcome
STORAGE_BACKOFF_S = (0.5, 30.0)  # first and longest wait between storage checks at start
PROBE_NAME = ".quill-write-probe"


def say(text: str) -> None:
    """A status line on stdout, for a person (readiness is the liveliness token, not this)."""
    print(f"{SERVICE}: {text}", flush=True)


# --- the original data -------------------------------------------------------------------


class OriginalData:
    """The configured datasets, loaded once on first use (thread-safe), by character."""

    def __init__(self, paths: list[Path] | None) -> None:
        self.paths = paths
        self.error: str | None = None
        self._by_char: dict[str, list[Sample]] | None = None
        self._prepared: dict[str, list[Prepared]] = {}
        self._lock = threading.Lock()
        self._reader: Reader | None = None
        self._reader_done = False
        self._reader_lock = threading.Lock()

    def ensure(self) -> bool:
        """Load if not loaded yet; False (and `error` set) when the data cannot be read."""
        from quill.datasets import NoDataError, load_paths
        from quill.samples import DataFormatError

        with self._lock:
            if self._by_char is None and self.error is None:
                try:
                    samples = load_paths(self.paths).samples
                except (NoDataError, FileNotFoundError, DataFormatError, OSError) as exc:
                    self.error = str(exc)
                else:
                    by_char: dict[str, list[Sample]] = {}
                    for s in samples:
                        by_char.setdefault(s.char, []).append(s)
                    self._by_char = by_char
            return self._by_char is not None

    def chars(self) -> list[str]:
        return sorted(self._by_char or {}) if self.ensure() else []

    def samples(self, char: str) -> list[Sample]:
        if not self.ensure():
            raise RuntimeError(f"no original data to train on: {self.error}")
        return list((self._by_char or {}).get(char, []))

    def prepared(self, char: str) -> list[Prepared]:
        """`samples(char)` prepared (quill.preprocessing), once: every retrain of `char`
        trains on these same letters, so they are normalized and resampled only the first
        time."""
        with self._lock:
            got = self._prepared.get(char)
        if got is None:
            got, _ = prepare_all(self.samples(char))
            with self._lock:
                got = self._prepared.setdefault(char, got)
        return list(got)

    def reader(self) -> Reader | None:
        """The legibility guard's recognizer (quill.guard), fitted once on every character of
        the data and kept for all trainings and retrains; None without data or when it cannot
        be fitted (too few characters or writers)."""
        with self._reader_lock:
            if not self._reader_done and self.ensure():
                every = [s for group in (self._by_char or {}).values() for s in group]
                letters, _ = prepare_all(per_char(every, READER_PER_CHAR))
                self._reader = fit_reader(letters)
                self._reader_done = True
            return self._reader


# --- which demonstrations each model holds -----------------------------------------------


class LearnerState:
    """`learner-state.json`: per character, the version, hash and demonstration ids it holds."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self.chars: dict[str, dict] = {}
        self._lock = threading.Lock()

    def load(self) -> None:
        try:
            doc = json.loads(self.path.read_bytes())
        except FileNotFoundError:
            return
        except (OSError, ValueError) as exc:
            log.warning("%s unreadable (%s); demonstrations will be re-applied", self.path, exc)
            return
        if isinstance(doc, dict) and doc.get("format") == STATE_FORMAT:
            self.chars = {str(c): v for c, v in doc.get("chars", {}).items() if isinstance(v, dict)}

    def demos_in(self, char: str, loaded: LoadedModel) -> set[str]:
        """Demonstration ids inside the model `loaded` (empty if the state is of another model)."""
        entry = self.chars.get(char, {})
        if entry.get("hash") != loaded.snapshot.hash:
            return set()
        return set(entry.get("demos", []))

    def version_floor(self, char: str) -> int:
        return int(self.chars.get(char, {}).get("version", 0))

    def record(self, char: str, loaded: LoadedModel, demos: list[str]) -> None:
        with self._lock:
            snap = loaded.snapshot
            self.chars[char] = {"version": snap.version, "hash": snap.hash, "demos": demos}
            doc = {"format": STATE_FORMAT, "format_version": 1, "chars": self.chars}
            write_atomic(self.path, json.dumps(doc, sort_keys=True).encode())


def fit_snapshot(
    char: str,
    samples: list[Sample],
    params: dict,
    version: int,
    reader: Reader | None = None,
    prepared: Sequence[Prepared] = (),
) -> tuple[bytes, bytes]:
    """Train one character's model (guarded by `reader`, see quill.guard) and encode it as
    (snapshot bytes, training store bytes) (ValueError if it cannot). `prepared`: letters of
    `char` prepared already (the learner's original data, `OriginalData.prepared`), which
    come before `samples` in the training set."""
    mine, _ = prepare_all(s for s in samples if s.char == char)
    prepared = [*prepared, *mine]
    if not prepared:
        raise ValueError(f"no usable samples of {char!r}")
    result = train_prepared({char: prepared}, params, version, progress=False, reader=reader)
    if char not in result.snapshots:
        raise ValueError(result.failed.get(char, f"training {char!r} failed"))
    return result.snapshots[char], result.training[char]


def fit_snapshots(
    samples: dict[str, list[Sample]],
    params: dict,
    versions: dict[str, int],
    reader: Reader | None,
    n_jobs: int | None = None,
) -> Iterator[tuple[str, tuple[bytes, bytes] | str]]:
    """`fit_snapshot` of every character, fitted in `n_jobs` processes (quill.training
    .fit_parallel): (char, (snapshot bytes, training store bytes) or why not) as each
    finishes."""
    groups: dict[str, list] = {}
    for char, mine in samples.items():
        groups[char], _ = prepare_all(s for s in mine if s.char == char)
        if not groups[char]:
            del groups[char]
            yield char, f"no usable samples of {char!r}"
    for char, got in fit_parallel(groups, {**DEFAULT_PARAMS, **params}, n_jobs):
        if isinstance(got, str):
            yield char, got
            continue
        try:
            yield char, guarded_snapshot(char, got, groups[char], params, versions[char], reader)
        except ValueError as exc:
            yield char, str(exc)


# --- the service -------------------------------------------------------------------------


class Learner:
    """Holds, trains, stores and publishes the models; takes demonstrations (module doc)."""

    def __init__(self, session: zenoh.Session, settings: Settings, options: LearnerOptions):
        self.session = session
        self.options = options
        self.model_dir = Path(options.model_dir or settings.model_dir)
        self.key_path = learner_key_path(settings.snapshot_key, self.model_dir)
        self.key_configured = settings.snapshot_key is not None
        self.adopt_unsigned = settings.adopt_unsigned
        self.signer: Signer | None = None  # set by open_storage()
        self.limiter = RateLimiter(settings.demo_rate_per_s, settings.demo_burst)
        self.sources = SourceKeys(settings.demo_trusted_keys)
        self.data = OriginalData(options.data or settings.data or None)
        self.store = DemoStore(
            self.model_dir / "demonstrations", max_per_char=options.max_demos_per_char
        )
        self.state = LearnerState(self.model_dir / STATE_FILE)
        self.models: dict[str, LoadedModel] = {}
        # write in my style (writers.py): each writer's letters and adapted models
        self.writers = WriterLetters(self.model_dir / WRITERS_DIR)
        self.writer_models: dict[tuple[str, str], LoadedModel] = {}  # (char, writer id)
        self._full: dict[str, tuple[str, object]] = {}  # char -> (snapshot hash, full model)
        self.outdated: set[str] = set()  # old-format snapshots found, to be retrained
        self.ready = threading.Event()
        self._pubs: dict[str, zext.AdvancedPublisher] = {}
        self._lock = threading.Lock()
        self._closed = False
        self.retrainer = Retrainer(
            self._retrain, on_retry=self._retry_fault, on_give_up=self._give_up_fault
        )
        self.adapter = Retrainer(  # one writer at a time, coalescing like the retrains
            self._adapt,
            on_retry=lambda w, n, delay, why: self._fault(
                "adapt", f"writer {w}: {why}", attempt=n, retry_in_s=delay
            ),
            on_give_up=lambda w, n, why: self._fault(
                "adapt", f"writer {w}: gave up after {n} attempts: {why}", gave_up=True
            ),
        )
        self.work = WorkQueue("learner-demo", maxsize=DEMO_QUEUE, workers=1)
        self._entities: list = []
        self.plan = PlanTracker(self._publish_plan)
        self._plan_pub: zext.AdvancedPublisher | None = None

    # -- wiring --

    def declare(self) -> None:
        """Declare the demonstration subscriber and queryable and the models queryable."""
        demos = Endpoint(
            self.session,
            SERVICE,
            "demo",
            self.accept,
            decode=self.decode_demo,
            work=self.work,
            on_outcome=self._demo_outcome,
            busy_message="the learner is busy; send it again shortly",
            remember=REMEMBERED_REQUESTS,
            summarize=summarize_demo,
        )
        self._entities = [
            *demos.declare(f"{keys.ROOT}/demo/*", puts=True),
            serve(self.session, SERVICE, "models", LEARNER_MODELS_KEY, ModelsQuery, self._models),
        ]

    def close(self) -> None:
        self._closed = True
        for entity in self._entities:
            entity.undeclare()
        self.work.close(timeout=2.0)
        self.retrainer.close()
        self.adapter.close()
        with self._lock:
            pubs, self._pubs = list(self._pubs.values()), {}
        for pub in pubs:
            pub.undeclare()
        if self._plan_pub is not None:
            self._plan_pub.undeclare()
            self._plan_pub = None

    def _publish_plan(self, plan: Message) -> None:
        """Put the plan on `quill/learner/plan` (the publisher keeps it for late joiners)."""
        with self._lock:
            if self._closed:
                return
            if self._plan_pub is None:
                self._plan_pub = zext.declare_advanced_publisher(
                    self.session,
                    keys.LEARNER_PLAN,
                    cache=zext.CacheConfig(1),
                    publisher_detection=True,
                )
            pub = self._plan_pub
        try:
            pub.put(plan.to_json())
        except zenoh.ZError as exc:
            log.debug("plan not published: %s", exc)

    # -- storage --

    def open_storage(self) -> str | None:
        """Check the folders can be written and load (or create) the signing key; the reason
        (one line) if not."""
        try:
            for folder in (self.model_dir, self.store.root):
                folder.mkdir(parents=True, exist_ok=True)
                probe = folder / PROBE_NAME
                write_atomic(probe, b"")
                probe.unlink()
            if self.key_configured:
                self.signer = Signer.load(self.key_path)
            else:
                self.signer = Signer.load_or_create(self.key_path)
        except OSError as exc:
            where = exc.filename or self.model_dir
            return one_line(
                f"cannot write {where} ({exc.strerror or exc}); make the model folder "
                f"{self.model_dir} writable (QUILL_MODEL_DIR) and free some space"
            )
        except SigningKeyError as exc:
            return exc.message
        return None

    def wait_storage(self, stopping: threading.Event) -> bool:
        """`open_storage` until it works (True) or a stop is asked (False); each failure is a
        `failed` event and a not-ready `status` event, retried with back-off."""
        first, longest = STORAGE_BACKOFF_S
        attempt = 0
        while (reason := self.open_storage()) is not None:
            attempt += 1
            delay = min(first * 2 ** (attempt - 1), longest)
            self._fault("storage", reason, attempt=attempt, retry_in_s=delay)
            self._event("status", ServiceStatus(service=SERVICE, ready=False, reason=reason))
            if stopping.wait(delay):
                return False
        if attempt:
            say(f"storage usable again after {attempt} failed checks")
        return True

    def _fault(
        self,
        stage: str,
        message: str,
        *,
        code: str = "storage_error",
        char: str = "",
        attempt: int = 0,
        retry_in_s: float | None = None,
        gave_up: bool = False,
    ) -> None:
        """Publish a `ServiceFault` on `quill/events/learner/failed` and say it on stderr."""
        fault = ServiceFault(
            service=SERVICE,
            stage=stage,
            code=code,
            char=char,
            message=one_line(message),
            attempt=attempt,
            retry_in_s=retry_in_s,
            gave_up=gave_up,
        )
        retry = f" (attempt {attempt}, again in {retry_in_s:g} s)" if retry_in_s else ""
        print(f"{SERVICE}: {stage} failed: {fault.message}{retry}", file=sys.stderr, flush=True)
        self._event("failed", fault)

    def _retry_fault(self, char: str, attempt: int, delay: float, reason: str) -> None:
        self._fault("retrain", reason, char=char, attempt=attempt, retry_in_s=delay)

    def _give_up_fault(self, char: str, attempts: int, reason: str) -> None:
        message = f"gave up after {attempts} attempts: {reason}"
        self._fault("retrain", message, char=char, attempt=attempts, gave_up=True)
        self._event("retrained", RetrainReport(char=char, ok=False, message=one_line(message)))

    def _sign(self, payload: bytes) -> bytes:
        if self.signer is None:
            raise RuntimeError("the learner's signing key is not loaded (open_storage first)")
        return sign(payload, self.signer)

    def _persist(
        self, char: str, loaded: LoadedModel, payload: bytes, training: bytes, demos: list[str]
    ) -> None:
        """Save the training store entry, the snapshot file and the state (OSError if the
        folder cannot be written)."""
        train_store.save(self.model_dir, char, training)
        save(self.model_dir, payload, char)
        self.state.record(char, loaded, demos)

    # -- models on disk and on the wire --

    def _publisher(self, key: str) -> zext.AdvancedPublisher:
        with self._lock:
            pub = self._pubs.get(key)
            if pub is None:
                pub = self._pubs[key] = zext.declare_advanced_publisher(
                    self.session,
                    key,
                    congestion_control=zenoh.CongestionControl.BLOCK,
                    cache=zext.CacheConfig(
                        1,
                        replies_config=zext.RepliesConfig(
                            congestion_control=zenoh.CongestionControl.BLOCK
                        ),
                    ),
                    sample_miss_detection=zext.MissDetectionConfig(
                        heartbeat=None, sporadic_heartbeat=HEARTBEAT_S
                    ),
                    publisher_detection=True,
                )
            return pub

    def install(self, char: str, loaded: LoadedModel, payload: bytes) -> None:
        """Hold `loaded` as the model of `char` and publish it."""
        with self._lock:
            self.models[char] = loaded
        self._publish(keys.model(char), char, payload)
        self.plan.held(char)

    def install_writer(self, char: str, writer: str, loaded: LoadedModel, payload: bytes) -> None:
        """Hold `loaded` as `writer`'s model of `char` and publish it on its writer key."""
        with self._lock:
            self.writer_models[char, writer] = loaded
        self._publish(keys.writer_model(char, writer), char, payload)

    def _publish(self, key: str, char: str, payload: bytes) -> None:
        message = snapshot_message(payload).to_json()
        if len(message) > ModelSnapshot.MAX_BYTES:
            log.error("snapshot on %s is %d bytes, over the wire limit", key, len(message))
            return
        try:
            self._publisher(key).put(message)
        except zenoh.ZError as exc:  # the session is closing (or closed)
            if not self._closed:
                log.warning("could not publish %r on %s: %s", char, key, exc)

    def _load_file(self, path: Path) -> tuple[LoadedModel, bytes, bool]:
        """(model, signed payload, adopted) of one file; SnapshotError/OSError if refused."""
        assert self.signer is not None
        payload = path.read_bytes()
        adopt = self.adopt_unsigned and not is_signed(payload)
        loaded = from_bytes(payload, None if adopt else self.signer.verifier())
        char = loaded.snapshot.char
        if path.name != snapshot_name(char):
            raise SnapshotError(
                f"holds the model of {char!r}, which belongs in {snapshot_name(char)}; "
                "not served (rename or retrain it)",
                code="wrong_file",
            )
        if adopt:
            payload = self._sign(payload)
            loaded = from_bytes(payload)
        return loaded, payload, adopt

    def _load_dir(self) -> None:
        for path in snapshot_paths(self.model_dir):
            try:
                loaded, payload, adopted = self._load_file(path)
            except OldSnapshotError:
                char = chr(int(path.stem.removeprefix("char-"), 16))
                if path.with_suffix(".snap").exists():
                    continue  # the old file of a character that has a new snapshot
                self.outdated.add(char)
                say(f"{path.name} ({char!r}) is of the old snapshot format: retraining it")
                continue
            except (OSError, SnapshotError) as exc:
                code = exc.code if isinstance(exc, QuillError) else "storage_error"
                self._fault("snapshot", f"skipped {path}: {exc}", code=code)
                continue
            char = loaded.snapshot.char
            if adopted:
                try:
                    save(self.model_dir, payload, char)
                except OSError as exc:
                    self._fault("save", f"cannot sign {path} in place: {exc}", char=char)
                say(f"signed the unsigned snapshot {path.name} ({char!r})")
            self.install(char, loaded, payload)

    def _to_train(self) -> list[str]:
        if self.options.chars:
            wanted = dict.fromkeys(self.options.chars)
            return [c for c in wanted if c not in self.models and not c.isspace()]
        if self.models or self.outdated:
            return sorted(self.outdated - set(self.models))
        return self.data.chars()

    def _train_missing(self, todo: list[str], stopping: threading.Event) -> int:
        from rich.console import Console
        from rich.progress import Progress

        params = {**DEFAULT_PARAMS, "kinematics": True, **self.options.params}
        trained = 0
        reader = self.data.reader()
        samples = {c: self.data.samples(c) + self.store.samples(c) for c in todo}
        versions = {c: self.state.version_floor(c) + 1 for c in todo}
        jobs = self.options.jobs
        with Progress(console=Console(stderr=True)) as bar:
            task = bar.add_task(f"training {len(todo)} characters", total=len(todo))
            for char in todo:
                self.plan.training(char)
            for char, got in fit_snapshots(samples, params, versions, reader, jobs):
                if stopping.is_set():
                    break
                bar.update(task, description=f"training: {char!r} done", advance=1)
                ok = False
                try:
                    if isinstance(got, str):
                        raise ValueError(got)
                    payload, training = got
                    payload = self._sign(payload)
                    loaded = from_bytes(payload)
                    self._persist(char, loaded, payload, training, self.store.ids(char))
                except (ValueError, RuntimeError) as exc:
                    print(f"{SERVICE}: cannot train {char!r}: {exc}", file=sys.stderr, flush=True)
                except OSError as exc:
                    self._fault("save", f"cannot save the model of {char!r}: {exc}", char=char)
                else:
                    self.install(char, loaded, payload)
                    trained += 1
                    ok = True
                self.plan.done(char, ok)
        return trained

    def load(self) -> None:
        """Index stored demonstrations, read the state, load and publish every snapshot."""
        errors = self.store.load()
        for path, why in errors.items():
            print(f"{SERVICE}: skipped demonstration {path}: {why}", file=sys.stderr, flush=True)
        self.state.load()
        self.plan.loading(_chars_on_disk(self.model_dir))
        self._load_dir()
        for path, why in self.writers.load().items():
            print(f"{SERVICE}: skipped a writer's letter {path}: {why}", file=sys.stderr)
        self._load_writers()
        loaded = "".join(sorted(self.models))
        say(f"loaded {len(self.models)} snapshots from {self.model_dir} ({loaded})")
        self.plan.held(*self.models)
        self.plan.loaded_all()
        if self.options.chars or self.models:  # what it will train is known without the data
            self.plan.queued(self._to_train())
            self.plan.finish()

    def start(self, stopping: threading.Event, on_ready=None) -> None:
        """Train what is missing, queue demonstrations not yet in a model, preload the data;
        then `on_ready()` (declares `quill/ready/learner`)."""
        loaded = len(self.models)
        todo = self._to_train()
        if todo and not self.data.ensure():
            print(f"{SERVICE}: cannot train {''.join(todo)}: {self.data.error}", file=sys.stderr)
            for char in todo:
                self.plan.done(char, ok=False)
            todo = []
        if todo:
            self.plan.queued(todo, {c: len(self.data.samples(c)) for c in todo})
        self.plan.finish()
        trained = self._train_missing(todo, stopping) if todo else 0
        for char in self.store.chars():
            lm = self.models.get(char)
            if lm is not None and set(self.store.ids(char)) - self.state.demos_in(char, lm):
                self.retrainer.request(char)
        for writer in self.writers.writers():  # letters stored since their models were made
            if self.writers.stale(writer):
                self.adapter.request(writer)
        self.ready.set()
        if on_ready is not None:
            on_ready()
        self._event("ready", self._models(ModelsQuery(), LEARNER_MODELS_KEY))
        self._event("status", ServiceStatus(service=SERVICE, ready=True))
        say(f"ready models={len(self.models)} loaded={loaded} trained={trained}")
        if self.models:
            self.data.ensure()  # so the first retrain does not wait for the data

    # -- retraining --

    def _retrain(self, char: str) -> None:
        started = time.perf_counter()
        current = self.models.get(char)
        if current is None:
            return
        ids = self.store.ids(char)
        try:
            demos = self.store.samples(char, ids)
        except OSError as exc:
            raise RetryLater(f"cannot read the demonstrations of {char!r}: {exc}") from None
        try:
            params = dict(current.snapshot.params)
            original = self.data.prepared(char)
            payload, training = fit_snapshot(
                char, demos, params, current.snapshot.version + 1, self.data.reader(), original
            )
            payload = self._sign(payload)
            loaded = from_bytes(payload)
        except (ValueError, RuntimeError) as exc:
            self._event("retrained", RetrainReport(char=char, ok=False, message=one_line(exc)))
            log.error("retraining %r failed: %s", char, exc)
            return
        if self._closed:
            return
        try:
            self._persist(char, loaded, payload, training, ids)
        except OSError as exc:
            raise RetryLater(
                f"cannot save the retrained {char!r} v{loaded.snapshot.version} in "
                f"{self.model_dir}: {exc.strerror or exc} ({exc.filename or ''})"
            ) from None
        self.install(char, loaded, payload)
        for writer in sorted({w for c, w in self.writer_models if c == char}):
            self.adapter.request(writer)  # their model of `char` adapted the old general one
        seconds = time.perf_counter() - started
        snap = loaded.snapshot
        say(f"retrained {char!r} v{snap.version} with {len(ids)} demonstrations in {seconds:.1f} s")
        report = RetrainReport(
            char=char,
            ok=True,
            version=snap.version,
            hash=snap.hash,
            n_train=snap.n_train,
            n_demos=len(ids),
            seconds=seconds,
        )
        self._event("retrained", report)

    # -- writers' own models (write in my style, writers.py) --

    def _load_writers(self) -> None:
        """Publish every writer's stored adapted snapshots (signed by this learner only)."""
        assert self.signer is not None
        for writer in self.writers.writers():
            for path in self.writers.snapshot_paths(writer):
                try:
                    payload = path.read_bytes()
                    loaded = from_bytes(payload, self.signer.verifier())
                    if loaded.model.writer_ != writer:
                        raise SnapshotError(f"holds no model of writer {writer!r}")
                except (OSError, SnapshotError) as exc:
                    self._fault("snapshot", f"skipped {path}: {exc}", code="bad_snapshot")
                    continue
                self.install_writer(loaded.snapshot.char, writer, loaded, payload)

    def _accept_writer(self, demo: Demonstration, key: str, current: LoadedModel | None) -> DemoAck:
        """Keep one of a writer's letters in their store and queue their adaptation."""
        try:
            added = self.writers.add(demo, key)
        except OSError as exc:
            self._fault("demo", f"cannot store a writer's letter of {demo.char!r}: {exc}")
            raise DemoError(
                "storage_error",
                f"the learner cannot store letters now ({exc.strerror or exc}); "
                "nothing was kept, send it again later",
            ) from None
        queued = self.adapter.request(demo.writer) if added.new else False
        return DemoAck(
            demo_id=added.demo_id,
            char=demo.char,
            status="accepted" if added.new else "duplicate",
            n_demos=added.n_demos,
            current_version=current.snapshot.version if current else 0,
            retrain_queued=queued,
            request_id=demo.request_id,
        )

    def _full_models(self) -> dict:
        """The full fit (quill.train_store) of every held character's model, refitted once
        per snapshot and kept; characters without a training store are left out."""
        with self._lock:
            held = {c: lm.snapshot.hash for c, lm in self.models.items()}
        out = {}
        for char, digest in sorted(held.items()):
            got = self._full.get(char)
            if got is None or got[0] != digest:
                try:
                    ts = train_store.load(self.model_dir, char)
                except SnapshotError as exc:
                    log.warning("no full model of %r to adapt: %s", char, exc)
                    continue
                got = self._full[char] = (digest, ts.model)
            out[char] = got[1]
        return out

    def _adapt(self, writer: str) -> None:
        """Adapt every general model to `writer`'s letters; save and publish their snapshots
        (event `adapted`, an AdaptReport that names the writer by id only)."""
        from quill.adaptation import MIN_LETTERS, AdaptError, adapt_models

        started = time.perf_counter()
        try:
            letters, _ = prepare_all(self.writers.samples(writer))
        except OSError as exc:
            raise RetryLater(f"cannot read writer {writer!r}'s letters: {exc}") from None
        if len(letters) < MIN_LETTERS:
            message = f"{len(letters)} letters stored; adaptation needs {MIN_LETTERS}"
            self._event("adapted", AdaptReport(writer=writer, ok=False, message=message))
            return
        try:
            adapted, style = adapt_models(self._full_models(), letters, writer)
        except (AdaptError, ValueError) as exc:
            report = AdaptReport(writer=writer, ok=False, message=one_line(exc))
            self._event("adapted", report)
            log.error("adapting to %r failed: %s", writer, exc)
            return
        folder = self.writers.folder(writer)
        saved: list[tuple[str, LoadedModel, bytes]] = []
        try:
            for char, model in sorted(adapted.items()):
                with self._lock:
                    general = self.models.get(char)
                    held = self.writer_models.get((char, writer))
                if general is None:
                    continue
                version = (held.snapshot.version if held else 0) + 1
                params = {**general.snapshot.params, "writer": writer}
                payload = self._sign(to_bytes(model, version, params, []))
                save(folder, payload, char)
                saved.append((char, from_bytes(payload), payload))
        except OSError as exc:
            raise RetryLater(f"cannot save writer {writer!r}'s models in {folder}: {exc}") from None
        if self._closed:
            return
        for char, loaded, payload in saved:
            self.install_writer(char, writer, loaded, payload)
        seconds = time.perf_counter() - started
        say(f"adapted {len(saved)} models to writer {writer!r} ({len(letters)} letters)")
        W = style.map
        self._event(
            "adapted",
            AdaptReport(
                writer=writer,
                ok=True,
                chars="".join(c for c, _, _ in saved),
                n_letters=style.n_letters,
                style_map=[[float(W[0, 0]), float(W[0, 1])], [float(W[1, 0]), float(W[1, 1])]],
                size=float(style.size),
                seconds=seconds,
            ),
        )

    # -- demonstrations --

    def decode_demo(self, call: Call) -> Demonstration:
        """The demonstration of a put or query on `quill/demo/<char>` (DemoError if bad)."""
        key, payload = call.key, call.payload
        if len(payload) > MAX_DEMO_BYTES:
            raise DemoError("too_large", f"{len(payload)} bytes; at most {MAX_DEMO_BYTES}")
        if "*" in key:
            raise DemoError("invalid", f"send to one character's key {keys.demo('a')}, not {key}")
        try:
            char = keys.char_of(key)
        except keys.KeyExprError as exc:
            raise DemoError("invalid", exc.message) from None
        demo = Demonstration.from_json(payload or b"{}")
        if demo.char != char:
            raise DemoError("invalid", f"a demonstration of {demo.char!r} sent on {key}")
        return demo

    def accept(self, demo: Demonstration, key: str) -> DemoAck:
        """Check, store and queue a retrain; raise DemoError (nothing changed) if refused."""
        char = demo.char
        self.sources.authenticate(demo)  # before the source's budget: a forged one costs none
        wait = self.limiter.take(demo.source)
        if wait > 0:
            raise DemoError(
                "rate_limited",
                f"source {demo.source!r} sends demonstrations faster than the learner takes "
                f"them; send the next one in {wait:.1f} s",
            )
        with self._lock:
            known = {c: lm.model.stroke_counts_.tolist() for c, lm in self.models.items()}
            current = self.models.get(char)
        check(demo, known)
        if demo.adapt:
            return self._accept_writer(demo, key, current)
        if not self.data.ensure():
            raise DemoError("no_data", f"no original data to retrain on: {self.data.error}")
        try:
            added = self.store.add(demo, key)
        except OSError as exc:
            self._fault("demo", f"cannot store a demonstration of {char!r}: {exc}", char=char)
            raise DemoError(
                "storage_error",
                f"the learner cannot store demonstrations now ({exc.strerror or exc}); "
                "nothing was kept, send it again later",
            ) from None
        queued = self.retrainer.request(char) if added.new else char in self.retrainer.pending()
        return DemoAck(
            demo_id=added.demo_id,
            char=char,
            status="accepted" if added.new else "duplicate",
            n_demos=added.n_demos,
            current_version=current.snapshot.version if current else 0,
            retrain_queued=queued,
            request_id=demo.request_id,
        )

    def _demo_outcome(self, outcome: Outcome) -> None:
        """After a demonstration's reply: `demo_accepted` or `demo_rejected` (with the reason);
        nothing for a repeated request id (it was reported the first time)."""
        if outcome.repeat:
            return
        if outcome.ok and isinstance(outcome.reply, DemoAck):
            self._event("demo_accepted", outcome.reply)
            return
        error = outcome.error or ErrorReply(code="internal", message="no reply")
        demo = outcome.request if isinstance(outcome.request, Demonstration) else None
        key = outcome.call.key
        source, char, request_id = "", "", ""
        if demo is not None:
            source, char, request_id = demo.source, demo.char, demo.request_id
        else:
            try:
                char = keys.char_of(key)
            except keys.KeyExprError:
                char = ""
        rejected = DemoRejected(
            key=key[:1024],
            char=char,
            code=error.code,
            message=error.message,
            source=source,
            request_id=request_id,
        )
        self._event("demo_rejected", rejected)
        size = len(outcome.call.payload)
        log.info("rejected a demonstration on %s (%d bytes): %s", key, size, error.message)

    # -- listing and events --

    def _models(self, _request: ModelsQuery, _key: str) -> ModelsReply:
        with self._lock:
            held = dict(self.models)
        infos = [model_info(lm, self.store.count(c)) for c, lm in sorted(held.items())]
        return ModelsReply(service=SERVICE, models=infos, pending=self.retrainer.pending())

    def _event(self, what: str, message: Message) -> None:
        try:
            self.session.put(keys.event(SERVICE, what), message.to_json())
        except zenoh.ZError as exc:
            log.debug("event %s not published: %s", what, exc)


def _chars_on_disk(folder: Path) -> list[str]:
    """The characters the snapshot files in `folder` are named after (`char-0061.json`)."""
    out = []
    for path in sorted(folder.glob("char-*")):
        m = re.fullmatch(r"char-([0-9a-f]{4,6})\..+", path.name)
        if m and (char := chr(int(m.group(1), 16))).isprintable() and not char.isspace():
            out.append(char)
    return list(dict.fromkeys(out))


def summarize_demo(demo: Message) -> Message:
    """What the event of a demonstration request says of it: ids and sizes, no strokes, no
    writer name."""
    if not isinstance(demo, Demonstration):
        return demo
    return DemoSummary(
        char=demo.char,
        source=demo.source,
        request_id=demo.request_id,
        n_strokes=len(demo.strokes),
        n_points=sum(len(s.t) for s in demo.strokes),
    )


def run(options: LearnerOptions | None = None, settings: Settings | None = None) -> int:
    """Serve until SIGINT/SIGTERM (module docstring)."""
    settings = settings or load_settings()
    with ServiceRunner(SERVICE, settings, ready=False, serving_later=True) as runner:
        learner = Learner(runner.session, settings, options or LearnerOptions())
        runner.add_closer(learner.close)
        if not learner.wait_storage(runner.stopping):
            return 0  # stopped while the storage was unusable (each try was reported)
        learner.load()
        learner.declare()
        runner.ready()  # serving what it loaded; training what is missing goes on meanwhile
        threading.Thread(
            target=learner.start,
            args=(runner.stopping, runner.serving),
            name="learner-start",
            daemon=True,
        ).start()
        runner.wait()
    return 0

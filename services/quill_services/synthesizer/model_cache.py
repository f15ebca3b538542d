"""The newest valid snapshot of every character, and what happened to each one offered.

`offer(key, payload)` checks a `ModelSnapshot` before it replaces anything: size and schema,
then the learner's signature (`SnapshotTrust`, before any other field is looked at), then the
key, the content hash, that the model rebuilds and draws. A bad snapshot leaves the held model
in place and is `rejected` (code `bad_signature` for an unsigned or foreign one). "Newest" is
the highest (version, created) among verified snapshots only, so a forged version 999 never
makes the learner's real next version stale; an older or repeated one changes nothing.

A writer's adapted model (`quill/model/<char>/writer/<id>`, issue 16.3) is held apart from the
general one, per (char, writer); it is refused (`wrong_key`) unless the model inside is that
writer's (and a general key refuses a writer's model), so no key can shadow another's model.
"""

from __future__ import annotations

import threading
from pathlib import Path

from quill import keys
from quill.errors import one_line
from quill.messages.base import MessageError
from quill.messages.model import ModelInfo, ModelSnapshot, SnapshotStatus
from quill.model_store import LoadedModel
from quill.signing import SigningKeyError, Verifier
from quill.snapshot import SignatureError, SnapshotError, is_signed, verify
from quill.synthesis import synthesize
from quill.wire import load_snapshot, model_info

MAX_CHARS = 4096
MAX_WRITER_MODELS = 65536  # writers' adapted models held, (char, writer) pairs


class SnapshotTrust:
    """Which snapshots count: those signed by the learner key in `path` (quill.signing).

    The key file is read when the first snapshot arrives after it exists (the learner may
    create it after this synthesizer started) and kept from then on (a new key needs a
    restart). With no key file, every snapshot is refused (`bad_signature`, saying what to
    configure) unless `insecure`, which accepts snapshots unverified.
    """

    def __init__(self, path: Path | None, insecure: bool = False) -> None:
        self.path = Path(path) if path else None
        self.insecure = insecure
        self._verifier: Verifier | None = None
        self._lock = threading.Lock()

    @classmethod
    def of(cls, verifier: Verifier) -> SnapshotTrust:
        trust = cls(None)
        trust._verifier = verifier
        return trust

    def verifier(self) -> Verifier | None:
        with self._lock:
            if self._verifier is None and self.path is not None and self.path.exists():
                try:
                    self._verifier = Verifier.load(self.path)
                except SigningKeyError as exc:
                    raise SignatureError(f"trusted key unusable: {exc}") from None
            return self._verifier

    def check(self, payload: bytes) -> None:
        """Raise SignatureError unless the snapshot bytes `payload` are trusted."""
        verifier = self.verifier()
        if verifier is not None:
            verify(payload, verifier)
        elif not self.insecure:
            where = self.path or "QUILL_SNAPSHOT_TRUSTED_KEY"
            state = "signed" if is_signed(payload) else "unsigned"
            raise SignatureError(
                f"{state} snapshot refused: no trusted learner key ({where} does not exist); "
                "configure QUILL_SNAPSHOT_TRUSTED_KEY with the learner's learner.pub, or set "
                "QUILL_INSECURE_SNAPSHOTS=1 on a closed test network"
            )


class ModelCache:
    """Thread-safe map char -> LoadedModel; `get` is a plain dict read."""

    def __init__(self, trust: SnapshotTrust, max_chars: int = MAX_CHARS) -> None:
        self.trust = trust
        self.max_chars = max_chars
        self._models: dict[str, LoadedModel] = {}
        self._writers: dict[tuple[str, str], LoadedModel] = {}  # (char, writer id)
        self._lock = threading.Lock()

    def get(self, char: str, writer: str | None = None) -> LoadedModel | None:
        """The general model of `char`, or `writer`'s adapted one (None if not held)."""
        return self._models.get(char) if writer is None else self._writers.get((char, writer))

    def writers(self) -> dict[str, list[str]]:
        """Writer id -> the characters of theirs held."""
        out: dict[str, list[str]] = {}
        for char, writer in sorted(self._writers):
            out.setdefault(writer, []).append(char)
        return out

    def __len__(self) -> int:
        return len(self._models)

    def chars(self) -> list[str]:
        return sorted(self._models)

    def infos(self) -> list[ModelInfo]:
        return [model_info(lm) for _, lm in sorted(self._models.items())]

    def offer(self, key: str, payload: bytes) -> SnapshotStatus:
        """Verify and maybe hold the snapshot in `payload` received on `key`."""
        try:
            message, raw = self._decode(key, payload)  # verifies the signature first
            loaded = load_snapshot(message, raw)  # SnapshotError unless the content hash matches
            char, snap = message.char, loaded.snapshot
            writer = _writer_of(key)
            if loaded.model.writer_ != writer:
                whose = f"writer {writer!r}'s" if writer else "the general"
                raise MessageError("wrong_key", f"{key} carries no model of {whose} {char!r}")
            models: dict = self._models if writer is None else self._writers
            slot = char if writer is None else (char, writer)
            held = models.get(slot)
            if held is not None and held.snapshot.hash == snap.hash:
                return self._status(char, snap.version, snap.hash, "duplicate", writer=writer)
            _warm_up(loaded)
        except (MessageError, SnapshotError) as exc:
            code = exc.code
            return self._status(char_of(key), 0, "", "rejected", code, str(exc), _writer_of(key))
        with self._lock:
            held = models.get(slot)
            if held is not None and _order(held) >= _order(loaded):
                why = f"v{snap.version} is not newer than the held v{held.snapshot.version}"
                return self._status(char, snap.version, snap.hash, "stale", "stale", why, writer)
            most = self.max_chars if writer is None else MAX_WRITER_MODELS
            if held is None and len(models) >= most:
                full = "model cache is full"
                return self._status(
                    char, snap.version, snap.hash, "rejected", "too_many", full, writer
                )
            models[slot] = loaded
        return self._status(char, snap.version, snap.hash, "loaded", writer=writer)

    def _decode(self, key: str, payload: bytes) -> tuple[ModelSnapshot, bytes]:
        if len(payload) > ModelSnapshot.MAX_BYTES:
            raise MessageError("too_large", f"snapshot message of {len(payload)} bytes")
        message = ModelSnapshot.from_json(payload)
        raw = message.payload()
        self.trust.check(raw)  # before the version or any array is looked at
        if char_of(key) != message.char:
            raise MessageError("wrong_key", f"a snapshot of {message.char!r} arrived on {key}")
        return message, raw

    def _status(
        self,
        char: str,
        version: int,
        hash_: str,
        outcome: str,
        code: str = "",
        message: str = "",
        writer: str | None = None,
    ) -> SnapshotStatus:
        held = self.get(char, writer) if char else None
        return SnapshotStatus(
            char=char,
            writer=writer,
            version=version,
            hash=hash_,
            outcome=outcome,
            code=code,
            message=one_line(message),
            held_version=held.snapshot.version if held else 0,
        )


def _order(loaded: LoadedModel) -> tuple[int, float]:
    return loaded.snapshot.version, loaded.snapshot.created


def char_of(key: str) -> str:
    """The character of a `quill/model/<char>[/writer/<id>]` key ("" if it names none)."""
    try:
        return keys.model_key_of(key)[0]
    except keys.KeyExprError:
        return ""


def _writer_of(key: str) -> str | None:
    """The writer id of a writer's model key (None: a general model's key)."""
    try:
        return keys.model_key_of(key)[1]
    except keys.KeyExprError:
        return None


def _warm_up(loaded: LoadedModel) -> None:
    """Draw one letter: a model that decodes but cannot draw is refused (and caches fill)."""
    try:
        synthesize(loaded.model, 1, 0)
    except Exception as exc:
        raise SnapshotError(f"the model of {loaded.snapshot.char!r} cannot draw: {exc}") from exc

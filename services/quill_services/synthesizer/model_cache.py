"""The newest valid snapshot of every character, and what happened to each one offered.

`offer(key, payload)` checks a `ModelSnapshot` (schema, size, key, content hash, that the model
rebuilds and draws) before it replaces anything: a bad snapshot leaves the held model in place.
"Newest" is the highest (version, created); an older or repeated snapshot changes nothing.
"""

from __future__ import annotations

import threading

from quill import keys
from quill.errors import one_line
from quill.messages.base import MessageError
from quill.messages.model import ModelInfo, ModelSnapshot, SnapshotStatus
from quill.model_store import LoadedModel
from quill.snapshot import SnapshotError
from quill.synthesis import synthesize
from quill.wire import load_snapshot, model_info

MAX_CHARS = 4096


class ModelCache:
    """Thread-safe map char -> LoadedModel; `get` is a plain dict read."""

    def __init__(self, max_chars: int = MAX_CHARS) -> None:
        self.max_chars = max_chars
        self._models: dict[str, LoadedModel] = {}
        self._lock = threading.Lock()

    def get(self, char: str) -> LoadedModel | None:
        return self._models.get(char)

    def __len__(self) -> int:
        return len(self._models)

    def chars(self) -> list[str]:
        return sorted(self._models)

    def infos(self) -> list[ModelInfo]:
        return [model_info(lm) for _, lm in sorted(self._models.items())]

    def offer(self, key: str, payload: bytes) -> SnapshotStatus:
        """Verify and maybe hold the snapshot in `payload` received on `key`."""
        try:
            message = self._decode(key, payload)
            loaded = load_snapshot(message)  # SnapshotError unless the content hash matches
            char, snap = message.char, loaded.snapshot
            held = self._models.get(char)
            if held is not None and held.snapshot.hash == snap.hash:
                return self._status(char, snap.version, snap.hash, "duplicate")
            _warm_up(loaded)
        except (MessageError, SnapshotError) as exc:
            code = exc.code if isinstance(exc, MessageError) else "bad_snapshot"
            return self._status(_char_of(key), 0, "", "rejected", code, str(exc))
        with self._lock:
            held = self._models.get(char)
            if held is not None and _order(held) >= _order(loaded):
                why = f"v{snap.version} is not newer than the held v{held.snapshot.version}"
                return self._status(char, snap.version, snap.hash, "stale", "stale", why)
            if held is None and len(self._models) >= self.max_chars:
                return self._status(
                    char, snap.version, snap.hash, "rejected", "too_many", "model cache is full"
                )
            self._models[char] = loaded
        return self._status(char, snap.version, snap.hash, "loaded")

    @staticmethod
    def _decode(key: str, payload: bytes) -> ModelSnapshot:
        if len(payload) > ModelSnapshot.MAX_BYTES:
            raise MessageError("too_large", f"snapshot message of {len(payload)} bytes")
        message = ModelSnapshot.from_json(payload)
        if _char_of(key) != message.char:
            raise MessageError("wrong_key", f"a snapshot of {message.char!r} arrived on {key}")
        return message

    def _status(
        self, char: str, version: int, hash_: str, outcome: str, code: str = "", message: str = ""
    ) -> SnapshotStatus:
        held = self._models.get(char) if char else None
        return SnapshotStatus(
            char=char,
            version=version,
            hash=hash_,
            outcome=outcome,
            code=code,
            message=one_line(message),
            held_version=held.snapshot.version if held else 0,
        )


def _order(loaded: LoadedModel) -> tuple[int, float]:
    return loaded.snapshot.version, loaded.snapshot.created


def _char_of(key: str) -> str:
    try:
        return keys.char_of(key)
    except keys.KeyExprError:
        return ""


def _warm_up(loaded: LoadedModel) -> None:
    """Draw one letter: a model that decodes but cannot draw is refused (and caches fill)."""
    try:
        synthesize(loaded.model, 1, 0)
    except Exception as exc:
        raise SnapshotError(f"the model of {loaded.snapshot.char!r} cannot draw: {exc}") from exc

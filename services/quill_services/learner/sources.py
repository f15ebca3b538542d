"""Authenticated demonstration sources: a demonstration counts only if its source's key signed it.

With `Settings.demo_trusted_keys` (`QUILL_DEMO_TRUSTED_KEYS`), a folder of `SOURCE.pub` files
(`quill keys --name SOURCE`), the learner takes a demonstration only when it carries a valid
Ed25519 signature (quill.messages.demo.DemoSignature) by the key of the source it names; any
other is refused `unauthorized` before anything is counted or stored, so no peer can pass as
the tablet, and the rate limit kept per source (rate_limit.py) is per authenticated source.
A key file is read when its source first sends and again when the file changes (rotation
needs no restart). Without the folder (loopback, tests) the source is what the sender claims.
"""

from __future__ import annotations

import threading
from pathlib import Path

from quill.messages.demo import Demonstration
from quill.signing import SigningKeyError, Verifier, source_key_path

from quill_services.learner.demonstrations import DemoError

__all__ = ["SourceKeys"]


class SourceKeys:
    """The trusted source keys in `folder` (None: every source is taken as claimed)."""

    def __init__(self, folder: Path | None) -> None:
        self.folder = None if folder is None else Path(folder)
        self._verifiers: dict[str, tuple[float, Verifier]] = {}
        self._lock = threading.Lock()

    @property
    def enforced(self) -> bool:
        return self.folder is not None

    def authenticate(self, demo: Demonstration) -> None:
        """Return if `demo` may be taken; DemoError `unauthorized` saying why if not."""
        if self.folder is None:
            return
        if demo.signature is None:
            raise DemoError(
                "unauthorized",
                f"this learner takes only signed demonstrations; sign them with the key of "
                f"source {demo.source!r} (QUILL_DEMO_KEY, made by `quill keys --name "
                f"{demo.source}`)",
            )
        verifier = self._verifier(demo.source)
        if demo.signature.key != verifier.key_id:
            raise DemoError(
                "unauthorized",
                f"signed by key {demo.signature.key}, not by source {demo.source!r}'s key "
                f"{verifier.key_id}",
            )
        if not verifier.verify(demo.signed_bytes(), demo.signature.value):
            raise DemoError(
                "unauthorized", f"the signature does not verify for source {demo.source!r}"
            )

    def _verifier(self, source: str) -> Verifier:
        path = source_key_path(self.folder, source)
        try:
            mtime = path.stat().st_mtime
        except OSError:
            raise DemoError(
                "unauthorized", f"source {source!r} is not trusted by this learner (no {path.name})"
            ) from None
        with self._lock:
            known = self._verifiers.get(source)
            if known is not None and known[0] == mtime:
                return known[1]
        try:
            verifier = Verifier.load(path)
        except SigningKeyError as exc:
            raise DemoError("unauthorized", f"source {source!r}: {exc.message}") from None
        with self._lock:
            self._verifiers[source] = (mtime, verifier)
        return verifier

"""Each writer's own letters and their adapted models ("write in my style", issue 16.3).

A demonstration with `adapt` set is one of its writer's letters (`writer`: a writer id,
quill.keys.writer_segment). It is stored in that writer's store only,
`<model_dir>/writers/<id>/demonstrations/char-0061/<demo_id>.json` (the format of
demonstrations.py), and never enters the general model or another writer's. Each writer's
adapted models are kept in `<model_dir>/writers/<id>/char-0061.snap` (signed snapshots,
holding no letter of the writer: quill.adaptation refits the population's letters mapped by
the writer's style and re-weights leaves and anchors) and published by the learner on
`quill/model/<char>/writer/<id>`; the writer's letters themselves never leave the learner.

`WriterLetters` holds the stores; `writer_samples` the training samples of one writer (the
newest MAX_LETTERS, any characters, tagged with the writer id so quill.adaptation can refuse
anyone else's).
"""

from __future__ import annotations

import re
import threading
from pathlib import Path

from quill import keys
from quill.adaptation import MIN_LETTERS
from quill.messages.demo import Demonstration
from quill.model_store import snapshot_paths
from quill.samples import Sample

from quill_services.learner.demonstrations import Added, DemoStore

__all__ = ["MAX_LETTERS", "MAX_PER_WRITER", "MIN_LETTERS", "WriterLetters", "WRITERS_DIR"]

WRITERS_DIR = "writers"
MAX_LETTERS = 20  # a writer's newest letters their models are adapted to
MAX_PER_WRITER = 512  # letters stored per writer (DemoStore's store_full beyond)
MAX_PER_CHAR = 64


class WriterLetters:
    """The per-writer stores under `root` (`<model_dir>/writers`), one DemoStore each."""

    def __init__(self, root: Path) -> None:
        self.root = Path(root)
        self._stores: dict[str, DemoStore] = {}
        self._lock = threading.Lock()

    def folder(self, writer: str) -> Path:
        """`<root>/<id>`: the writer's letters and snapshots (KeyExprError if not an id)."""
        return self.root / keys.writer_segment(writer)

    def store(self, writer: str) -> DemoStore:
        with self._lock:
            got = self._stores.get(writer)
            if got is None:
                got = self._stores[writer] = DemoStore(
                    self.folder(writer) / "demonstrations",
                    max_per_char=MAX_PER_CHAR,
                    max_total=MAX_PER_WRITER,
                )
                got.load()
            return got

    def load(self) -> dict[str, str]:
        """Index every writer's stored letters; {file: why} for those left out."""
        errors: dict[str, str] = {}
        for writer in self.writers():
            store = self.store(writer)
            errors.update(store.load())
        return errors

    def writers(self) -> list[str]:
        """Writer ids with a folder here (letters or snapshots)."""
        if not self.root.is_dir():
            return []
        return sorted(
            p.name
            for p in self.root.iterdir()
            if p.is_dir() and re.fullmatch(keys.WRITER_ID_PATTERN, p.name)
        )

    def add(self, demo: Demonstration, key: str) -> Added:
        """Store one of the writer's letters (a repeated one is not stored twice)."""
        return self.store(demo.writer).add(demo, key)

    def count(self, writer: str) -> int:
        return self.store(writer).count()

    def samples(self, writer: str) -> list[Sample]:
        """At most MAX_LETTERS of the writer's letters, writer = their id: the newest of every
        character in turn (so each character they wrote is in)."""
        store = self.store(writer)
        newest = {c: store.ids(c)[::-1] for c in store.chars()}
        picked: list[tuple[str, str]] = []
        while len(picked) < MAX_LETTERS and any(newest.values()):
            for c, ids in newest.items():
                if ids and len(picked) < MAX_LETTERS:
                    picked.append((c, ids.pop(0)))
        out = []
        for c, ident in picked:
            (s,) = store.samples(c, [ident])
            out.append(Sample(s.char, writer, "demo", s.strokes, ident))
        return out

    def snapshot_paths(self, writer: str) -> list[Path]:
        return snapshot_paths(self.folder(writer))

    def stale(self, writer: str) -> bool:
        """Whether a letter of `writer` was stored after their models were last saved (or
        they have letters and no models): their adaptation must run (again)."""
        letters = [p.stat().st_mtime for p in self.store(writer).root.glob("char-*/*.json")]
        models = [p.stat().st_mtime for p in self.snapshot_paths(writer)]
        return bool(letters) and (not models or max(letters) > min(models))

"""The learner's store of what a snapshot leaves out: training letters, partitions, every anchor.

A snapshot (quill.model_store) holds only what synthesis draws from; the whole fit of a model
(CharacterModel.get_full_state: the training letters of every stroke count, the partitions,
durations and sizes, every anchor with its members) is kept beside it in
`<model_dir>/.train/char-0061.train`, in the snapshot container (quill.snapshot, layout
letters/2), with the provenance of every training letter (writer and sample id, row by row)
and the hash of the snapshot it belongs to. It is for the learner and for evaluation code that
needs the members (memorization, provenance): never published, never loaded as a snapshot
(`model_store.from_bytes` refuses its layout).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from quill.blas import one_blas_thread
from quill.character_model import LAYOUT, CharacterModel
from quill.preprocessing import Prepared, group_by_stroke_count
from quill.snapshot import SnapshotError, data_fingerprint, decode, encode, write_atomic

__all__ = ["TRAIN_DIR", "SUFFIX", "TrainingSet", "path", "to_bytes", "save", "load"]

TRAIN_DIR = ".train"
SUFFIX = ".train"


@dataclass(frozen=True)
class TrainingSet:
    """One character's full model (members and partitions included), the training letters of
    each stroke count (rows of `model.models_[S].X_`), their provenance [(writer, sample id)]
    in row order, and the hash of the snapshot made from it."""

    model: CharacterModel
    provenance: dict[int, list[tuple[str, str]]]
    snapshot_hash: str

    def members(self, S: int) -> np.ndarray:
        """(n, 200 S) training letters of S strokes."""
        return self.model.models_[S].X_


def path(model_dir: Path, char: str) -> Path:
    """`<model_dir>/.train/char-0061.train`."""
    if not isinstance(char, str) or len(char) != 1:
        raise ValueError(f"a model is of one character; got {char!r}")
    return Path(model_dir) / TRAIN_DIR / f"char-{ord(char):04x}{SUFFIX}"


def to_bytes(
    model: CharacterModel,
    items: Sequence[Prepared],
    version: int,
    params: dict,
    snapshot_hash: str,
) -> bytes:
    """The full fit of `model`, trained on `items`, with their provenance."""
    with one_blas_thread():  # as the fit and the snapshot (quill.model_store.to_bytes)
        state, arrays = model.get_full_state()
    groups = group_by_stroke_count(items)
    state["provenance"] = {
        str(S): [[p.writer, p.sample_id] for p in groups[S]] for S in sorted(model.models_)
    }
    state["snapshot_hash"] = snapshot_hash
    strokes = [p.strokes for p in items]
    return encode(
        model.char_, version, params, data_fingerprint(strokes), model.n_train_, state, arrays
    )


def save(model_dir: Path, char: str, payload: bytes) -> Path:
    target = path(model_dir, char)
    write_atomic(target, payload)
    return target


def load(model_dir: Path, char: str) -> TrainingSet:
    """The stored full model of `char` (refits every leaf: seconds); SnapshotError naming the
    file if it is missing or not a full model."""
    where = path(model_dir, char)
    try:
        snap = decode(where.read_bytes())
    except FileNotFoundError:
        raise SnapshotError(
            f"{where}: no training store for {char!r} (`quill train --out DIR` and the learner "
            "write one beside every snapshot)"
        ) from None
    except SnapshotError as exc:
        raise SnapshotError(f"{where}: {exc}") from None
    if snap.model.get("layout") != LAYOUT:
        raise SnapshotError(f"{where}: not a training store (layout {snap.model.get('layout')!r})")
    try:
        model = CharacterModel.from_state(snap.char, snap.model, snap.arrays)
        provenance = {
            int(S): [(str(w), str(i)) for w, i in rows]
            for S, rows in snap.model.get("provenance", {}).items()
        }
    except (KeyError, ValueError, TypeError, IndexError) as exc:
        raise SnapshotError(f"{where}: inconsistent training store: {exc}") from exc
    return TrainingSet(model, provenance, str(snap.model.get("snapshot_hash", "")))

"""A folder of character snapshots: save, load and list, one file per character.

A snapshot (`char-0061.snap`, quill.snapshot) holds what synthesis draws from and no training
letter. Loading with a `verifier` (quill.signing.Verifier) refuses, with a SignatureError
naming the file, a snapshot not signed by that key; without one, signatures are not checked.
A snapshot of format 1 (`char-0061.json`, JSON holding the training letters) is refused with a
one-line OldSnapshotError naming the file and saying how to retrain it; saving the new
snapshot of that character removes the old file.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from quill.blas import one_blas_thread
from quill.character_model import SERVED_LAYOUT, CharacterModel
from quill.signing import Verifier
from quill.snapshot import (
    OldSnapshotError,
    Snapshot,
    SnapshotError,
    data_fingerprint,
    decode,
    encode,
    write_atomic,
)

__all__ = [
    "SUFFIX",
    "OLD_SUFFIX",
    "snapshot_name",
    "old_snapshot_name",
    "snapshot_paths",
    "LoadedModel",
    "to_bytes",
    "from_bytes",
    "save",
    "load_file",
    "load_dir",
]

SUFFIX = ".snap"
OLD_SUFFIX = ".json"  # format 1 snapshots, refused with a message


def snapshot_name(char: str) -> str:
    """File name for a character, safe on case-insensitive file systems: `char-0061.snap`."""
    if not isinstance(char, str) or len(char) != 1:
        raise ValueError(f"a model is of one character; got {char!r}")
    return f"char-{ord(char):04x}{SUFFIX}"


def old_snapshot_name(char: str) -> str:
    """The format 1 file name of a character: `char-0061.json`."""
    return snapshot_name(char)[: -len(SUFFIX)] + OLD_SUFFIX


def _char_of_name(path: Path) -> str | None:
    try:
        return chr(int(path.stem.removeprefix("char-"), 16))
    except (ValueError, OverflowError):
        return None


def snapshot_paths(model_dir: Path) -> list[Path]:
    """Every snapshot file in the folder, old-format ones (`char-*.json`) included."""
    folder = Path(model_dir)
    return sorted([*folder.glob(f"char-*{SUFFIX}"), *folder.glob(f"char-*{OLD_SUFFIX}")])


@dataclass(frozen=True)
class LoadedModel:
    model: CharacterModel
    snapshot: Snapshot


def to_bytes(
    model: CharacterModel, version: int, params: dict, train_strokes: list[np.ndarray]
) -> bytes:
    """Encode a fitted CharacterModel as a snapshot (see quill.snapshot and
    CharacterModel.get_state: no training letter goes in). BLAS on one thread, as in the
    fit: the state's many small SVDs (one per leaf) run 10-20x slower threaded on a busy
    machine."""
    with one_blas_thread():
        state, arrays = model.get_state()
    return encode(
        model.char_, version, params, data_fingerprint(train_strokes), model.n_train_, state, arrays
    )


def from_bytes(payload: bytes, verifier: Verifier | None = None) -> LoadedModel:
    """Verify (the signature first, with `verifier`) and rebuild; any inconsistency is a
    SnapshotError."""
    snap = decode(payload, verifier)
    if snap.model.get("layout") != SERVED_LAYOUT:
        raise SnapshotError(
            f"holds a model of layout {snap.model.get('layout')!r}, not a served snapshot "
            f"({SERVED_LAYOUT}); retrain it with `quill train ... --out DIR`"
        )
    try:
        model = CharacterModel.from_state(snap.char, snap.model, snap.arrays)
    except (KeyError, ValueError, TypeError, IndexError, AttributeError) as exc:
        raise SnapshotError(f"snapshot of {snap.char!r} has an inconsistent model: {exc}") from exc
    return LoadedModel(model, snap)


def save(model_dir: Path, payload: bytes, char: str) -> Path:
    """Write the snapshot of `char` (atomically) and remove its format 1 file, if any."""
    path = Path(model_dir) / snapshot_name(char)
    write_atomic(path, payload)
    (Path(model_dir) / old_snapshot_name(char)).unlink(missing_ok=True)
    return path


def _retrain_hint(path: Path) -> str:
    char = _char_of_name(path)
    chars = f"--chars {char} " if char and char.isprintable() and not char.isspace() else ""
    return f"retrain it: `quill train {chars}--out {path.parent}`"


def load_file(path: Path, verifier: Verifier | None = None) -> LoadedModel:
    """Load one snapshot file; SnapshotError naming the file if it is not the model its name
    says (`char-0061.snap` must hold 'a'), is of format 1 (OldSnapshotError, saying how to
    retrain) or, with `verifier`, not signed by its key."""
    path = Path(path)
    try:
        lm = from_bytes(path.read_bytes(), verifier)
    except OldSnapshotError:
        raise OldSnapshotError(
            f"{path}: an old-format snapshot (format 1, JSON holding the training letters) "
            f"that this quill no longer reads; {_retrain_hint(path)}"
        ) from None
    except SnapshotError as exc:
        raise SnapshotError(f"{path}: {exc}", code=exc.code) from None
    expected = snapshot_name(lm.snapshot.char)
    if path.name != expected:
        raise SnapshotError(
            f"{path}: holds the model of {lm.snapshot.char!r}, which belongs in {expected}; "
            "rename or retrain it"
        )
    return lm


def load_dir(
    model_dir: Path, verifier: Verifier | None = None
) -> tuple[dict[str, LoadedModel], dict[str, str]]:
    """Every valid snapshot in the folder, and {file: error} for those that are not (an old
    format file whose character has a new snapshot too is passed over)."""
    models, errors = {}, {}
    paths = snapshot_paths(model_dir)
    new = {p.name for p in paths if p.suffix == SUFFIX}
    for path in paths:
        if path.suffix == OLD_SUFFIX and path.with_suffix(SUFFIX).name in new:
            continue
        try:
            lm = load_file(path, verifier)
        except (SnapshotError, OSError) as exc:
            errors[str(path)] = str(exc)
            continue
        models[lm.snapshot.char] = lm
    return models, errors

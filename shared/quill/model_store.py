"""A folder of character snapshots: save, load and list, one file per character.

Loading with a `verifier` (quill.signing.Verifier) refuses, with a SignatureError naming the
file, a snapshot not signed by that key; without one, signatures are not checked.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from quill.character_model import CharacterModel
from quill.signing import Verifier
from quill.snapshot import Snapshot, SnapshotError, data_fingerprint, decode, encode, write_atomic

__all__ = [
    "snapshot_name",
    "LoadedModel",
    "to_bytes",
    "from_bytes",
    "save",
    "load_file",
    "load_dir",
]


def snapshot_name(char: str) -> str:
    """File name for a character, safe on case-insensitive file systems: `char-0061.json`."""
    if not isinstance(char, str) or len(char) != 1:
        raise ValueError(f"a model is of one character; got {char!r}")
    return f"char-{ord(char):04x}.json"


@dataclass(frozen=True)
class LoadedModel:
    model: CharacterModel
    snapshot: Snapshot


def to_bytes(
    model: CharacterModel, version: int, params: dict, train_strokes: list[np.ndarray]
) -> bytes:
    """Encode a fitted CharacterModel as a snapshot (see quill.snapshot)."""
    state, arrays = model.get_state()
    return encode(
        model.char_, version, params, data_fingerprint(train_strokes), model.n_train_, state, arrays
    )


def from_bytes(payload: bytes, verifier: Verifier | None = None) -> LoadedModel:
    """Verify (the signature first, with `verifier`) and rebuild; any inconsistency is a
    SnapshotError."""
    snap = decode(payload, verifier)
    try:
        model = CharacterModel.from_state(snap.char, snap.model, snap.arrays)
    except (KeyError, ValueError, TypeError, IndexError) as exc:
        raise SnapshotError(f"snapshot of {snap.char!r} has an inconsistent model: {exc}") from exc
    return LoadedModel(model, snap)


def save(model_dir: Path, payload: bytes, char: str) -> Path:
    path = Path(model_dir) / snapshot_name(char)
    write_atomic(path, payload)
    return path


def load_file(path: Path, verifier: Verifier | None = None) -> LoadedModel:
    """Load one snapshot file; SnapshotError naming the file if it is not the model its name
    says (`char-0061.json` must hold 'a') or, with `verifier`, not signed by its key."""
    path = Path(path)
    try:
        lm = from_bytes(path.read_bytes(), verifier)
    except SnapshotError as exc:
        raise SnapshotError(f"{path}: {exc}") from None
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
    """Every valid snapshot in the folder, and {file: error} for those that are not."""
    models, errors = {}, {}
    for path in sorted(Path(model_dir).glob("char-*.json")):
        try:
            lm = load_file(path, verifier)
        except (SnapshotError, OSError) as exc:
            errors[str(path)] = str(exc)
            continue
        models[lm.snapshot.char] = lm
    return models, errors

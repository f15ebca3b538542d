"""Model snapshots on `quill/model/<char>`, model listings, and the learner/synthesizer events.

`ModelSnapshot` carries a `quill.snapshot` file (binary: a JSON header and raw arrays, base64
in this JSON message) with its char, version, hash and size; a receiver rebuilds it with
`quill.wire.load_snapshot`, which verifies the content hash before anything is built, and the
sender wraps snapshot bytes with `quill.wire.snapshot_message`.
"""

from __future__ import annotations

import base64
import binascii
from typing import Literal

from pydantic import BaseModel, ConfigDict, Field, field_validator

# Listing keys (request `ModelsQuery`, reply `ModelsReply`); candidates for quill.keys.
from quill.keys import LEARNER_MODELS as LEARNER_MODELS_KEY  # noqa: F401 (re-export)
from quill.keys import SYNTH_MODELS as SYNTH_MODELS_KEY  # noqa: F401 (re-export)
from quill.messages.base import MAX_SNAPSHOT_MESSAGE_BYTES, Message, MessageError
from quill.messages.synth import check_char

__all__ = [
    "MAX_MODELS",
    "HASH_PATTERN",
    "ModelSnapshot",
    "ModelInfo",
    "ModelsQuery",
    "ModelsReply",
    "SnapshotStatus",
    "RetrainReport",
    "AdaptReport",
]

MAX_MODELS = 4096
HASH_PATTERN = r"^[0-9a-f]{64}$"


class ModelSnapshot(Message):
    """One character's model as published by the learner (`snapshot`: the snapshot file,
    base64; quill.snapshot format)."""

    SCHEMA = "quill.ModelSnapshot"
    MAX_BYTES = MAX_SNAPSHOT_MESSAGE_BYTES
    char: str = Field(min_length=1, max_length=1)
    version: int = Field(ge=1)
    hash: str = Field(pattern=HASH_PATTERN)
    n_train: int = Field(ge=0)
    created: float
    snapshot: str = Field(max_length=MAX_SNAPSHOT_MESSAGE_BYTES)

    @field_validator("char")
    @classmethod
    def _char(cls, value: str) -> str:
        return check_char(value)

    def payload(self) -> bytes:
        """The snapshot file's bytes (MessageError `invalid` if `snapshot` is not base64)."""
        try:
            return base64.b64decode(self.snapshot, validate=True)
        except (binascii.Error, ValueError):
            raise MessageError("invalid", "snapshot: not valid base64") from None


class ModelInfo(BaseModel):
    """What one held model is: character, version, content hash, training size."""

    model_config = ConfigDict(extra="forbid")
    char: str = Field(max_length=1)
    version: int
    hash: str = Field(max_length=64)
    n_train: int
    created: float = 0.0
    kinematics: bool = False
    n_demos: int = 0


class ModelsQuery(Message):
    """Ask a service which models it holds (empty payload works too)."""

    SCHEMA = "quill.ModelsQuery"


class ModelsReply(Message):
    """The models a service holds; `pending` are characters being retrained (learner)."""

    SCHEMA = "quill.ModelsReply"
    service: str = Field(max_length=64)
    models: list[ModelInfo] = Field(default_factory=list, max_length=MAX_MODELS)
    pending: list[str] = Field(default_factory=list, max_length=MAX_MODELS)

    def by_char(self) -> dict[str, ModelInfo]:
        return {m.char: m for m in self.models}


class SnapshotStatus(Message):
    """What the synthesizer did with a snapshot it received (event `snapshot_<outcome>`)."""

    SCHEMA = "quill.SnapshotStatus"
    char: str = ""
    version: int = 0
    hash: str = ""
    outcome: Literal["loaded", "duplicate", "stale", "rejected"]
    code: str = ""
    message: str = Field(default="", max_length=4096)
    held_version: int = 0  # the version served for `char` after this offer (0: none)
    writer: str | None = Field(default=None, max_length=64)  # a writer's model (issue 16.3)


class RetrainReport(Message):
    """The learner finished (or failed) retraining one character (event `retrained`)."""

    SCHEMA = "quill.RetrainReport"
    char: str
    ok: bool
    version: int = 0
    hash: str = ""
    n_train: int = 0
    n_demos: int = 0
    seconds: float = 0.0
    message: str = Field(default="", max_length=4096)


class AdaptReport(Message):
    """The learner adapted (or could not adapt) every model to one writer's letters (event
    `adapted`; issue 16.3): the writer by id only, which characters it published on
    `quill/model/<char>/writer/<id>`, how many letters, and the writer's style."""

    SCHEMA = "quill.AdaptReport"
    writer: str = Field(max_length=64)
    ok: bool
    chars: str = Field(default="", max_length=MAX_MODELS)
    n_letters: int = 0
    style_map: list[list[float]] = Field(default_factory=list, max_length=2)
    size: float = 1.0
    seconds: float = 0.0
    message: str = Field(default="", max_length=4096)

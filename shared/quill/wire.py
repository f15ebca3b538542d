"""Conversions between wire messages (`quill.messages`) and model objects.

The messages are the bottom layer: they know shapes, bounds and codes, nothing of the model
library. Whatever turns a message into a model object (a `Deformity`, a rebuilt model) or a
model object into a message lives here, so the arrow points one way only: this module imports
both, the messages import neither this module nor the model code.
"""

from __future__ import annotations

import base64
from typing import TYPE_CHECKING

import numpy as np

from quill.deformities import Deformity, LetterDeformity
from quill.messages.check import IntendedWay, OrderCheckReply
from quill.messages.model import ModelInfo, ModelSnapshot
from quill.messages.synth import DeformSpec
from quill.messages.trajectory import Trajectory
from quill.snapshot import SnapshotError, split

if TYPE_CHECKING:
    from quill.model_store import LoadedModel
    from quill.samples import Sample
    from quill.stroke_order import OrderCheck

__all__ = [
    "deform_spec_of",
    "deformity_of",
    "letter_deformity_of",
    "letter_deform_spec_of",
    "load_snapshot",
    "model_info",
    "snapshot_message",
    "order_check_reply",
    "sample_of",
]


def deformity_of(spec: DeformSpec) -> Deformity:
    """The model's `Deformity` named by a wire `DeformSpec` (already validated)."""
    return Deformity(spec.kind, float(spec.amount), spec.target)


def deform_spec_of(deformity: Deformity) -> DeformSpec:
    """The wire `DeformSpec` of a model `Deformity`."""
    return DeformSpec(kind=deformity.kind, amount=float(deformity.amount), target=deformity.target)


def letter_deformity_of(spec: DeformSpec) -> LetterDeformity:
    """A word's `LetterDeformity` (its letter `index`, None: every letter) from a DeformSpec."""
    return LetterDeformity(deformity_of(spec), spec.index)


def letter_deform_spec_of(d: LetterDeformity) -> DeformSpec:
    """The wire `DeformSpec` (with `index`) of a word's `LetterDeformity`."""
    return deform_spec_of(d.deformity).model_copy(update={"index": d.index})


def load_snapshot(message: ModelSnapshot, payload: bytes | None = None) -> LoadedModel:
    """Verify the content hash and rebuild the model; the header must agree with the document.
    `payload`: the message's snapshot bytes when the caller has decoded them already.

    Raises SnapshotError (hash, document or header wrong), MessageError (not base64).
    """
    # model_store pulls in scikit-learn (seconds); the client imports this module for the
    # deformity conversions above and must not pay for it.
    from quill.model_store import from_bytes

    loaded = from_bytes(message.payload() if payload is None else payload)
    snap = loaded.snapshot
    if (snap.char, snap.version, snap.hash) != (message.char, message.version, message.hash):
        raise SnapshotError(
            f"snapshot header says {message.char!r} v{message.version} {message.hash[:12]}, the "
            f"document is {snap.char!r} v{snap.version} {snap.hash[:12]}"
        )
    return loaded


def snapshot_message(payload: bytes) -> ModelSnapshot:
    """Wrap snapshot bytes (as written by quill.model_store) for the wire: the header fields
    it names, and the file itself (base64). SnapshotError if it is not a snapshot."""
    header, _ = split(payload)
    try:
        return ModelSnapshot(
            char=header["char"],
            version=header["version"],
            hash=header["hash"],
            n_train=header["n_train"],
            created=header["created"],
            snapshot=base64.b64encode(payload).decode(),
        )
    except (KeyError, ValueError) as exc:
        raise SnapshotError(f"snapshot header cannot go on the wire: {exc}") from None


def model_info(loaded: LoadedModel, n_demos: int = 0) -> ModelInfo:
    """What a held model is, for a `ModelsReply` (`n_demos`: its accepted demonstrations)."""
    snap = loaded.snapshot
    return ModelInfo(
        char=snap.char,
        version=snap.version,
        hash=snap.hash,
        n_train=snap.n_train,
        created=snap.created,
        kinematics=bool(loaded.model.kinematics_),
        n_demos=n_demos,
    )


def order_check_reply(check: OrderCheck, model_version: int = 0) -> OrderCheckReply:
    """The wire reply of a stroke-order verdict (quill.stroke_order.OrderCheck)."""
    way = check.intended
    intended = None
    if way is not None and check.intended_start is not None:
        flips = [False] * len(way.order)
        for j, f in zip(way.order, way.reversed, strict=True):
            flips[j] = f
        intended = IntendedWay(
            order=[j + 1 for j in way.order],
            reversed=[j + 1 for j, f in enumerate(flips) if f],
            start=check.intended_start,
            start_label=check.intended_start_label or "",
        )
    return OrderCheckReply(
        char=check.char,
        ok=check.ok,
        n_strokes=check.n_strokes,
        count_ok=check.count_ok,
        usual_counts=check.usual_counts,
        order_ok=check.order_ok,
        direction_ok=check.direction_ok,
        score=min(1.0, max(0.0, check.score)),
        start=check.start,
        start_label=check.start_label,
        intended=intended,
        message=check.message(),
        model_version=model_version,
    )


def sample_of(trajectory: Trajectory, writer: str = "", source: str = "tablet") -> Sample:
    """A letter on the wire (mm, y up, time stamps) as a model `Sample`."""
    from quill.samples import Sample, Stroke

    strokes = tuple(
        Stroke(np.asarray(s.x, float), np.asarray(s.y, float), np.asarray(s.t, float))
        for s in trajectory.strokes
    )
    return Sample(trajectory.char, writer, source, strokes)

"""The tablet gateway's WebSocket messages (`/ws`): what a browser or any client sends and gets.

One JSON object per WebSocket text frame, each with the envelope of quill.messages.base
(`schema`, `schema_version`). A client sends `TabletAsk` (a letter, natural or deformed, that
the arm then writes) and `TabletCorrection` (the child's letter from pointer events, sent to the
learner as a demonstration); the gateway answers with `TabletHello` on connect, then
`TabletLetter`, `TabletInk`/`TabletPen` while the arm writes, `TabletWritten`, `TabletAnswer`,
`TabletModel` (a new model version, to every client) and `TabletError` (a request refused or
failed; `code` is stable, `message` says what to do). Every reply carries the client's
`request_id`. Canvas coordinates are CSS pixels, y down; the gateway turns them into
millimetres (y up) with `mm_per_px`.
"""

from __future__ import annotations

from typing import Literal

from pydantic import BaseModel, ConfigDict, Field, field_validator

from quill.messages.base import Message
from quill.messages.demo import MAX_DEMO_STROKES, NAME_PATTERN
from quill.messages.model import ModelInfo
from quill.messages.synth import (
    DEFORMITY_KINDS,
    MAX_DEFORMITIES,
    MAX_SEED,
    TWO_SIDED_KINDS,
    DeformSpec,
    check_char,
)
from quill.messages.trajectory import MAX_POINTS_PER_STROKE, Trajectory

__all__ = [
    "CLIENT_MESSAGES",
    "SERVER_MESSAGES",
    "POINTER_TYPES",
    "REQUEST_ID_PATTERN",
    "DeformityKind",
    "PointerStroke",
    "TabletAsk",
    "TabletCorrection",
    "TabletHello",
    "TabletLetter",
    "TabletInk",
    "TabletPen",
    "TabletWritten",
    "TabletAnswer",
    "TabletModel",
    "TabletError",
]

REQUEST_ID_PATTERN = r"^[A-Za-z0-9._:-]{1,64}$"
POINTER_TYPES = ("pen", "touch", "mouse", "")


class DeformityKind(BaseModel):
    """One deformity the synthesizer knows, and the range of its amount."""

    model_config = ConfigDict(extra="forbid")
    kind: str
    min: float
    max: float


class PointerStroke(BaseModel):
    """One stroke as the browser saw it: Pointer Events (coalesced ones included), in order.

    `t_ms` are the events' `timeStamp` (ms, any origin), `x_px`/`y_px` canvas CSS pixels
    (y down), `pressure` 0..1 as reported (0.5 for a mouse button held), `pointer_type` the
    event's `pointerType`.
    """

    model_config = ConfigDict(extra="forbid")
    pointer_type: Literal["pen", "touch", "mouse", ""] = ""
    t_ms: list[float] = Field(min_length=2, max_length=MAX_POINTS_PER_STROKE)
    x_px: list[float] = Field(min_length=2, max_length=MAX_POINTS_PER_STROKE)
    y_px: list[float] = Field(min_length=2, max_length=MAX_POINTS_PER_STROKE)
    pressure: list[float] | None = Field(default=None, max_length=MAX_POINTS_PER_STROKE)


class TabletAsk(Message):
    """Client: synthesize `char` (deformed as `deform` says) and have the arm write it."""

    SCHEMA = "quill.tablet.Ask"
    request_id: str = Field(pattern=REQUEST_ID_PATTERN)
    char: str = Field(min_length=1, max_length=1)
    deform: list[DeformSpec] = Field(default_factory=list, max_length=MAX_DEFORMITIES)
    seed: int | None = Field(default=None, ge=0, le=MAX_SEED)
    height_mm: float = Field(default=30.0, ge=5.0, le=100.0)
    write: bool = True  # False: only the letter, the arm stays still

    @field_validator("char")
    @classmethod
    def _char(cls, value: str) -> str:
        return check_char(value)


class TabletCorrection(Message):
    """Client: the child's letter `char`, to be sent to the learner as a demonstration."""

    SCHEMA = "quill.tablet.Correction"
    request_id: str = Field(pattern=REQUEST_ID_PATTERN)
    char: str = Field(min_length=1, max_length=1)
    strokes: list[PointerStroke] = Field(min_length=1, max_length=MAX_DEMO_STROKES)
    mm_per_px: float = Field(gt=0.0, le=10.0)
    canvas_px: tuple[int, int] = (0, 0)  # width, height of the canvas the child wrote on
    writer: str = Field(default="child", pattern=NAME_PATTERN)
    session: str | None = Field(default=None, pattern=NAME_PATTERN)
    device: str = Field(default="", max_length=200)  # e.g. the browser's user agent, shortened
    asked_request_id: str = Field(default="", max_length=64)  # the TabletAsk it corrects

    @field_validator("char")
    @classmethod
    def _char(cls, value: str) -> str:
        return check_char(value)


class TabletHello(Message):
    """Gateway, on connect: what can be asked (characters held, deformities) and its limits."""

    SCHEMA = "quill.tablet.Hello"
    connection: str
    models: list[ModelInfo] = Field(default_factory=list)
    alive: list[str] = Field(default_factory=list)  # services whose liveliness is visible
    deformities: list[DeformityKind] = Field(
        default_factory=lambda: [
            DeformityKind(kind=k, min=-1.0 if k in TWO_SIDED_KINDS else 0.0, max=1.0)
            for k in DEFORMITY_KINDS
        ]
    )
    max_points_per_stroke: int = MAX_POINTS_PER_STROKE
    max_strokes: int = MAX_DEMO_STROKES


class TabletLetter(Message):
    """Gateway: the synthesized letter (paper mm once placed) and the model that drew it."""

    SCHEMA = "quill.tablet.Letter"
    request_id: str
    char: str
    model_version: int
    model_hash: str
    seed: int | None = None
    deform: list[DeformSpec] = Field(default_factory=list)
    trajectory: Trajectory
    origin_mm: tuple[float, float]  # where the letter's lower left goes on the sheet
    height_mm: float
    compute_ms: float = 0.0
    writing: bool  # the arm is asked to write it (TabletInk, TabletPen, TabletWritten follow)


class TabletInk(Message):
    """Gateway: ink the arm laid since the previous chunk of stroke `stroke` (paper mm, s)."""

    SCHEMA = "quill.tablet.Ink"
    request_id: str
    stroke: int = Field(ge=0)
    t: list[float]
    x: list[float]
    y: list[float]


class TabletPen(Message):
    """Gateway: the pen tip (paper mm), its normal force (N) and whether it inks, 100 Hz."""

    SCHEMA = "quill.tablet.Pen"
    request_id: str
    t: float
    x_mm: float
    y_mm: float
    z_mm: float
    force_n: float
    inking: bool


class TabletWritten(Message):
    """Gateway: the arm finished the letter (`ok`), or faulted (`fault`, `fault_detail`)."""

    SCHEMA = "quill.tablet.Written"
    request_id: str
    char: str
    ok: bool
    fault: str | None = None
    fault_detail: str = ""
    ink_points: int = 0
    ink_rms_mm: float | None = None
    force_in_band_share: float | None = None
    duration_s: float = 0.0
    wall_s: float = 0.0


class TabletAnswer(Message):
    """Gateway: the learner's answer to a correction: `accepted`, or refused with `code` and
    `reason`; when accepted, the version served now and whether a retrain (next version) comes."""

    SCHEMA = "quill.tablet.Answer"
    request_id: str
    char: str
    accepted: bool
    status: Literal["accepted", "duplicate", "refused"]
    code: str = ""
    reason: str = ""
    demo_id: str = ""
    n_demos: int = 0
    current_version: int = 0
    retrain_queued: bool = False
    n_points: int = 0


class TabletModel(Message):
    """Gateway, to every client: the learner published a new model of `char` (quill/model/<c>)."""

    SCHEMA = "quill.tablet.Model"
    char: str
    version: int
    hash: str
    n_train: int = 0


class TabletError(Message):
    """Gateway: a request was refused or failed; nothing was changed unless `message` says so."""

    SCHEMA = "quill.tablet.Error"
    request_id: str = ""
    code: str = Field(min_length=1, max_length=64)
    message: str = Field(max_length=4096)


CLIENT_MESSAGES: tuple[type[Message], ...] = (TabletAsk, TabletCorrection)
SERVER_MESSAGES: tuple[type[Message], ...] = (
    TabletHello,
    TabletLetter,
    TabletInk,
    TabletPen,
    TabletWritten,
    TabletAnswer,
    TabletModel,
    TabletError,
)

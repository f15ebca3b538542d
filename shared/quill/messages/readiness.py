"""What the learner will make available, and when: its `LoadPlan` on `quill/learner/plan`.

The learner publishes a new `LoadPlan` whenever a character's state changes (late joiners get
the latest one: the publisher keeps it). Per character: `loading` (its snapshot file is being
read at start), `held` (trained or loaded, published on `quill/model/<char>`), `training` or
`queued`, each on its way with `eta_s`, the learner's estimate of
seconds from `time_ns` until it is published, or `failed`. `complete` is false while the
learner does not know yet which characters it will train (it is still reading its data).
The synthesizer answers a request for a character on its way `loading` with an estimate
(`retry_in_s` of the error reply) instead of `no_model`; `quill up` draws its progress bars
from the plan and the readiness tokens (quill.keys.ready).
"""

from __future__ import annotations

from typing import Literal

from pydantic import BaseModel, ConfigDict, Field, field_validator

from quill.messages.base import Message, MessageError
from quill.messages.model import MAX_MODELS
from quill.messages.synth import check_char

__all__ = ["CHAR_STATES", "CharPlan", "LoadPlan", "ModelLoading"]

CHAR_STATES = ("loading", "held", "training", "queued", "failed")


class CharPlan(BaseModel):
    """One character of the plan: its state and, on its way, the seconds still expected."""

    model_config = ConfigDict(extra="forbid")
    char: str = Field(min_length=1, max_length=1)
    state: Literal["loading", "held", "training", "queued", "failed"]
    eta_s: float | None = Field(default=None, ge=0.0, le=1e6)

    @field_validator("char")
    @classmethod
    def _char(cls, value: str) -> str:
        return check_char(value)


class LoadPlan(Message):
    """The learner's characters and when each will be published (module docstring)."""

    SCHEMA = "quill.LoadPlan"
    service: str = Field(default="learner", max_length=64)
    time_ns: int = 0
    complete: bool = True
    chars: list[CharPlan] = Field(default_factory=list, max_length=MAX_MODELS)

    def by_state(self, state: str) -> list[str]:
        return [c.char for c in self.chars if c.state == state]

    def coming(self) -> dict[str, float | None]:
        """char -> eta_s of every character held, training or queued (held: 0)."""
        return {
            c.char: 0.0 if c.state == "held" else c.eta_s for c in self.chars if c.state != "failed"
        }


class ModelLoading(MessageError):
    """A request for a character whose model is on its way: code `loading`, `retry_in_s` the
    estimate of when it will be served (None: no estimate yet)."""

    code = "loading"

    def __init__(self, char: str, retry_in_s: float | None, why: str) -> None:
        when = "no estimate yet" if retry_in_s is None else f"ask again in about {retry_in_s:.1f} s"
        super().__init__("loading", f"the model of {char!r} is loading ({why}); {when}")
        self.char = char
        self.retry_in_s = None if retry_in_s is None else round(float(retry_in_s), 2)

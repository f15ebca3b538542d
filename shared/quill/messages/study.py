"""The paper's Turing-like study on the wire: the questionnaire a page shows, and its answers.

What a browser receives (`Questionnaire`, `StudySession`) never says which sample is the
robot's: that is in the study's answer key (quill.study), which no endpoint serves. What a
browser sends (`StudyStart`, `StudyAnswer`) and what is stored and published on
`quill/study/response` (`StudyResponse`) are bounded and validated here. A participant is an
opaque id the browser made (no name, no address is ever stored).
"""

from __future__ import annotations

from typing import Literal

from pydantic import BaseModel, ConfigDict, Field, model_validator

from quill.messages.base import Message
from quill.messages.trajectory import StrokeMsg

__all__ = [
    "MAX_ITEMS",
    "OPTIONS_PER_ITEM",
    "PARTICIPANT_PATTERN",
    "SAMPLE_ID_PATTERN",
    "StudyOption",
    "StudyItem",
    "Questionnaire",
    "Demographics",
    "StudyStart",
    "StudySession",
    "StudyAnswer",
    "StudyResponse",
]

MAX_ITEMS = 200
OPTIONS_PER_ITEM = 5
PARTICIPANT_PATTERN = r"^[A-Za-z0-9-]{8,64}$"
SAMPLE_ID_PATTERN = r"^[a-z0-9-]{1,32}$"
MAX_PLAYS = 100_000


class StudyOption(BaseModel):
    """One handwriting sample of an item: an opaque id and its motion (mm, s)."""

    model_config = ConfigDict(extra="forbid")
    sample_id: str = Field(pattern=SAMPLE_ID_PATTERN)
    strokes: list[StrokeMsg] = Field(min_length=1, max_length=64)


class StudyItem(BaseModel):
    """One character of the questionnaire: its five samples, exactly one of them synthesized."""

    model_config = ConfigDict(extra="forbid")
    item_id: str = Field(pattern=SAMPLE_ID_PATTERN)
    char: str = Field(min_length=1, max_length=1)
    options: list[StudyOption] = Field(min_length=2, max_length=OPTIONS_PER_ITEM)


class Questionnaire(Message):
    """The public part of a study (`questionnaire.json`): items in a canonical order."""

    SCHEMA = "quill.study.Questionnaire"
    study_id: str = Field(pattern=SAMPLE_ID_PATTERN)
    created: float
    items: list[StudyItem] = Field(min_length=1, max_length=MAX_ITEMS)

    @model_validator(mode="after")
    def _unique(self) -> Questionnaire:
        ids = [o.sample_id for it in self.items for o in it.options]
        if len(set(ids)) != len(ids):
            raise ValueError("sample ids must be unique across the questionnaire")
        if len({it.item_id for it in self.items}) != len(self.items):
            raise ValueError("item ids must be unique")
        return self


class Demographics(BaseModel):
    """What a participant may tell about themselves; every field is optional."""

    model_config = ConfigDict(extra="forbid")
    age: int | None = Field(default=None, ge=10, le=120)
    gender: Literal["female", "male", "other", "undisclosed"] | None = None
    handedness: Literal["left", "right", "both"] | None = None


class StudyStart(Message):
    """A participant starts (page -> gateway), with optional demographics."""

    SCHEMA = "quill.study.StudyStart"
    participant: str = Field(pattern=PARTICIPANT_PATTERN)
    demographics: Demographics = Field(default_factory=Demographics)
    started_at: float = 0.0  # stamped by the gateway


class StudySession(Message):
    """One participant's view of the study (gateway -> page): items and options in this
    participant's order, and how many are answered (the page resumes at the next one)."""

    SCHEMA = "quill.study.StudySession"
    study_id: str
    participant: str
    started: bool
    answered: int = Field(ge=0)
    items: list[StudyItem]


class StudyAnswer(Message):
    """One answer (page -> gateway): the option picked and a confidence from 1 to 5.

    `options` is the order they were shown in and `plays` how often each was played (same
    order); `elapsed_ms` from the item's display to the answer."""

    SCHEMA = "quill.study.StudyAnswer"
    participant: str = Field(pattern=PARTICIPANT_PATTERN)
    item_id: str = Field(pattern=SAMPLE_ID_PATTERN)
    chosen: str = Field(pattern=SAMPLE_ID_PATTERN)
    confidence: int = Field(ge=1, le=5)
    options: list[str] = Field(min_length=2, max_length=OPTIONS_PER_ITEM)
    plays: list[int] = Field(min_length=2, max_length=OPTIONS_PER_ITEM)
    elapsed_ms: float = Field(ge=0.0, le=1e9)

    @model_validator(mode="after")
    def _consistent(self) -> StudyAnswer:
        if len(self.plays) != len(self.options):
            raise ValueError("plays must have one count per option")
        if any(p < 0 or p > MAX_PLAYS for p in self.plays):
            raise ValueError(f"plays must be counts from 0 to {MAX_PLAYS}")
        if self.chosen not in self.options:
            raise ValueError("chosen must be one of the options shown")
        return self


class StudyResponse(Message):
    """One stored answer (`responses.jsonl`, and `quill/study/response`): the answer, where
    it came in the participant's order, its study and the gateway's time stamp."""

    SCHEMA = "quill.study.StudyResponse"
    study_id: str = Field(pattern=SAMPLE_ID_PATTERN)
    participant: str = Field(pattern=PARTICIPANT_PATTERN)
    position: int = Field(ge=0, lt=MAX_ITEMS)
    item_id: str = Field(pattern=SAMPLE_ID_PATTERN)
    char: str = Field(min_length=1, max_length=1)
    chosen: str = Field(pattern=SAMPLE_ID_PATTERN)
    confidence: int = Field(ge=1, le=5)
    options: list[str] = Field(min_length=2, max_length=OPTIONS_PER_ITEM)
    plays: list[int] = Field(min_length=2, max_length=OPTIONS_PER_ITEM)
    elapsed_ms: float = Field(ge=0.0, le=1e9)
    answered_at: float

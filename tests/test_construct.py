"""`quill.messages.base.construct` (the unvalidated hot-path constructor) builds exactly what
pydantic's `model_construct` builds: the same fields in the same order, fields set, extra,
private attributes, JSON and equality."""

from __future__ import annotations

import pytest
from pydantic import BaseModel, ConfigDict, Field
from quill.messages.base import Message, _build_of, _model_construct, construct
from quill.messages.synth import SynthReply
from quill.messages.synth_binary import LetterShape, SynthReplyHeader
from quill.messages.trajectory import StrokeMsg, Trajectory


def _both(cls, **values):
    fast = construct(cls, **dict(values))
    given, slow_values = set(values), dict(values)
    if issubclass(cls, Message) and "schema" not in slow_values:
        slow_values.setdefault("schema_", cls.SCHEMA)
        slow_values.setdefault("schema_version", cls.SCHEMA_VERSION)
    slow = _model_construct(cls, given, slow_values)
    assert list(fast.__dict__.items()) == list(slow.__dict__.items())
    assert fast.model_fields_set == slow.model_fields_set
    assert fast.__pydantic_private__ == slow.__pydantic_private__
    assert fast.__pydantic_extra__ == slow.__pydantic_extra__
    assert fast.model_dump_json() == slow.model_dump_json() and fast == slow
    return fast


def test_construct_builds_what_model_construct_builds():
    stroke = _both(StrokeMsg, t=[0.0, 1.0], x=[1.0, 2.0], y=[1.0, 3.0], pressure=None, cov=None)
    _both(StrokeMsg, t=[0.0, 1.0], x=[1.0, 2.0], y=[1.0, 3.0])  # defaults filled in
    letter = _both(Trajectory, char="a", strokes=[stroke])
    assert letter._points is None  # the private attribute's default
    _both(Trajectory, strokes=[stroke])
    _both(SynthReply, char="a", model_version=1, model_hash="h", trajectories=[letter])
    _both(SynthReply, char="a", model_version=1, model_hash="h", trajectories=[], seed=3, note="x")
    _both(LetterShape, char="a", points=[2])
    _both(SynthReplyHeader, char="a", model_version=1, model_hash="h", letters=[])
    a, b = (
        construct(SynthReply, char="a", model_version=1, model_hash="h", trajectories=[]),
        (construct(SynthReply, char="a", model_version=1, model_hash="h", trajectories=[])),
    )
    assert a.deform is not b.deform  # default factories give each its own list


def test_construct_leaves_to_pydantic_what_it_does_not_plan():
    class Open(BaseModel):
        model_config = ConfigDict(extra="allow")
        a: int = 0

    class Mutable(BaseModel):
        items: list[int] = Field(default=[1, 2])  # a mutable default is copied

    assert _build_of(Open) is None
    assert construct(Open, a=1).a == 1
    first, second = construct(Mutable), construct(Mutable)
    assert first.items == [1, 2] and first.items is not second.items


@pytest.mark.parametrize("cls", [StrokeMsg, Trajectory, SynthReply, SynthReplyHeader])
def test_every_hot_path_message_has_a_plan(cls):
    assert _build_of(cls) is not None

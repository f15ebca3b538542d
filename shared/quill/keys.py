"""Zenoh key expressions of quill, built and parsed in one place (with validation).

A character becomes one key segment: printable, not whitespace; the characters zenoh reserves
(`/ * $ # ? %`) are percent-encoded, so `char_of(model('/'))` gives back `'/'`.
"""

from __future__ import annotations

import re

from quill.errors import QuillError

__all__ = [
    "ROOT",
    "ALL",
    "SYNTH",
    "CHECK",
    "RECORDER_CONTROL",
    "RECORDER_RECORDING",
    "RECORDER_RECORDING_ALL",
    "recording",
    "FOXGLOVE_TOPICS",
    "SYNTH_MODELS",
    "LEARNER_MODELS",
    "ALIVE_ALL",
    "READY_ALL",
    "LEARNER_PLAN",
    "EVENTS_ALL",
    "CONTROLLER_TOPICS",
    "STUDY_RESPONSE",
    "KeyExprError",
    "char_segment",
    "char_of",
    "model",
    "WRITER_ID_PATTERN",
    "WRITER_MODELS_ALL",
    "writer_segment",
    "writer_model",
    "model_key_of",
    "synth",
    "demo",
    "controller",
    "alive",
    "service_of_alive",
    "ready",
    "ready_of",
    "event",
    "validate",
]

ROOT = "quill"
ALL = f"{ROOT}/**"
SYNTH = f"{ROOT}/synth"
CHECK = f"{ROOT}/check"  # stroke-order checks (quill.messages.check), by the synthesizer
RECORDER_CONTROL = f"{ROOT}/recorder/control"
RECORDER_RECORDING = f"{ROOT}/recorder/recording"  # + /<id>: liveliness while a file is open
RECORDER_RECORDING_ALL = f"{RECORDER_RECORDING}/*"
# Channels only in recordings (never on the bus): Foxglove views derived by the recorder.
FOXGLOVE_TOPICS = {
    "scene": f"{ROOT}/foxglove/scene",  # foxglove.SceneUpdate: sheet, ink, commanded path
    "tf": f"{ROOT}/foxglove/tf",  # foxglove.FrameTransforms: the arm's link frames, paper
    "plot": f"{ROOT}/foxglove/plot",  # quill.PenPlot (JSON): force and stiffness
    "robot": f"{ROOT}/foxglove/robot_description",  # std_msgs/String (JSON): the URDF
}
SYNTH_MODELS = f"{ROOT}/synthesizer/models"
LEARNER_MODELS = f"{ROOT}/learner/models"
ALIVE_ALL = f"{ROOT}/alive/*"
READY_ALL = f"{ROOT}/ready/**"
LEARNER_PLAN = f"{ROOT}/learner/plan"
EVENTS_ALL = f"{ROOT}/events/**"
CONTROLLER_TOPICS = ("write", "cancel", "state", "pen", "ink", "result", "frames", "robot")
STUDY_RESPONSE = f"{ROOT}/study/response"  # each stored answer of the study page

# A writer id (a pseudonym the tutor gives a child, e.g. "child-07"; never a name): the key
# segment of that writer's adapted models, `quill/model/<char>/writer/<id>`.
WRITER_ID_PATTERN = r"^[a-z0-9][a-z0-9_-]{0,63}$"
WRITER_MODELS_ALL = f"{ROOT}/model/*/writer/*"

_RESERVED = "/*$#?%"
_NAME = re.compile(r"^[a-z][a-z0-9_-]{0,63}$")
_MAX_KEY = 1024


class KeyExprError(QuillError, ValueError):
    """A key, character or service name cannot be used; says what is allowed."""

    code = "bad_key"


def char_segment(char: str) -> str:
    """The key segment for one character (validated, reserved characters percent-encoded)."""
    if not isinstance(char, str) or len(char) != 1:
        raise KeyExprError(f"a character must be exactly one symbol, got {char!r}")
    if not char.isprintable() or char.isspace():
        raise KeyExprError(f"character {char!r} is not printable; use a visible symbol")
    return f"%{ord(char):02X}" if char in _RESERVED else char


def char_of(key: str) -> str:
    """The character named by the last segment of `key` (inverse of char_segment)."""
    seg = str(key).rsplit("/", 1)[-1]
    if re.fullmatch(r"%[0-9A-F]{2}", seg) and chr(int(seg[1:], 16)) in _RESERVED:
        return chr(int(seg[1:], 16))
    char_segment(seg)  # validates
    return seg


def _name(kind: str, name: str) -> str:
    if not _NAME.match(name):
        raise KeyExprError(
            f"{kind} name {name!r} is invalid: lower-case letters, digits, '-' or '_', "
            "starting with a letter, at most 64 characters"
        )
    return name


def model(char: str) -> str:
    """Snapshots of one character's model: `quill/model/<char>`."""
    return f"{ROOT}/model/{char_segment(char)}"


def writer_segment(writer: str) -> str:
    """A writer id as a key segment (validated: WRITER_ID_PATTERN, not "unknown")."""
    if not isinstance(writer, str) or not re.fullmatch(WRITER_ID_PATTERN, writer):
        raise KeyExprError(
            f"writer id {writer!r} is invalid: 1-64 lower-case letters, digits, '-' or '_', "
            "starting with a letter or digit (a pseudonym such as child-07, not a name)"
        )
    if writer == "unknown":
        raise KeyExprError("writer id 'unknown' names no writer; give the writer's id")
    return writer


def writer_model(char: str, writer: str) -> str:
    """Snapshots of one character's model adapted to one writer (quill.adaptation), published
    by the learner only: `quill/model/<char>/writer/<id>`."""
    return f"{model(char)}/writer/{writer_segment(writer)}"


def model_key_of(key: str) -> tuple[str, str | None]:
    """(char, writer id or None) of a `quill/model/<char>[/writer/<id>]` key."""
    parts = str(key).split("/")
    if len(parts) == 3 and parts[:2] == [ROOT, "model"]:
        return char_of(parts[2]), None
    if len(parts) == 5 and parts[:2] == [ROOT, "model"] and parts[3] == "writer":
        return char_of(parts[2]), writer_segment(parts[4])
    raise KeyExprError(f"{key!r} is not a model key ({ROOT}/model/<char>[/writer/<id>])")


def synth(char: str | None = None) -> str:
    """Synthesis queries: `quill/synth` or `quill/synth/<char>`."""
    return SYNTH if char is None else f"{SYNTH}/{char_segment(char)}"


def demo(char: str) -> str:
    """Demonstrations of one character: `quill/demo/<char>`."""
    return f"{ROOT}/demo/{char_segment(char)}"


def controller(topic: str) -> str:
    """`quill/controller/{write,cancel,state,pen,ink,result,frames,robot}`."""
    if topic not in CONTROLLER_TOPICS:
        known = ", ".join(CONTROLLER_TOPICS)
        raise KeyExprError(f"controller topic {topic!r} unknown; one of {known}")
    return f"{ROOT}/controller/{topic}"


def recording(recorder_id: str) -> str:
    """Liveliness token of a recorder while it records: `quill/recorder/recording/<id>`."""
    if not re.fullmatch(r"[A-Za-z0-9_-]{1,64}", recorder_id):
        raise KeyExprError(f"recorder id {recorder_id!r}: 1-64 letters, digits, '-' or '_'")
    return f"{RECORDER_RECORDING}/{recorder_id}"


def alive(service: str) -> str:
    """Liveliness token of a service: `quill/alive/<service>`."""
    return f"{ROOT}/alive/{_name('service', service)}"


def service_of_alive(key: str) -> str:
    """The service name of a `quill/alive/<service>` key."""
    prefix = f"{ROOT}/alive/"
    if not str(key).startswith(prefix):
        raise KeyExprError(f"{key!r} is not a liveliness key ({prefix}<service>)")
    return _name("service", str(key)[len(prefix) :])


def ready(service: str, char: str | None = None) -> str:
    """Readiness token: `quill/ready/<service>` once the service can answer what it is for,
    `quill/ready/<service>/<char>` once it can serve that character (the synthesizer)."""
    base = f"{ROOT}/ready/{_name('service', service)}"
    return base if char is None else f"{base}/{char_segment(char)}"


def ready_of(key: str) -> tuple[str, str | None]:
    """(service, char or None) of a readiness key (inverse of `ready`)."""
    prefix = f"{ROOT}/ready/"
    rest = str(key)[len(prefix) :] if str(key).startswith(prefix) else ""
    service, sep, seg = rest.partition("/")
    if not service or "/" in seg or (sep and not seg):
        raise KeyExprError(f"{key!r} is not a readiness key ({prefix}<service>[/<char>])")
    return _name("service", service), (char_of(seg) if sep else None)


def event(service: str, what: str) -> str:
    """Event of a service: `quill/events/<service>/<what>`."""
    return f"{ROOT}/events/{_name('service', service)}/{_name('event', what)}"


def validate(key: str) -> str:
    """Check a concrete key (no wildcards) is well formed and bounded; return it."""
    if not key or len(key) > _MAX_KEY:
        raise KeyExprError(f"key must have 1..{_MAX_KEY} characters, got {len(key)}")
    if any(c in key for c in "*$#?") or key.startswith("/") or key.endswith("/") or "//" in key:
        raise KeyExprError(f"key {key!r} must be concrete: no wildcards, no empty segments")
    return key

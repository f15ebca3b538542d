"""Turn a synthesis query into a `SynthRequest`, or a MessageError whose code says why not.

Two forms:
- `quill/synth` with a JSON `SynthRequest` payload;
- `quill/synth/<char>?count=3&deform=slant:0.5&seed=1` (also `;` between parameters), with
  no payload. Parameters: `count`, `seed`, `deform` (repeatable or comma-separated,
  `KIND:AMOUNT`, `KIND=AMOUNT`, optionally `@TARGET`), `height_mm` (or `height`), `speed`,
  `encoding` (`json` or `binary`), `cov` (`1`/`true` or `0`/`false`), `writer` (a writer
  id: that writer's adapted model).
  Unknown or repeated parameters, bad numbers and out-of-range values are errors.
Codes: `too_large` (payload, parameters, count), `out_of_range` (speed, height_mm outside
the bounds of quill.messages.synth), `bad_json`, `invalid`.
"""

from __future__ import annotations

import math
import re
from urllib.parse import unquote

from pydantic import ValidationError
from quill import keys
from quill.deformities import parse as parse_deformity
from quill.messages.base import MessageError, error_code, errors_text
from quill.messages.synth import MAX_COUNT, DeformSpec, SynthRequest
from quill.wire import deform_spec_of

MAX_REQUEST_BYTES = 64 * 1024
MAX_PARAMETERS_CHARS = 2048
_INT = re.compile(r"^\+?[0-9]{1,19}$")
_ALIASES = {"height": "height_mm"}
_SINGLE = ("count", "seed", "height_mm", "speed", "encoding", "cov", "writer")
_BOOLEANS = {"1": True, "true": True, "yes": True, "0": False, "false": False, "no": False}


def _classify(exc: ValidationError) -> MessageError:
    """One line: the code (quill.messages.base.error_code) and what is wrong."""
    errors = exc.errors()
    code = error_code(exc)
    if code == "bad_json":
        return MessageError("bad_json", f"not a JSON SynthRequest: {errors_text(exc)}")
    if any(e["loc"][:1] == ("count",) and e["type"] == "less_than_equal" for e in errors):
        return MessageError("too_large", f"count is at most {MAX_COUNT} per request")
    return MessageError(code, f"{SynthRequest.SCHEMA}: {errors_text(exc)}")


def from_json(payload: bytes) -> SynthRequest:
    """Decode a JSON SynthRequest (size-checked first)."""
    if len(payload) > MAX_REQUEST_BYTES:
        raise MessageError("too_large", f"{len(payload)} bytes; at most {MAX_REQUEST_BYTES}")
    if not payload.strip():
        raise MessageError(
            "invalid", 'empty request: send a SynthRequest, e.g. {"char": "a", "count": 1}'
        )
    try:
        return SynthRequest.model_validate_json(payload)
    except ValidationError as exc:
        raise _classify(exc) from None
    except ValueError as exc:  # e.g. a JSON number too large for any type
        raise MessageError("bad_json", f"not a JSON SynthRequest: {exc}") from None


def _integer(name: str, text: str) -> int:
    if not _INT.match(text):
        raise MessageError("invalid", f"{name}={text!r} is not a whole number")
    return int(text)


def _number(name: str, text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise MessageError("invalid", f"{name}={text!r} is not a number") from None
    if not math.isfinite(value):
        raise MessageError("invalid", f"{name}={text!r} must be finite")
    return value


def _deformities(text: str) -> list[DeformSpec]:
    out = []
    for item in filter(None, (part.strip() for part in text.split(","))):
        try:
            out.append(deform_spec_of(parse_deformity(item)))
        except ValueError as exc:
            raise MessageError("invalid", f"deform={item!r}: {exc}") from None
    return out


def split_parameters(text: str) -> list[tuple[str, str]]:
    """`a=1&b=2;c=3` -> [(a, 1), (b, 2), (c, 3)], values percent-decoded."""
    pairs = []
    for item in filter(None, re.split(r"[&;]", text)):
        name, sep, value = item.partition("=")
        if not sep:
            raise MessageError("invalid", f"parameter {item!r} has no value; write NAME=VALUE")
        pairs.append((unquote(name).strip().lower(), unquote(value).strip()))
    return pairs


def from_parameters(char: str, text: str) -> SynthRequest:
    """Build the request of `quill/synth/<char>?<text>`."""
    if len(text) > MAX_PARAMETERS_CHARS:
        raise MessageError(
            "too_large", f"{len(text)} characters of parameters; at most {MAX_PARAMETERS_CHARS}"
        )
    fields: dict = {"char": char}
    deform: list[DeformSpec] = []
    for raw_name, value in split_parameters(text):
        name = _ALIASES.get(raw_name, raw_name)
        if name == "deform":
            deform.extend(_deformities(value))
        elif name not in _SINGLE:
            known = ", ".join(("count", "seed", "deform", *_SINGLE[2:]))
            raise MessageError("invalid", f"unknown parameter {raw_name!r}; known: {known}")
        elif name in fields:
            raise MessageError("invalid", f"parameter {name!r} is given twice")
        elif name in ("count", "seed"):
            fields[name] = _integer(name, value)
        elif name in ("encoding", "writer"):
            fields[name] = value.lower() if name == "encoding" else value
        elif name == "cov":
            if value.lower() not in _BOOLEANS:
                raise MessageError("invalid", f"cov={value!r}: give 1/true or 0/false")
            fields[name] = _BOOLEANS[value.lower()]
        else:
            fields[name] = _number(name, value)
    count = fields.get("count", 1)
    if count > MAX_COUNT:
        raise MessageError("too_large", f"count={count}; at most {MAX_COUNT} per request")
    try:
        return SynthRequest(**fields, deform=deform)
    except ValidationError as exc:
        raise _classify(exc) from None


def parse(key: str, parameters: str, payload: bytes) -> SynthRequest:
    """The request of a query on `key` (`quill/synth` or `quill/synth/<char>`)."""
    if key == keys.SYNTH:
        if parameters:
            raise MessageError(
                "invalid",
                f"parameters go with {keys.SYNTH}/<char>?...; {keys.SYNTH} takes a JSON body",
            )
        return from_json(payload)
    prefix = f"{keys.SYNTH}/"
    segment = key[len(prefix) :] if key.startswith(prefix) else ""
    if not segment or "/" in segment or "*" in segment or "$" in segment:
        raise MessageError("invalid", f"ask {keys.SYNTH} or {prefix}<one character>, not {key!r}")
    try:
        char = keys.char_of(key)
    except keys.KeyExprError as exc:
        raise MessageError("invalid", str(exc)) from None
    if payload:
        if parameters:
            raise MessageError("invalid", "send parameters or a JSON body, not both")
        request = from_json(payload)
        if request.char != char:
            raise MessageError("invalid", f"the body asks for {request.char!r}, the key {char!r}")
        return request
    return from_parameters(char, parameters)

"""Envelope common to every message: `schema` (the model's name) and `schema_version`."""

from __future__ import annotations

from dataclasses import dataclass
from functools import cache
from typing import Any, ClassVar, Self, TypeVar

from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator
from pydantic_core import PydanticCustomError

from quill.errors import QuillError

__all__ = [
    "MAX_PAYLOAD_BYTES",
    "MAX_SNAPSHOT_MESSAGE_BYTES",
    "LIMIT_CODES",
    "limit_error",
    "errors_text",
    "error_code",
    "MessageError",
    "Message",
    "construct",
]

MAX_PAYLOAD_BYTES = 8 * 1024 * 1024  # hard cap for a JSON message we decode (see MAX_BYTES)
MAX_SNAPSHOT_MESSAGE_BYTES = 48 * 1024 * 1024  # model snapshots of thousands of demos: ~10 MB


# Limit codes (a request over a documented bound; see each message model for the bound):
#   too_large    more of something than allowed (count, points, list items, bytes)
#   too_long     a letter or a motion lasting longer than allowed (seconds)
#   out_of_range a number outside its documented range (speed, size)
# Validators raise `limit_error(code, message)`; `from_json` replies with that code. A list or
# string over its `max_length` (pydantic's own `too_long`) is `too_large` too.
LIMIT_CODES = ("too_large", "too_long", "out_of_range")
_LIMIT_PREFIX = "quill_limit_"


def limit_error(code: str, message: str) -> PydanticCustomError:
    """A validation error carrying the limit `code` (one of LIMIT_CODES)."""
    assert code in LIMIT_CODES, code
    return PydanticCustomError(_LIMIT_PREFIX + code, message)


def errors_text(exc: ValidationError, limit: int = 8) -> str:
    """One line: `field.path: what is wrong; ...` for the first `limit` problems."""
    parts = []
    for err in exc.errors()[:limit]:
        where = ".".join(str(p) for p in err["loc"]) or "message"
        parts.append(f"{where}: {err['msg']}")
    more = len(exc.errors()) - limit
    return "; ".join(parts) + (f"; and {more} more" if more > 0 else "")


def error_code(exc: ValidationError) -> str:
    """The reply code of a failed validation: a limit code if one was broken, else bad_json
    or invalid."""
    errors = exc.errors()
    if any(e["type"] in ("json_invalid", "recursion_loop") for e in errors):
        return "bad_json"
    for err in errors:
        if err["type"].startswith(_LIMIT_PREFIX):
            return err["type"][len(_LIMIT_PREFIX) :]
    if any(e["type"] == "too_long" for e in errors):
        return "too_large"
    return "invalid"


class MessageError(QuillError, ValueError):
    """A payload is not a valid message; `code` is stable, `str()` says what to fix."""

    code = "invalid"

    def __init__(self, code: str, message: str) -> None:
        super().__init__(message, code=code)


class Message(BaseModel):
    """Base of every wire message. Subclasses set SCHEMA and SCHEMA_VERSION."""

    model_config = ConfigDict(extra="forbid", populate_by_name=True)
    SCHEMA: ClassVar[str] = "quill.Message"
    SCHEMA_VERSION: ClassVar[int] = 1
    MAX_BYTES: ClassVar[int] = MAX_PAYLOAD_BYTES

    schema_: str = Field(default="", alias="schema")
    schema_version: int = 0

    @model_validator(mode="after")
    def _stamp(self) -> Self:
        if not self.schema_:
            self.schema_ = self.SCHEMA
        if not self.schema_version:
            self.schema_version = self.SCHEMA_VERSION
        if self.schema_ != self.SCHEMA:
            raise ValueError(f"schema is {self.schema_!r}, expected {self.SCHEMA!r}")
        if self.schema_version != self.SCHEMA_VERSION:
            raise ValueError(
                f"schema_version {self.schema_version} of {self.SCHEMA} is not supported "
                f"(this build speaks {self.SCHEMA_VERSION})"
            )
        return self

    def to_json(self) -> bytes:
        return self.model_dump_json(by_alias=True).encode()

    def to_dict(self) -> dict[str, Any]:
        return self.model_dump(by_alias=True, mode="json")

    @classmethod
    def from_json(cls, payload: bytes | str) -> Self:
        """Decode and validate; raise MessageError(code, ...): bad_json, invalid or a limit code."""
        if len(payload) > cls.MAX_BYTES:
            raise MessageError("too_large", f"payload of {len(payload)} bytes > {cls.MAX_BYTES}")
        try:
            return cls.model_validate_json(payload)
        except ValidationError as exc:
            raise MessageError(error_code(exc), f"{cls.SCHEMA}: {errors_text(exc)}") from None
        except ValueError as exc:  # e.g. a JSON number too large for any type
            raise MessageError("bad_json", f"{cls.SCHEMA}: {exc}") from None

    @classmethod
    def json_schema(cls) -> dict[str, Any]:
        return cls.model_json_schema(by_alias=True)


B = TypeVar("B", bound=BaseModel)


_IMMUTABLE = (type(None), bool, int, float, str, bytes)


@dataclass(frozen=True)
class _Build:
    """How `construct` builds one class without pydantic's `model_construct`: per field its
    name, alias, default factory and default (`_ASK`: ask the field, a mutable default is
    copied), and the private attributes' defaults (None: the class has none)."""

    fields: tuple[tuple[str, str | None, Any, Any], ...]
    private: dict[str, Any] | None


_ASK = object()
_REQUIRED = object()


@cache
def _build_of(cls: type[BaseModel]) -> _Build | None:
    """The plan of `construct` for `cls`, or None when only `model_construct` can build it
    (validation aliases, extra fields allowed, its own `model_post_init`, private defaults
    that are not plain values)."""
    if cls.model_config.get("extra") == "allow" or getattr(cls, "__pydantic_root_model__", False):
        return None
    fields = []
    for name, field in cls.model_fields.items():
        if field.validation_alias is not None and field.validation_alias != field.alias:
            return None
        if field.default_factory is not None:
            fields.append((name, field.alias, field.default_factory, None))
        elif field.is_required():
            fields.append((name, field.alias, None, _REQUIRED))
        else:
            plain = isinstance(field.default, _IMMUTABLE)
            fields.append((name, field.alias, None, field.default if plain else _ASK))
    private: dict[str, Any] | None = None
    if cls.__pydantic_post_init__ is not None:
        if getattr(cls.model_post_init, "__name__", "") != "init_private_attributes":
            return None
        private = {}
        for name, attr in cls.__private_attributes__.items():
            if attr.default_factory is not None or not isinstance(attr.default, _IMMUTABLE):
                return None
            private[name] = attr.default
    return _Build(tuple(fields), private)


def construct(cls: type[B], **values: Any) -> B:
    """`cls.model_construct(**values)` (no validation: for values made or checked here) with
    every field the values leave out filled in from its default first.

    pydantic's own filling-in of a `default_factory` field inspects the factory's signature
    on every call (`inspect.signature(list)`: ~0.4 ms, more than the synthesis of a letter),
    and `model_construct` itself walks every field's aliases: here a plan made once per class
    (`_build_of`) sets the same `__dict__`, fields set, extra (None) and private attributes
    (their defaults) directly, ~3x faster; the fields set stay those given. A Message gets
    its SCHEMA and SCHEMA_VERSION."""
    given = set(values)
    if issubclass(cls, Message) and "schema" not in values:
        values.setdefault("schema_", cls.SCHEMA)
        values.setdefault("schema_version", cls.SCHEMA_VERSION)
    build = _build_of(cls)
    if build is None:
        return _model_construct(cls, given, values)
    data: dict[str, Any] = {}
    for name, alias, factory, default in build.fields:
        if name in values:
            data[name] = values[name]
        elif alias is not None and alias in values:
            data[name] = values[alias]
        elif factory is not None:
            data[name] = factory()
        elif default is _ASK:
            data[name] = cls.model_fields[name].get_default(call_default_factory=False)
        elif default is not _REQUIRED:
            data[name] = default
    m = cls.__new__(cls)
    object.__setattr__(m, "__dict__", data)
    object.__setattr__(m, "__pydantic_fields_set__", given)
    object.__setattr__(m, "__pydantic_extra__", None)
    object.__setattr__(
        m, "__pydantic_private__", None if build.private is None else {**build.private}
    )
    return m


def _model_construct(cls: type[B], given: set[str], values: dict[str, Any]) -> B:
    """`construct` through pydantic's `model_construct` (defaults filled in first)."""
    for name, field in cls.model_fields.items():
        if name in values or (field.alias is not None and field.alias in values):
            continue
        if field.default_factory is not None:
            values[name] = field.default_factory()  # type: ignore[call-arg]
        elif not field.is_required():
            values[name] = field.get_default(call_default_factory=False)
    return cls.model_construct(given, **values)

"""Envelope common to every message: `schema` (the model's name) and `schema_version`."""

from __future__ import annotations

from typing import Any, ClassVar, Self

from pydantic import BaseModel, ConfigDict, Field, model_validator

MAX_PAYLOAD_BYTES = 8 * 1024 * 1024  # hard cap for a JSON message we decode (see MAX_BYTES)
MAX_SNAPSHOT_MESSAGE_BYTES = 48 * 1024 * 1024  # model snapshots of thousands of demos: ~10 MB


class MessageError(ValueError):
    """A payload is not a valid message; `code` is stable, `str()` says what to fix."""

    def __init__(self, code: str, message: str) -> None:
        self.code = code
        super().__init__(message)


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
        """Decode and validate; raise MessageError('too_large'|'bad_json'|'invalid', ...)."""
        if len(payload) > cls.MAX_BYTES:
            raise MessageError("too_large", f"payload of {len(payload)} bytes > {cls.MAX_BYTES}")
        try:
            return cls.model_validate_json(payload)
        except ValueError as exc:  # pydantic.ValidationError is a ValueError
            text = str(exc)
            code = "bad_json" if "json_invalid" in text or "Invalid JSON" in text else "invalid"
            raise MessageError(code, f"{cls.SCHEMA}: {text}") from None

    @classmethod
    def json_schema(cls) -> dict[str, Any]:
        return cls.model_json_schema(by_alias=True)

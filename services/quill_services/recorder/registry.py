"""Registry of every wire message model: `schema` name -> pydantic class (and its JSON Schema)."""

from __future__ import annotations

import importlib
import json
import logging
import pkgutil
from functools import cache

import quill.messages
from quill.messages.base import Message

log = logging.getLogger("quill.recorder")


def _import_all_messages() -> None:
    """Import every quill.messages module (they import only pydantic and quill's layer 0, so a
    failure here is a broken install and is not hidden)."""
    for module in pkgutil.iter_modules(quill.messages.__path__):
        importlib.import_module(f"quill.messages.{module.name}")


def _subclasses(cls: type[Message]) -> list[type[Message]]:
    out = []
    for sub in cls.__subclasses__():
        out.append(sub)
        out.extend(_subclasses(sub))
    return out


@cache
def message_types() -> dict[str, type[Message]]:
    """Every Message subclass under quill.messages, by its SCHEMA name."""
    _import_all_messages()
    types: dict[str, type[Message]] = {}
    for cls in _subclasses(Message):
        if cls.SCHEMA == Message.SCHEMA:
            continue  # an intermediate base that did not name itself
        if cls.SCHEMA in types and types[cls.SCHEMA] is not cls:
            log.warning(
                "schema %s is defined twice (%s, %s); keeping the first",
                cls.SCHEMA,
                types[cls.SCHEMA].__qualname__,
                cls.__qualname__,
            )
            continue
        types[cls.SCHEMA] = cls
    return types


@cache
def schema_bytes(name: str) -> bytes:
    """The JSON Schema (UTF-8 JSON) of the model registered as `name`."""
    return json.dumps(message_types()[name].json_schema(), sort_keys=True).encode()

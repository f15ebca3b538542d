"""Every wire message by schema name and its JSON Schema; the Zenoh keys; an AsyncAPI document.

For clients that are not Python: `quill schema --out DIR` writes `<schema>.json` for every
message model (`message_types`), `zenoh-keys.json` (`ZENOH_CHANNELS`: each key expression,
what is done on it and with which messages) and `asyncapi.json` (AsyncAPI 3.0: the tablet
gateway's WebSocket channel `/ws` and the Zenoh keys, payloads referring to the schema files).
"""

from __future__ import annotations

import importlib
import pkgutil
from dataclasses import dataclass
from functools import cache
from typing import Any

import quill.messages
from quill import keys
from quill.messages.base import Message

__all__ = [
    "ZenohChannel",
    "ZENOH_CHANNELS",
    "WS_PATH",
    "message_types",
    "json_schemas",
    "zenoh_keys",
    "asyncapi",
]

WS_PATH = "/ws"


def _subclasses(cls: type[Message]) -> list[type[Message]]:
    out = []
    for sub in cls.__subclasses__():
        out.append(sub)
        out.extend(_subclasses(sub))
    return out


@cache
def message_types() -> dict[str, type[Message]]:
    """Every Message subclass of the quill.messages modules, by its SCHEMA name (sorted)."""
    for module in pkgutil.iter_modules(quill.messages.__path__):
        importlib.import_module(f"quill.messages.{module.name}")
    found: dict[str, type[Message]] = {}
    for cls in _subclasses(Message):
        if cls.SCHEMA != Message.SCHEMA and cls.__module__.startswith("quill.messages."):
            found.setdefault(cls.SCHEMA, cls)
    return dict(sorted(found.items()))


def json_schemas() -> dict[str, dict[str, Any]]:
    """`schema name -> JSON Schema` (draft 2020-12, as pydantic writes it, with `$id`)."""
    out = {}
    for name, cls in message_types().items():
        schema = cls.json_schema()
        schema["$schema"] = "https://json-schema.org/draft/2020-12/schema"
        schema["$id"] = f"{name}.json"
        out[name] = schema
    return out


@dataclass(frozen=True)
class ZenohChannel:
    """One key expression: `op` (put: published; query: request with `payload`, answered
    with one of `replies`), and what it is for."""

    key: str
    op: str
    payload: tuple[str, ...]
    replies: tuple[str, ...]
    doc: str


_ERR = "quill.ErrorReply"
ZENOH_CHANNELS: tuple[ZenohChannel, ...] = (
    ZenohChannel(
        keys.SYNTH,
        "query",
        ("quill.SynthRequest",),
        ("quill.SynthReply", _ERR),
        "synthesize letters (JSON request)",
    ),
    ZenohChannel(
        keys.SYNTH + "/{char}",
        "query",
        (),
        ("quill.SynthReply", _ERR),
        "synthesize by selector: ?count=&seed=&deform=kind:amount,...&height_mm=&speed=",
    ),
    ZenohChannel(
        keys.SYNTH_MODELS,
        "query",
        ("quill.ModelsQuery",),
        ("quill.ModelsReply",),
        "models the synthesizer holds",
    ),
    ZenohChannel(
        keys.LEARNER_MODELS,
        "query",
        ("quill.ModelsQuery",),
        ("quill.ModelsReply",),
        "models the learner holds, demonstration counts, pending retrains",
    ),
    ZenohChannel(
        f"{keys.ROOT}/model/{{char}}",
        "put",
        ("quill.ModelSnapshot",),
        (),
        "a new signed model snapshot of one character (history kept for late joiners)",
    ),
    ZenohChannel(
        f"{keys.ROOT}/demo/{{char}}",
        "query",
        ("quill.Demonstration",),
        ("quill.DemoAck", _ERR),
        "teach one demonstration (a put works too; its answer is only an event)",
    ),
    ZenohChannel(
        keys.controller("write"),
        "query",
        ("quill.controller.WriteRequest",),
        ("quill.controller.WriteResult", _ERR),
        "have the arm write a trajectory (a put works too)",
    ),
    ZenohChannel(
        keys.controller("state"),
        "put",
        ("quill.controller.JointState",),
        (),
        "arm joints, 100 Hz while writing",
    ),
    ZenohChannel(
        keys.controller("pen"),
        "put",
        ("quill.controller.PenState",),
        (),
        "pen tip and force, 100 Hz",
    ),
    ZenohChannel(
        keys.controller("ink"), "put", ("quill.controller.Ink",), (), "new ink on the sheet"
    ),
    ZenohChannel(
        keys.controller("result"),
        "put",
        ("quill.controller.WriteResult",),
        (),
        "after every write",
    ),
    ZenohChannel(
        keys.RECORDER_CONTROL,
        "query",
        ("quill.RecorderControl",),
        ("quill.RecorderStatus", _ERR),
        "start, stop, rotate a recording or ask its status",
    ),
    ZenohChannel(
        f"{keys.ROOT}/alive/{{service}}",
        "liveliness",
        (),
        (),
        "a service is ready while its liveliness token is visible",
    ),
    ZenohChannel(
        f"{keys.ROOT}/events/{{service}}/{{what}}",
        "put",
        (
            "quill.Event",
            "quill.ServiceStatus",
            "quill.ServiceFault",
            "quill.RetrainReport",
            "quill.SnapshotStatus",
            "quill.DemoAck",
            "quill.DemoRejected",
            "quill.ModelsReply",
            "quill.ErrorReply",
        ),
        (),
        "what services did: one Event per handled request, and their own reports",
    ),
)


def zenoh_keys() -> list[dict[str, Any]]:
    """ZENOH_CHANNELS as JSON-able rows."""
    return [
        {"key": c.key, "op": c.op, "payload": list(c.payload), "replies": list(c.replies)}
        | {"doc": c.doc}
        for c in ZENOH_CHANNELS
    ]


def _ref(name: str) -> dict[str, str]:
    return {"$ref": f"#/components/messages/{_msg_id(name)}"}


def _msg_id(name: str) -> str:
    return name.replace(".", "_")


def asyncapi(version: str = "0") -> dict[str, Any]:
    """An AsyncAPI 3.0 document: the gateway's WebSocket channel and the Zenoh keys."""
    from quill.messages.tablet import CLIENT_MESSAGES, SERVER_MESSAGES

    types = message_types()
    messages = {
        _msg_id(name): {
            "name": name,
            "title": name,
            "summary": (cls.__doc__ or "").strip().split("\n")[0],
            "contentType": "application/json",
            "payload": {"$ref": f"{name}.json"},
        }
        for name, cls in types.items()
    }
    client = [m.SCHEMA for m in CLIENT_MESSAGES]
    server = [m.SCHEMA for m in SERVER_MESSAGES]
    channels: dict[str, Any] = {
        "tablet": {
            "address": WS_PATH,
            "description": "the tablet gateway's WebSocket (one JSON message per text frame; "
            "`?token=` when the gateway requires one)",
            "messages": {_msg_id(n): _ref(n) for n in client + server},
            "bindings": {"ws": {"bindingVersion": "0.1.0"}},
        }
    }
    operations: dict[str, Any] = {
        "tabletSend": {
            "action": "send",
            "channel": {"$ref": "#/channels/tablet"},
            "messages": [{"$ref": f"#/channels/tablet/messages/{_msg_id(n)}"} for n in client],
        },
        "tabletReceive": {
            "action": "receive",
            "channel": {"$ref": "#/channels/tablet"},
            "messages": [{"$ref": f"#/channels/tablet/messages/{_msg_id(n)}"} for n in server],
        },
    }
    for i, ch in enumerate(ZENOH_CHANNELS):
        cid = f"zenoh_{i:02d}_" + ch.key.replace("/", "_").replace("{", "").replace("}", "")
        names = [n for n in (*ch.payload, *ch.replies) if n in types]
        channels[cid] = {
            "address": ch.key,
            "description": f"zenoh {ch.op}: {ch.doc}",
            "messages": {_msg_id(n): _ref(n) for n in names},
        }
        op: dict[str, Any] = {
            "action": "send",
            "channel": {"$ref": f"#/channels/{cid}"},
            "messages": [
                {"$ref": f"#/channels/{cid}/messages/{_msg_id(n)}"}
                for n in ch.payload
                if n in types
            ],
        }
        if ch.op == "query" and ch.replies:
            op["reply"] = {
                "channel": {"$ref": f"#/channels/{cid}"},
                "messages": [
                    {"$ref": f"#/channels/{cid}/messages/{_msg_id(n)}"} for n in ch.replies
                ],
            }
        operations[cid] = op
    return {
        "asyncapi": "3.0.0",
        "info": {
            "title": "quill",
            "version": version,
            "description": "quill's messages: the tablet gateway's WebSocket and the Zenoh keys. "
            "Every payload is JSON with `schema` and `schema_version`.",
        },
        "servers": {
            "tablet": {"host": "127.0.0.1:8470", "protocol": "ws"},
            "zenoh": {"host": "127.0.0.1:7470", "protocol": "zenoh"},
        },
        "channels": channels,
        "operations": operations,
        "components": {"messages": messages},
    }

"""Any-language clients: `quill schema` files, a Node.js client on `/ws`, the bind rule."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
from jsonschema import Draft202012Validator
from referencing import Registry, Resource

ROOT = Path(__file__).resolve().parents[2]
NODE_DIR = ROOT / "tests" / "node"


@pytest.fixture(scope="module")
def schema_dir(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("schema")
    proc = subprocess.run(
        [sys.executable, "-m", "quill.cli", "schema", "--out", str(out)],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert proc.returncode == 0, proc.stderr
    return out


def _validator(schema_dir: Path, name: str) -> Draft202012Validator:
    schema = json.loads((schema_dir / f"{name}.json").read_text())
    Draft202012Validator.check_schema(schema)
    return Draft202012Validator(
        schema, registry=Registry().with_resource(schema["$id"], Resource.from_contents(schema))
    )


def test_schema_writes_every_message_the_zenoh_keys_and_asyncapi(schema_dir):
    from quill.messages.catalog import message_types

    names = {p.stem for p in schema_dir.glob("quill.*.json")}
    assert names == set(message_types())
    assert {"quill.tablet.Ask", "quill.tablet.Correction", "quill.SynthRequest"} <= names
    api = json.loads((schema_dir / "asyncapi.json").read_text())
    assert api["asyncapi"] == "3.0.0" and api["channels"]["tablet"]["address"] == "/ws"
    sent = [m["$ref"].rsplit("/", 1)[-1] for m in api["operations"]["tabletSend"]["messages"]]
    assert sent == ["quill_tablet_Ask", "quill_tablet_Correction"]
    for msg in api["components"]["messages"].values():  # every payload file exists
        assert (schema_dir / msg["payload"]["$ref"]).is_file()
    zkeys = {k["key"]: k for k in json.loads((schema_dir / "zenoh-keys.json").read_text())["keys"]}
    assert zkeys["quill/synth"]["payload"] == ["quill.SynthRequest"]
    assert zkeys["quill/demo/{char}"]["replies"] == ["quill.DemoAck", "quill.ErrorReply"]
    # a schema refuses what the gateway refuses
    ask = _validator(schema_dir, "quill.tablet.Ask")
    assert ask.is_valid({"schema": "quill.tablet.Ask", "request_id": "x1", "char": "a"})
    assert not ask.is_valid({"schema": "quill.tablet.Ask", "request_id": "x1", "char": "ab"})


def _node_ready() -> bool:
    if shutil.which("node") is None:
        pytest.skip("node is not installed (apt-get install -y nodejs npm)")
    if not (NODE_DIR / "node_modules" / "ws").is_dir():
        proc = subprocess.run(
            ["npm", "ci", "--no-audit", "--no-fund"],
            cwd=NODE_DIR,
            capture_output=True,
            text=True,
            timeout=180,
        )
        assert proc.returncode == 0, proc.stderr[-2000:]
    return True


def test_a_node_client_asks_and_corrects_with_replies_valid_by_the_schemas(stack, schema_dir):
    _node_ready()
    with stack.client() as client:
        before = client.learner_models().by_char()["b"].n_demos
    url = stack.url.replace("http://", "ws://") + "/ws"
    proc = subprocess.run(
        ["node", "client.mjs", url, "b"],
        cwd=NODE_DIR,
        capture_output=True,
        text=True,
        timeout=90,
    )
    assert proc.returncode == 0, proc.stderr
    replies = [json.loads(line) for line in proc.stdout.splitlines()]
    kinds = [r["schema"] for r in replies if r["schema"] != "quill.tablet.Model"]
    assert kinds == ["quill.tablet.Hello", "quill.tablet.Letter", "quill.tablet.Answer"], kinds
    for reply in replies:
        errors = list(_validator(schema_dir, reply["schema"]).iter_errors(reply))
        assert not errors, (reply["schema"], errors[:3])
    letter, answer = replies[1], replies[-1]
    assert letter["deform"] == [{"kind": "slant", "amount": 0.4, "target": None, "index": None}]
    assert answer["accepted"] and answer["request_id"] == "node-fix-1", answer
    with stack.client() as client:
        assert client.learner_models().by_char()["b"].n_demos == before + 1


def test_the_gateway_refuses_a_non_loopback_bind_without_tls_and_a_token(capsys):
    from quill_services.tablet.__main__ import main

    assert main(["--host", "0.0.0.0", "--token", "t0k"]) == 2  # before binding anything
    assert capsys.readouterr().err.strip().splitlines() == [
        "tablet: refusing to listen on 0.0.0.0 without TLS (--cert/--key); "
        "only loopback may go without them"
    ]

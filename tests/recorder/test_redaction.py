"""Secrets never reach a recording (issue 14, defect 5): redaction by key pattern."""

from __future__ import annotations

import json
from pathlib import Path

from quill.config import REDACTED, is_secret_name, load_settings, redact
from quill_services.recorder.bench import probe_payload
from quill_services.recorder.catalog import recording_info
from quill_services.recorder.recorder import Recorder

SECRET = "hunter2-do-not-record"
PEM = "-----BEGIN EC PRIVATE KEY-----\nMHcCAQEEIB\n-----END EC PRIVATE KEY-----"


def test_redact_by_key_pattern():
    for name in (
        "password",
        "transport/auth/usrpwd/password",
        "transport/link/tls/listen_private_key",
        "tls_key",
        "api_token",
        "Client.Secret",
    ):
        assert is_secret_name(name), name
    for name in ("user", "transport/link/tls/root_ca_certificate", "mode", "connect"):
        assert not is_secret_name(name), name
    doc = {"a": [{"db_password": SECRET}], "note": PEM, "empty_key": None, "n": 3}
    assert redact(doc) == {
        "a": [{"db_password": REDACTED}],
        "note": REDACTED,
        "empty_key": None,
        "n": 3,
    }


def test_a_raw_zenoh_password_never_reaches_a_recording(tmp_path):
    settings = load_settings(
        {},
        recordings_dir=tmp_path,
        recorder={"flush_s": 0.2},
        user="writer",
        password=SECRET + "-field",
        zenoh={
            "transport/auth/usrpwd/user": "writer",
            "transport/auth/usrpwd/password": SECRET,
            "transport/link/tls/listen_private_key": "/etc/quill/" + SECRET + ".pem",
        },
    )
    rec = Recorder(settings, info={"host": "test", "service_secret": SECRET})
    try:
        status = rec.start("redaction")
        for i in range(5):
            rec.offer("quill/bench/probe", probe_payload(i, i), 1_000 + i)
        rec.stop()
    finally:
        rec.close()
    path = tmp_path / Path(status.path).name
    raw = path.read_bytes()
    assert SECRET.encode() not in raw
    session = recording_info(path).metadata["quill.session"]
    config = json.loads(session["config"])
    assert config["zenoh"]["transport/auth/usrpwd/password"] == REDACTED
    assert config["password"] == REDACTED and config["user"] == "writer"
    assert session["service_secret"] == REDACTED

"""Snapshot signing (issue 14, item 1): keys, signatures, and files on disk that do not verify."""

from __future__ import annotations

import json
import stat
import subprocess
import sys

import pytest
from quill import model_store
from quill.character_model import CharacterModel
from quill.config import load_settings
from quill.ensemble import EnsembleIOC
from quill.preprocessing import prepare_all
from quill.signing import (
    PRIVATE_NAME,
    PUBLIC_NAME,
    Signer,
    SigningKeyError,
    Verifier,
    generate,
    keygen,
    load_private_key,
)
from quill.snapshot import SignatureError, SnapshotError, decode, join, seal, sign, split, verify


@pytest.fixture(scope="module")
def payload(uji_v1):
    items, _ = prepare_all([s for s in uji_v1.samples if s.char == "a"])
    model = CharacterModel(EnsembleIOC(n_estimators=4)).fit(items)
    return model_store.to_bytes(model, 1, {}, [p.strokes for p in items])


def test_keygen_writes_a_private_key_only_its_owner_reads(tmp_path):
    private, public = keygen(tmp_path / "keys")
    assert stat.S_IMODE(private.stat().st_mode) == 0o600
    assert private.name == PRIVATE_NAME and public.name == PUBLIC_NAME
    signer, verifier = Signer.load(private), Verifier.load(public)
    assert signer.key_id == verifier.key_id and len(verifier.key_id) == 16
    assert verifier.verify(b"data", signer.sign(b"data"))
    assert not verifier.verify(b"other", signer.sign(b"data"))
    assert not verifier.verify(b"data", "not base64!")
    with pytest.raises(SigningKeyError, match="exists"):
        keygen(tmp_path / "keys")
    keygen(tmp_path / "keys", force=True)
    assert Verifier.load(public).key_id != verifier.key_id


def test_key_files_that_are_not_keys_are_one_line_errors(tmp_path):
    with pytest.raises(SigningKeyError, match="does not exist"):
        load_private_key(tmp_path / "none.key")
    junk = tmp_path / "junk.key"
    junk.write_bytes(b"\x00\x01 not a key")
    with pytest.raises(SigningKeyError, match="not an unencrypted PEM key"):
        load_private_key(junk)
    with pytest.raises(SigningKeyError, match="not a PEM public key"):
        Verifier.load(junk)


def _keys(*args):
    return subprocess.run(
        [sys.executable, "-m", "quill.cli", "keys", *map(str, args)],
        capture_output=True,
        text=True,
        timeout=60,
    )


def test_keygen_command(tmp_path):
    out = _keys("--out", tmp_path)
    assert out.returncode == 0, out.stderr
    assert (tmp_path / PRIVATE_NAME).exists() and "learner.pub" in out.stdout
    again = _keys("--out", tmp_path)
    assert again.returncode == 1 and "Traceback" not in again.stderr
    assert again.stderr.count("\n") == 1 and "exists" in again.stderr
    tablet = _keys("--out", tmp_path, "--name", "tablet")
    assert tablet.returncode == 0 and "QUILL_DEMO_TRUSTED_KEYS" in tablet.stdout
    assert (tmp_path / "tablet.key").stat().st_mode & 0o777 == 0o600
    Verifier.load(tmp_path / "tablet.pub")
    bad = _keys("--out", tmp_path, "--name", "../etc")
    assert bad.returncode != 0 and "--name" in bad.stderr and "Traceback" not in bad.stderr


def test_signed_snapshots_verify_and_nothing_else_does(payload):
    """The hash has no key: anyone recomputes it. The signature is what a synthesizer checks."""
    signer, other = Signer(generate()), Signer(generate())
    signed = sign(payload, signer)
    assert decode(signed, signer.verifier()).signed_by == signer.key_id
    assert decode(signed).hash == decode(payload).hash  # the signature is outside the hash
    with pytest.raises(SignatureError, match="not signed"):
        decode(payload, signer.verifier())
    with pytest.raises(SignatureError, match="does not verify"):
        decode(sign(payload, other), signer.verifier())
    header, body = split(signed)  # a field changed and the hash recomputed: the signature fails
    rehashed, _ = split(seal({**header, "version": 999}, body))
    forged = join({**rehashed, "signature": header["signature"]}, body)
    with pytest.raises(SignatureError):
        verify(forged, signer.verifier())
    decode(forged)  # ... while the content hash alone is satisfied
    changed = bytearray(signed)
    changed[-3] ^= 0x01  # one bit of the arrays: the signature covers them too
    with pytest.raises(SignatureError, match="does not verify"):
        verify(bytes(changed), signer.verifier())
    with pytest.raises(SignatureError):
        verify(b"[1, 2]", signer.verifier())


def test_a_file_whose_signature_fails_is_not_loaded(tmp_path, payload):
    signer = Signer(generate())
    good = model_store.save(tmp_path, sign(payload, signer), "a")
    assert model_store.load_file(good, signer.verifier()).snapshot.char == "a"
    forged = tmp_path / model_store.snapshot_name("a")
    forged.write_bytes(sign(payload, Signer(generate())))
    with pytest.raises(SnapshotError, match=f"{forged}.*does not verify"):
        model_store.load_file(forged, signer.verifier())
    models, errors = model_store.load_dir(tmp_path, signer.verifier())
    assert not models and list(errors) == [str(forged)]
    wrong_name = tmp_path / model_store.snapshot_name("b")  # 'a' in the file of 'b'
    wrong_name.write_bytes(sign(payload, signer))
    with pytest.raises(SnapshotError, match="holds the model of 'a'"):
        model_store.load_file(wrong_name, signer.verifier())


def test_key_settings_come_from_the_environment_and_are_redacted(tmp_path):
    settings = load_settings(
        {
            "QUILL_SNAPSHOT_KEY": str(tmp_path / "l.key"),
            "QUILL_SNAPSHOT_TRUSTED_KEY": str(tmp_path / "l.pub"),
            "QUILL_INSECURE_SNAPSHOTS": "1",
            "QUILL_DEMO_RATE": "0.5",
            "QUILL_DEMO_BURST": "4",
        }
    )
    assert settings.snapshot_key == tmp_path / "l.key" and settings.insecure_snapshots
    assert settings.demo_rate_per_s == 0.5 and settings.demo_burst == 4
    dumped = json.dumps(settings.redacted())
    assert "l.key" not in dumped and "l.pub" not in dumped
    pem = Signer(generate()).private.private_bytes  # a PEM value anywhere is redacted too
    from cryptography.hazmat.primitives import serialization

    text = pem(
        serialization.Encoding.PEM,
        serialization.PrivateFormat.PKCS8,
        serialization.NoEncryption(),
    ).decode()
    from quill.config import redact

    assert "PRIVATE KEY" not in json.dumps(redact({"note": text}))

import json

import numpy as np
import pytest
from quill import model_store
from quill.character_model import CharacterModel
from quill.ensemble import EnsembleIOC
from quill.preprocessing import prepare_all
from quill.snapshot import SnapshotError, decode


@pytest.fixture(scope="module")
def model_A(uji_v1):
    items, _ = prepare_all([s for s in uji_v1.samples if s.char == "A"])
    return CharacterModel(EnsembleIOC(n_estimators=10)).fit(items), items


@pytest.mark.parametrize("estimator", ["ensemble", "single", "gmm"])
def test_round_trip_rebuilds_the_same_model(uji_v1, estimator):
    items, _ = prepare_all([s for s in uji_v1.samples if s.char == "e"])
    m = CharacterModel.from_params(
        {"estimator": estimator, "n_estimators": 8, "max_components": 2}
    ).fit(items)
    payload = model_store.to_bytes(m, 3, {"estimator": estimator}, [p.strokes for p in items])
    back = model_store.from_bytes(payload)
    assert back.snapshot.version == 3 and back.snapshot.char == "e"
    np.testing.assert_allclose(back.model.score_samples(items), m.score_samples(items))
    a, b = m.sample(2, 7), back.model.sample(2, 7)
    np.testing.assert_allclose(a[0].strokes[0], b[0].strokes[0])


def test_tampered_truncated_and_foreign_snapshots_are_rejected(model_A):
    m, items = model_A
    payload = model_store.to_bytes(m, 1, {}, [p.strokes for p in items])
    doc = json.loads(payload)
    doc["n_train"] += 1
    with pytest.raises(SnapshotError, match="hash mismatch"):
        decode(json.dumps(doc))
    with pytest.raises(SnapshotError, match="not valid JSON"):
        decode(payload[: len(payload) // 2])
    doc = json.loads(payload)
    doc["format_version"] = 99
    with pytest.raises(SnapshotError, match="format_version 99"):
        decode(json.dumps(doc))
    with pytest.raises(SnapshotError, match="not a quill snapshot"):
        decode(b'{"format": "pickle"}')


def test_consistent_hash_but_bad_arrays_are_rejected(model_A):
    import hashlib

    from quill.snapshot import canonical

    m, items = model_A
    doc = json.loads(model_store.to_bytes(m, 1, {}, [p.strokes for p in items]))
    doc.pop("hash")
    doc["arrays"]["stroke_counts"]["shape"] = [7]  # lies about its size
    doc["hash"] = hashlib.sha256(canonical(doc)).hexdigest()
    with pytest.raises(SnapshotError, match="do not fit shape"):
        decode(canonical(doc))


def test_load_dir_keeps_good_and_reports_bad(tmp_path, model_A):
    m, items = model_A
    good = model_store.save(
        tmp_path, model_store.to_bytes(m, 1, {}, [p.strokes for p in items]), "A"
    )
    bad = tmp_path / model_store.snapshot_name("B")
    bad.write_bytes(good.read_bytes()[:-100])
    models, errors = model_store.load_dir(tmp_path)
    assert set(models) == {"A"} and list(errors) == [str(bad)]
    assert good.read_bytes()[:1] == b"{"  # the good file is intact

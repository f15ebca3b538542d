"""Snapshots (issue 13, item 1): what synthesis draws from, binary, without training data.

One kinematic model of UJI 'a' (4 trees) is trained once for the module; every test works on
it, its snapshot bytes and its training-store bytes."""

from dataclasses import replace

import numpy as np
import pytest
from quill import model_store, snapshot, train_store
from quill.character_model import CharacterModel
from quill.ensemble import EnsembleIOC
from quill.lognormal import PHASE_GRID, positions
from quill.preprocessing import prepare_all
from quill.snapshot import OldSnapshotError, SnapshotError, decode
from quill.synthesis import synthesize


@pytest.fixture(scope="module")
def fitted(uji_v1):
    items, _ = prepare_all([s for s in uji_v1.samples if s.char == "a"])
    model = CharacterModel(EnsembleIOC(n_estimators=4), kinematics=True).fit(items)
    for S, anchors in model.anchors_.items():  # as the guard leaves them: some ruled out
        weight = np.linspace(0.0, 1.0, len(anchors))
        model.anchors_[S] = replace(anchors, weight=weight)
    payload = model_store.to_bytes(model, 2, {"kinematics": True}, [p.strokes for p in items])
    return model, items, payload


def _points(trajs):
    return np.concatenate([np.column_stack([s.t, s.x, s.y]) for t in trajs for s in t.strokes])


def _covs(trajs):
    return np.concatenate(
        [np.asarray(s.cov, dtype=float).ravel() for t in trajs for s in t.strokes]
    )


def test_a_loaded_snapshot_draws_the_in_memory_models_letters(fitted):
    """float32 arrays lose nothing measurable: the same seeds give the same letters (points
    and times to a micrometre / microsecond), covariances and deformed letters too."""
    model, _, payload = fitted
    loaded = model_store.from_bytes(payload).model
    assert {g["draw"] for g in decode(payload).model["groups"]} == {"anchors"}
    for seed, deform in ((0, None), (1, None), (5, {"slant": 0.6, "size": -0.4})):
        a, b = synthesize(model, 12, seed, deform), synthesize(loaded, 12, seed, deform)
        assert [len(t.strokes) for t in a] == [len(t.strokes) for t in b]
        pa, pb = _points(a), _points(b)
        assert pa.shape == pb.shape and np.abs(pa - pb).max() < 1e-3  # mm and s
        assert np.abs(_covs(a) - _covs(b)).max() < 1e-6
        assert np.abs(pa[:, 1:]).max() > 1.0  # letters of some size, not zeros
    for S, anchors in loaded.anchors_.items():  # anchors never drawn are not kept
        assert 0 < len(anchors) < len(model.anchors_[S]) and np.all(anchors.weight > 0)


def test_no_training_letter_is_in_a_snapshot(fitted):
    """Search every array of the snapshot for the training rows (as float64 and float32
    bytes, and as vectors), and the anchors' centres rebuilt from their lognormal parameters
    and offsets: none is a training letter."""
    model, items, payload = fitted
    snap = decode(payload)
    assert not any(
        k.endswith((".X", ".partition", ".durations", "anchor_member")) for k in snap.arrays
    )
    rows = {S: m.X_ for S, m in model.models_.items()}
    for X in rows.values():
        for row in X:
            for dtype in ("<f8", "<f4"):
                needle = row[:20].astype(dtype).tobytes()
                assert needle not in payload
    for name, a in snap.arrays.items():
        flat = np.asarray(a, dtype=float).ravel()
        for X in rows.values():
            d = X.shape[1]
            if flat.size >= d and flat.size % d == 0:
                dist = np.linalg.norm(flat.reshape(-1, d)[:, None] - X[None], axis=2)
                assert dist.min() > 1e-3, name
    loaded = model_store.from_bytes(payload).model
    for S in loaded.anchors_:
        centres = []
        for j in range(S):
            kin = loaded.kinematics_[S, j]
            g = np.array(
                [
                    positions(f[2 : 2 + 6 * k].reshape(k, 6), f[:2], PHASE_GRID)
                    for f, k in zip(kin.mean, kin.n_components, strict=True)
                ]
            )
            centres.append((g + kin.offset).transpose(0, 2, 1).reshape(len(g), -1))
        centre = np.hstack(centres)  # what an attacker rebuilds: the anchor's centre
        nearest = np.linalg.norm(centre[:, None] - rows[S][None], axis=2).min(axis=1)
        spread = np.linalg.norm(rows[S][:, None] - rows[S][None], axis=2)
        typical = np.median(spread[spread > 0])
        assert nearest.min() > 0.02 * typical  # a blend of several letters, never one


def test_the_learners_store_keeps_the_letters_and_rebuilds_the_full_model(fitted, tmp_path):
    model, items, payload = fitted
    raw = train_store.to_bytes(model, items, 2, {}, decode(payload).hash)
    train_store.save(tmp_path, "a", raw)
    kept = train_store.load(tmp_path, "a")
    assert kept.snapshot_hash == decode(payload).hash
    for S, m in model.models_.items():
        np.testing.assert_array_equal(kept.members(S), m.X_)
        assert len(kept.provenance[S]) == len(m.X_)
    np.testing.assert_allclose(kept.model.score_samples(items), model.score_samples(items))
    with pytest.raises(SnapshotError, match="not a served snapshot"):
        model_store.from_bytes(raw)  # the store never passes for a snapshot


def test_tampered_bytes_are_refused_before_any_array_is_read(fitted, monkeypatch):
    _, _, payload = fitted
    header, body = snapshot.split(payload)
    read = []
    monkeypatch.setattr(snapshot, "_array", lambda *a: read.append(a) or np.zeros(0))
    for at in (len(payload) - 7, len(payload) - len(body) // 2):
        bad = bytearray(payload)
        bad[at] ^= 0x01
        with pytest.raises(SnapshotError, match="hash mismatch"):
            decode(bytes(bad))
    forged = snapshot.join({**header, "n_train": header["n_train"] + 1}, body)
    with pytest.raises(SnapshotError, match="hash mismatch"):
        decode(forged)
    assert not read
    with pytest.raises(SnapshotError, match="truncated"):
        decode(payload[:20])
    with pytest.raises(SnapshotError, match="not a quill snapshot"):
        decode(b"\x80\x04pickle")


def test_consistent_hash_but_bad_arrays_are_rejected(fitted):
    _, _, payload = fitted
    header, body = snapshot.split(payload)
    index = dict(header["arrays"])
    index["stroke_counts"] = {**index["stroke_counts"], "shape": [10**9]}  # lies about its size
    with pytest.raises(SnapshotError, match="run past the body"):
        decode(snapshot.seal({**header, "arrays": index}, body))
    with pytest.raises(SnapshotError, match="inconsistent model"):
        index = {k: v for k, v in header["arrays"].items() if not k.endswith("kin_rho")}
        model_store.from_bytes(snapshot.seal({**header, "arrays": index}, body))


def test_old_format_files_are_refused_with_one_line_saying_to_retrain(fitted, tmp_path):
    _, _, payload = fitted
    old = tmp_path / model_store.old_snapshot_name("a")
    old.write_text('{"format": "quill.snapshot", "format_version": 1, "arrays": {}}')
    with pytest.raises(OldSnapshotError) as err:
        model_store.load_file(old)
    message = str(err.value)
    assert "\n" not in message and str(old) in message
    assert "quill train --chars a --out" in message and err.value.code == "old_snapshot"
    models, errors = model_store.load_dir(tmp_path)
    assert not models and list(errors) == [str(old)]
    model_store.save(tmp_path, payload, "a")  # the new snapshot replaces the old file
    assert not old.exists()
    models, errors = model_store.load_dir(tmp_path)
    assert set(models) == {"a"} and not errors


@pytest.mark.parametrize("estimator", ["ensemble", "single", "gmm"])
def test_position_space_models_round_trip(uji_v1, estimator):
    """Without anchors a snapshot keeps the leaves (or the GMM): same scores and draws."""
    items, _ = prepare_all([s for s in uji_v1.samples if s.char == "e"])
    m = CharacterModel.from_params(
        {"estimator": estimator, "n_estimators": 8, "max_components": 2}
    ).fit(items)
    payload = model_store.to_bytes(m, 3, {"estimator": estimator}, [p.strokes for p in items])
    back = model_store.from_bytes(payload)
    assert back.snapshot.version == 3 and back.snapshot.char == "e"
    np.testing.assert_allclose(back.model.score_samples(items), m.score_samples(items), rtol=1e-5)
    a, b = synthesize(m, 6, 7), synthesize(back.model, 6, 7)
    assert np.abs(_points(a) - _points(b)).max() < 1e-3


def test_load_dir_keeps_good_and_reports_bad(tmp_path, fitted):
    _, _, payload = fitted
    good = model_store.save(tmp_path, payload, "a")
    bad = tmp_path / model_store.snapshot_name("B")
    bad.write_bytes(good.read_bytes()[:-100])
    models, errors = model_store.load_dir(tmp_path)
    assert set(models) == {"a"} and list(errors) == [str(bad)]
    assert good.read_bytes()[:8] == snapshot.MAGIC  # the good file is intact

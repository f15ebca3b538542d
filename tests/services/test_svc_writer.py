"""Write in my style on real processes (issue 16.3): a learner and a synthesizer.

The general models of CHARS are trained on every UJI v1 writer but WRITER. Three of WRITER's
letters, sent as their own (`adapt`), make the learner adapt every model to them and publish
them on `quill/model/<c>/writer/<id>`; the synthesizer then draws `writer=` letters with them
(the general model, flagged, before), which differ from the general letters, and the model
that drew them is the writer's snapshot (its hash is the reply's). In style (each letter's
map and size against the general model, as `quill bench style` reads them) their letters are
nearer WRITER's other letters than the general model's are (the log-likelihood gain and the
judge are measured over every writer by `quill bench style`, not on four letters here).
"""

from __future__ import annotations

import numpy as np
import pytest
from quill.transport import wait_until
from svc_harness import start_learner, start_synthesizer

CHARS = "abcd"
WRITER = "uji-w08"  # held out of the general models
WRITER_ID = "child-08"  # the pseudonym the tutor gives them
PARAMS = {"kinematics": True, "n_estimators": 4, "random_state": 0}


@pytest.fixture
def general(tmp_path, uji_v1):
    """(folder, models): snapshots and training stores (adaptation refits the population's
    letters) of CHARS, and the fitted models."""
    from quill import model_store, train_store
    from quill.training import select, train

    out = tmp_path / "models"
    others = [s for s in select(uji_v1.samples, CHARS) if s.writer != WRITER]
    result = train(others, PARAMS, progress=False)
    assert set(result.snapshots) == set(CHARS), result.failed
    for char, payload in result.snapshots.items():
        model_store.save(out, payload, char)
        train_store.save(out, char, result.training[char])
    return out, result.models


def test_a_writers_letters_adapt_the_models_the_synthesizer_serves_for_them(
    spawn, env, client, tmp_path, uji_v1, uji_v1_dir, general
):
    import importlib.util
    from pathlib import Path

    from quill import model_store
    from quill.bench.style import _descriptor, _prepared_of
    from quill.preprocessing import prepare_all

    general_dir, models = general

    path = Path(__file__).resolve().parents[1] / "tablet" / "conftest.py"
    spec = importlib.util.spec_from_file_location("tablet_conftest", path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    data = mod.uji_subset(uji_v1_dir, tmp_path / "data", CHARS)
    env = {**env, "QUILL_MODEL_DIR": str(general_dir), "QUILL_DATA": str(data)}
    start_learner(spawn, env)
    start_synthesizer(spawn, env)
    client.wait_for_models(CHARS, timeout=60)

    before = client.synth("a", seed=3, writer=WRITER_ID)
    assert before.writer == WRITER_ID and not before.writer_model
    assert "general model" in before.note

    mine = [s for s in uji_v1.samples if s.writer == WRITER and s.char in CHARS]
    sent = [next(s for s in mine if s.char == c) for c in CHARS[:3]]
    for s in sent:
        ack = client.teach(s.char, list(s.strokes), writer=WRITER_ID, adapt=True)
        assert ack.status == "accepted", ack
    # every model (d too, which the writer never wrote) is adapted to them and served
    assert wait_until(
        lambda: all(client.synth(c, seed=0, writer=WRITER_ID).writer_model for c in CHARS),
        90,
        interval=0.2,
    ), "the synthesizer never served the writer's models"
    folder = general_dir / "writers" / WRITER_ID
    assert {m.version for m in client.models().values()} == {1}  # the general ones: untouched
    assert len(list((folder / "demonstrations").glob("char-*/*.json"))) == 3  # theirs only
    assert not (general_dir / "demonstrations").exists() or not any(
        (general_dir / "demonstrations").rglob("*.json")
    )

    held_out, _ = prepare_all([s for s in mine if not any(s is t for t in sent)])
    drawn: dict[str, list] = {"adapted": [], "general": []}
    for c in CHARS:
        plain = client.synth(c, count=8, seed=7)
        adapted = client.synth(c, count=8, seed=7, writer=WRITER_ID)
        assert adapted.writer_model and adapted.note == ""
        a = np.concatenate([s.x for tr in adapted.trajectories for s in tr.strokes])
        g = np.concatenate([s.x for tr in plain.trajectories for s in tr.strokes])
        assert a.shape != g.shape or not np.allclose(a, g, atol=1e-3), f"{c}: same letters"
        ours = model_store.load_file(folder / model_store.snapshot_name(c))
        assert ours.snapshot.hash == adapted.model_hash  # the writer's snapshot drew them
        assert ours.model.writer_ == WRITER_ID and ours.model.writer_map_ is not None
        drawn["adapted"] += adapted.trajectories
        drawn["general"] += plain.trajectories
    # Style as `quill bench style` reads it: each letter's map (slant, shear, width) and log
    # size against the general model; the writer's other letters set the target.
    target = np.mean([_descriptor(models, p) for p in held_out], axis=0)
    off = {}
    for name, letters in drawn.items():
        d = [_descriptor(models, q) for tr in letters if (q := _prepared_of(tr, WRITER))]
        off[name] = float(np.linalg.norm(np.mean([x for x in d if x is not None], 0) - target))
    print("style distance to the writer's other letters:", off)
    assert off["adapted"] < off["general"], off

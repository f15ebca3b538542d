"""Write in my style on real processes (issue 16.3): a learner and a synthesizer.

The general models of CHARS are trained on every UJI v1 writer but WRITER. Three of WRITER's
letters, sent as their own (`adapt`), make the learner adapt every model to them and publish
them on `quill/model/<c>/writer/<id>`; the synthesizer then draws `writer=` letters with them
(the general model, flagged, before), which differ from the general letters, and the model
that drew them is the writer's snapshot (its hash is the reply's). Their letters are nearer
WRITER's other letters in size than the general model's (the log-likelihood gain is measured
in-process over every writer by `quill bench style`, not on four letters here).
"""

from __future__ import annotations

import numpy as np
import pytest
from quill.transport import wait_until
from svc_harness import start_learner, start_synthesizer

CHARS = "abcd"
WRITER = "uji-w05"  # held out of the general models
WRITER_ID = "child-05"  # the pseudonym the tutor gives them
PARAMS = {"kinematics": True, "n_estimators": 4, "random_state": 0}


@pytest.fixture
def general_dir(tmp_path, uji_v1):
    """Snapshots and training stores (adaptation refits the population's letters) of CHARS."""
    from quill import model_store, train_store
    from quill.training import select, train

    out = tmp_path / "models"
    others = [s for s in select(uji_v1.samples, CHARS) if s.writer != WRITER]
    result = train(others, PARAMS, progress=False)
    assert set(result.snapshots) == set(CHARS), result.failed
    for char, payload in result.snapshots.items():
        model_store.save(out, payload, char)
        train_store.save(out, char, result.training[char])
    return out


def test_a_writers_letters_adapt_the_models_the_synthesizer_serves_for_them(
    spawn, env, client, tmp_path, uji_v1, uji_v1_dir, general_dir
):
    import importlib.util
    from pathlib import Path

    from quill import model_store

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

    held_out = [s for s in mine if not any(s is t for t in sent)]
    nearer = []
    for c in CHARS:
        general = client.synth(c, count=8, seed=7)
        adapted = client.synth(c, count=8, seed=7, writer=WRITER_ID)
        assert adapted.writer_model and adapted.note == ""
        a = np.concatenate([s.x for tr in adapted.trajectories for s in tr.strokes])
        g = np.concatenate([s.x for tr in general.trajectories for s in tr.strokes])
        assert a.shape != g.shape or not np.allclose(a, g, atol=1e-3), f"{c}: same letters"
        ours = model_store.load_file(folder / model_store.snapshot_name(c))
        assert ours.snapshot.hash == adapted.model_hash  # the writer's snapshot drew them
        assert ours.model.writer_ == WRITER_ID and ours.model.writer_map_ is not None
        real = [_height(s.strokes) for s in held_out if s.char == c]
        if real:  # the writer's size: their other letters' height, against each model's
            want = np.log(np.mean(real))
            off = [
                abs(np.log(np.mean([_height(t.strokes) for t in r.trajectories])) - want)
                for r in (adapted, general)
            ]
            nearer.append(off)
    off = np.array(nearer)
    print("log height off (adapted, general) per char:", off.round(3).tolist())
    assert off[:, 0].mean() < off[:, 1].mean(), off


def _height(strokes) -> float:
    """A letter's bounding-box height (mm)."""
    y = np.concatenate([np.asarray(s.y, float) for s in strokes])
    return float(np.ptp(y))

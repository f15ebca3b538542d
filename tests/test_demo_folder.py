"""The demo keeps its models in its own folder: `quill train --out models` never changes it,
and a letter its folder lacks (or holds without the kinematic stage) is trained."""

from __future__ import annotations

import shutil
from pathlib import Path

from quill import model_store
from quill.commands.demo import demo_model_dir, missing_letters
from quill.preprocessing import prepare_all
from quill.training import train_prepared


def test_the_demo_folder_is_its_own_and_trains_what_it_lacks(
    tmp_path, trained_models, uji_v1, monkeypatch
):
    monkeypatch.chdir(tmp_path)
    monkeypatch.setenv("QUILL_MODEL_DIR", "models")  # what `quill train --out models` filled
    shutil.copytree(trained_models, tmp_path / "models")
    out = Path("out/demo")
    folder = demo_model_dir(None, out)
    assert folder == out / "models" and not folder.exists()
    assert missing_letters(folder, "abdeg") == "abdeg"  # nothing of models/ is taken
    assert demo_model_dir(Path("mine"), out) == Path("mine")
    shutil.copytree(trained_models, folder)  # the first demo trained 'a' and 'b' there
    assert missing_letters(folder, "abdeg") == "deg"
    # a letter held without the kinematic stage (an old `--no-kinematics` run) is retrained
    b, _ = prepare_all(s for s in uji_v1.samples if s.char == "b")
    params = {"kinematics": False, "n_estimators": 2, "guard": False}
    plain = train_prepared({"b": b}, params, progress=False).snapshots["b"]
    model_store.save(folder, plain, "b")
    assert missing_letters(folder, "ab") == "b"

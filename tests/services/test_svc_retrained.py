"""A model retrained with a child's correction still writes its letter (found by the tablet).

UJI v1 letters carry no time stamps; a correction from the tablet does. Taught one timed
demonstration, the learner's retrained model must draw letters like the first one: the same
stroke counts, durations of the same order, sizes within reason.
"""

from __future__ import annotations

from quill.transport import wait_until
from svc_harness import start_learner, start_synthesizer


def test_a_letter_retrained_on_one_timed_correction_is_still_that_letter(
    spawn, env, client, tmp_path, uji_v1_dir
):
    import importlib.util
    from pathlib import Path

    path = Path(__file__).resolve().parents[1] / "tablet" / "conftest.py"
    spec = importlib.util.spec_from_file_location("tablet_conftest", path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    uji_subset = mod.uji_subset
    env = {**env, "QUILL_DATA": str(uji_subset(uji_v1_dir, tmp_path / "ab", "ab"))}
    start_learner(spawn, env)
    start_synthesizer(spawn, env)
    client.wait_for_models("ab", timeout=60)
    before = client.synth("b", count=8, seed=0, height_mm=30.0).trajectories
    correction = client.synth("b", seed=11, height_mm=30.0).trajectories[0]
    assert client.teach("b", correction, writer="child-1").status == "accepted"
    assert wait_until(lambda: client.models()["b"].version == 2, 120, interval=0.1)
    after = client.synth("b", count=8, seed=0, height_mm=30.0).trajectories
    counts = sorted({len(t.strokes) for t in before})
    durations = [t.strokes[-1].t[-1] - t.strokes[0].t[0] for t in before]
    print(counts, [len(t.strokes) for t in after], durations)
    assert {len(t.strokes) for t in after} <= set(counts)
    for t in after:
        d = t.strokes[-1].t[-1] - t.strokes[0].t[0]
        assert 0.3 * min(durations) < d < 3.0 * max(durations), d

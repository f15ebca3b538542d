"""The arm writes a word across the sheet: planned as a whole, pen lifts between letters, and
a word too wide for the sheet's writable area refused with a message that says what fits."""

from __future__ import annotations

import numpy as np
import pytest
from quill import model_store
from quill.messages.controller import Placement
from quill.word_synthesis import synthesize_word
from quill_services.controller.faults import Fault
from quill_services.controller.writing_plan import PlanError


@pytest.fixture(scope="module")
def models(trained_models):
    loaded, _ = model_store.load_dir(trained_models)
    return {c: lm.model for c, lm in loaded.items()}


def test_a_word_is_planned_across_the_sheet_with_pen_lifts(writer, models, word_layout):
    res = synthesize_word(models, word_layout, "abab", 2, x_height_mm=8.0)
    plan = writer.plan(res.word, Placement(x_mm=20.0, y_mm=60.0), "learned")
    n = len(res.word.strokes)
    assert int(plan.stroke.max()) + 1 == n
    for i in range(n - 1):  # between consecutive strokes the pen is lifted
        gap = np.flatnonzero(plan.stroke == i)[-1] + 1, np.flatnonzero(plan.stroke == i + 1)[0]
        assert not plan.pen_down[gap[0] : gap[1]].any()
        assert plan.pos[gap[0] : gap[1], 2].max() > 0.015  # lifted ~20 mm
    xs = plan.pos[plan.writing, 0] * 1e3
    width = max(max(s.x) for s in res.word.strokes)
    assert xs.min() == pytest.approx(20.0, abs=0.5) and xs.max() == pytest.approx(20 + width, 0.02)
    assert writer.check_reachable(plan) == ""  # IK along the whole word


def test_a_word_too_wide_for_the_sheet_is_refused(writer, models, word_layout):
    res = synthesize_word(models, word_layout, "abbaab", 2, x_height_mm=40.0)
    with pytest.raises(PlanError) as err:
        writer.plan(res.word, Placement(x_mm=20.0, y_mm=20.0), "learned")
    msg = str(err.value)
    assert err.value.code == "off_sheet" and "the word 'abbaab'" in msg
    assert "writable area is x 2..208" in msg and "times this size" in msg
    out = writer.write(res.word, Placement(x_mm=20.0, y_mm=20.0), "learned")
    assert out.fault == Fault.UNREACHABLE and out.sim is None and out.fault_detail == msg
    # at the size it names, from the left edge, it fits
    factor = float(msg.split("at most ")[1].split(" times")[0])
    small = synthesize_word(models, word_layout, "abbaab", 2, x_height_mm=40.0 * factor * 0.98)
    writer.plan(small.word, Placement(x_mm=2.5, y_mm=20.0), "learned")

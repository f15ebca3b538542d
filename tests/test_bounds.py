"""Every request is bounded: letter duration, points, speed, size and count have documented
limits in the message models, refused with a limit code before any work (issue 14, item 3)."""

from __future__ import annotations

import json
import time

import numpy as np
import pytest
from quill.messages.base import LIMIT_CODES, MessageError
from quill.messages.controller import WriteRequest
from quill.messages.synth import MAX_COUNT, SynthRequest
from quill.messages.trajectory import (
    MAX_LETTER_S,
    MAX_POINTS_PER_LETTER,
    StrokeMsg,
    Trajectory,
)


def _stroke(duration: float, n: int = 2, x0: float = 0.0) -> dict:
    return {
        "t": np.linspace(0.0, duration, n).tolist(),
        "x": np.linspace(x0, x0 + 10.0, n).tolist(),
        "y": np.linspace(0.0, 10.0, n).tolist(),
    }


def _write(strokes: list[dict]) -> bytes:
    return json.dumps({"trajectory": {"char": "a", "strokes": strokes}}).encode()


@pytest.mark.parametrize(
    "body, code",
    [
        ({"char": "a", "speed": 1e-9}, "out_of_range"),
        ({"char": "a", "speed": 0.05}, "out_of_range"),
        ({"char": "a", "speed": 11}, "out_of_range"),
        ({"char": "a", "height_mm": 1e-6}, "out_of_range"),
        ({"char": "a", "height_mm": 301}, "out_of_range"),
        ({"char": "a", "count": MAX_COUNT + 1}, "too_large"),
    ],
)
def test_synth_request_limits_have_codes(body, code):
    from quill_services.synthesizer import requests

    with pytest.raises(MessageError) as err:
        requests.from_json(json.dumps(body).encode())
    assert err.value.code == code
    assert "\n" not in str(err.value)  # one line
    SynthRequest.from_json(json.dumps({"char": "a", "speed": 0.1, "height_mm": 300}).encode())


def test_selector_speed_1e_9_is_refused_in_one_line():
    from quill_services.synthesizer import requests

    with pytest.raises(MessageError) as err:
        requests.parse("quill/synth/a", "speed=1e-9", b"")
    assert err.value.code == "out_of_range"
    assert "speed" in str(err.value) and "0.1..10" in str(err.value)
    assert "\n" not in str(err.value)


def test_trajectory_duration_and_points_are_bounded():
    with pytest.raises(MessageError) as err:
        WriteRequest.from_json(_write([_stroke(200.0)]))
    assert err.value.code == "too_long" and "200" in str(err.value)
    with pytest.raises(MessageError) as err:
        WriteRequest.from_json(_write([_stroke(1e6)]))
    assert err.value.code == "too_long"
    n = MAX_POINTS_PER_LETTER // 2 + 1
    with pytest.raises(MessageError) as err:
        WriteRequest.from_json(_write([_stroke(1.0, n), _stroke(1.0, n, 20.0)]))
    assert err.value.code == "too_large"
    WriteRequest.from_json(_write([_stroke(MAX_LETTER_S)]))  # at the limit: accepted
    assert set(LIMIT_CODES) == {"too_large", "too_long", "out_of_range"}


def _unvalidated(duration: float) -> Trajectory:
    """A trajectory built in-process without validation (how the synthesizer builds its own)."""
    t = np.array([0.0, duration])
    return Trajectory.from_points("a", [(t, np.array([0.0, 10.0]), np.array([0.0, 10.0]), None)])


@pytest.mark.parametrize("duration", [200.0, 1e6, float("inf")])
def test_plan_refuses_a_long_letter_before_allocating(duration):
    import tracemalloc

    from quill.messages.controller import Placement
    from quill_services.controller.writing_plan import PlanError, build_plan

    tracemalloc.start()
    started = time.perf_counter()
    try:
        with pytest.raises(PlanError) as err:
            build_plan(_unvalidated(duration), Placement(), "fixed", 2.0, ready_mm=(100, 100))
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert err.value.code == "too_long"
    assert time.perf_counter() - started < 1.0 and peak < 1 << 20


def test_plan_over_its_duration_limit_is_refused():
    from quill.messages.controller import Placement
    from quill_services.controller.writing_plan import (
        MAX_PLAN_ALLOC_MB,
        PlanError,
        PlanParams,
        build_plan,
    )

    traj = Trajectory(strokes=[StrokeMsg(**_stroke(50.0, 50))])  # within the letter limit
    with pytest.raises(PlanError) as err:  # 50 s x time_scale 3 > 120 s of motion
        build_plan(traj, Placement(), "fixed", 2.0, ready_mm=(100, 100), time_scale=3.0)
    assert err.value.code == "too_long" and "at most 120 s" in str(err.value)
    plan = build_plan(traj, Placement(), "fixed", 2.0, ready_mm=(100, 100), time_scale=2.0)
    assert plan.duration_s <= PlanParams().max_duration_s
    assert MAX_PLAN_ALLOC_MB < 50


def test_the_worst_plan_the_limits_let_through_stays_under_its_memory_bound():
    """The largest letter (MAX_POINTS_PER_LETTER over MAX_LETTER_S) slowed to just under the
    plan's duration limit: its peak memory while planning stays under MAX_PLAN_ALLOC_MB."""
    from quill.bench.trust import _plan_alloc
    from quill_services.controller.writing_plan import MAX_PLAN_ALLOC_MB

    (got,) = _plan_alloc()
    print(got)
    assert got["outcomes"]["1.9"].startswith("planned 119")  # as long as a plan may be
    assert got["outcomes"]["10.0"] == "too_long"
    assert 0.5 * MAX_PLAN_ALLOC_MB < got["value"] <= MAX_PLAN_ALLOC_MB


def test_plan_duration_estimate_matches_the_plan():
    from quill.messages.controller import Placement
    from quill_services.controller.writing_plan import (
        PlanParams,
        _stroke_curve,
        build_plan,
        effective_time_scale,
        plan_duration_s,
    )

    t = np.linspace(0.0, 0.6, 61)
    s = 30.0 * t / 0.6
    traj = Trajectory(
        strokes=[
            StrokeMsg.from_arrays(t, s, np.full(61, 15.0)),
            StrokeMsg.from_arrays(t + 1.0, np.full(61, 15.0), 30.0 - s),
        ]
    )
    pl, pp = Placement(x_mm=60, y_mm=50), PlanParams()
    plan = build_plan(traj, pl, "fixed", 2.0, ready_mm=(100, 100), time_scale=1.5)
    curves = [_stroke_curve(st, 1.0, np.array([60.0, 50.0])) for st in traj.strokes]
    ts = effective_time_scale(curves, 1.5, pp)
    ready = np.array([0.1, 0.1, pp.ready_height_m])
    est = plan_duration_s(curves, ts, pp, ready, -2.0 / pp.press_stiffness)
    assert abs(est - plan.duration_s) < 0.05 * plan.duration_s

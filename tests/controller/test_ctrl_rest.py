"""Where the arm waits between writes (WriterConfig.rest = "hover", the service's): just above
where the next letter at the same placement most likely begins (the mean start of its recent
letters there), within its limits; the next letter is approached from there, above the sheet,
and its first ink comes a fraction of a second after the plan starts."""

from __future__ import annotations

import numpy as np
import pytest
from quill.messages.controller import Placement

PLACE = Placement(x_mm=60, y_mm=40)


@pytest.fixture(scope="module")
def hovering(writer, plus_traj, circle_traj):
    """A hovering Writer after '+' then 'o' (and the outcomes, and where it rested after each)."""
    from quill_services.controller.writer import Writer, WriterConfig

    w = Writer(writer.robot, writer.plane, WriterConfig(rest="hover"))
    first = w.write(plus_traj, PLACE, "learned")
    rest_after_first = w.pen_m.copy()
    second = w.write(circle_traj, PLACE, "fixed")
    return w, first, rest_after_first, second, w.pen_m.copy()


def _within_limits(writer, out) -> None:
    assert out.ok, out.fault_detail
    assert out.metrics.torque_violations == 0 and out.metrics.torque_saturated_steps == 0
    assert out.metrics.joint_limit_violations == 0
    assert np.all(np.abs(out.sim.log.tau) <= writer.robot.limits.tau_max + 1e-12)


def test_the_arm_rests_a_few_mm_above_where_the_letter_began_within_its_limits(
    writer, hovering, plus_traj
):
    from quill_services.controller.writing_plan import PlanParams, letter_start_m

    w, first, rest, _second, _rest2 = hovering
    _within_limits(writer, first)
    start = letter_start_m(plus_traj, PLACE)
    assert np.hypot(*(rest[:2] - start[:2])) < 0.5e-3  # above the letter's start
    assert abs(rest[2] - PlanParams().rest_height_m) < 0.5e-3  # 2 mm up, not 5 cm
    assert first.sim.log.force[-200:].max() == 0.0  # not touching the sheet
    lim = writer.robot.limits
    q_rest = first.sim.log.q[-1]
    assert lim.within(q_rest, 0.1)  # well inside the joint limits
    assert np.abs(first.sim.log.q[-50:] - q_rest).max() < 1e-3  # and at rest there


def test_the_next_letter_is_approached_from_the_hover_above_the_sheet(
    writer, hovering, circle_traj
):
    from quill_services.controller.writing_plan import letter_start_m

    w, first, rest, second, _rest2 = hovering
    _within_limits(writer, second)
    plan, log = second.plan, second.sim.log
    assert np.allclose(plan.pos[0], rest, atol=0.5e-3)  # planned from where the arm was
    down = int(np.flatnonzero(plan.pen_down)[0])
    assert plan.t[down] < 0.25  # from the ready pose this took ~1.7 s
    approach = plan.pos[:down]
    assert np.all(np.diff(approach[:, 2]) <= 1e-12) and approach[:, 2].min() >= -1e-12
    ink = second.sim.ink.strokes[0]
    assert ink.t[0] < 0.3
    start = letter_start_m(circle_traj, PLACE) * 1e3
    assert np.hypot(ink.x[0] - start[0], ink.y[0] - start[1]) < 0.5  # ink begins at the start
    touching = log.force[:down] > 0  # the pen touches the sheet only where it lands
    far = np.hypot(*(log.tip[:down, :2] * 1e3 - start[:2]).T) > 0.5
    assert not np.any(touching & far)
    assert log.tip[:down, 2].min() > -0.2e-3  # never pressed into the sheet on the way
    assert len(second.sim.ink.strokes) == 1  # no bounce on landing: one trace, the 'o'
    assert log.force[: down + 400].max() < 4.0  # pressed to the 2 N target, no hammering
    assert second.metrics.ink_between_strokes_mm < 0.01  # mm: the landing, not a drag
    load = np.abs(log.tau[:down]) / writer.robot.limits.tau_max
    assert load.max() < 0.85  # the quick approach leaves every joint torque headroom
    # the first ink of the first letter, approached from the ready pose, came much later
    assert first.sim.ink.strokes[0].t[0] > 1.0


def test_the_arm_then_rests_above_the_mean_start_of_its_recent_letters(
    writer, hovering, plus_traj, circle_traj
):
    """After '+' (begun at its left) and 'o' (at its right) at one placement, the pen waits
    halfway between the two starts: where the next letter there begins, on average, nearest."""
    from quill_services.controller.writing_plan import PlanParams, letter_start_m

    w, _first, _rest, second, rest2 = hovering
    _within_limits(writer, second)
    starts = [letter_start_m(t, PLACE)[:2] for t in (plus_traj, circle_traj)]
    assert np.hypot(*(starts[1] - starts[0])) > 0.025  # 30 mm apart
    assert np.hypot(*(rest2[:2] - np.mean(starts, axis=0))) < 0.5e-3
    assert abs(rest2[2] - PlanParams().rest_height_m) < 0.5e-3
    assert second.sim.log.force[-200:].max() == 0.0  # not touching the sheet


def test_the_rest_stays_inside_the_letter_just_written(writer, circle_traj):
    """A remembered start far away (another placement's large letter) cannot take the rest
    off the letter's own box: it stays on the sheet wherever the letter is."""
    from quill_services.controller.writer import Writer, WriterConfig
    from quill_services.controller.writing_plan import letter_box_m

    w = Writer(writer.robot, writer.plane, WriterConfig(rest="hover", rest_memory=4))
    w.starts.extend([np.array([0.4, 0.3])] * 3)
    lo, hi = letter_box_m(circle_traj, PLACE)
    rest = w.rest_m(circle_traj, PLACE)
    assert np.allclose(rest[:2], hi)  # the mean is far up and right: the box's corner
    w.starts.extend([np.array([0.015, 0.015])] * 4)  # memory 4: the old starts are gone
    rest = w.rest_m(circle_traj, PLACE)
    centre = np.array([PLACE.x_mm, PLACE.y_mm]) / 1e3 + 0.015
    here = np.array([0.09, 0.055])  # the circle begins at its right, (30, 15) mm from its origin
    assert np.allclose(rest[:2], (3 * centre + here) / 4)


def test_a_letter_far_from_the_hover_gets_the_full_approach(writer, hovering, line_traj):
    from quill_services.controller.writing_plan import PlanParams

    w = hovering[0]
    far = w.plan(line_traj, Placement(x_mm=150, y_mm=110))
    pp = PlanParams()
    assert far.pos[: int(np.flatnonzero(far.pen_down)[0]), 2].max() >= pp.lift_m - 1e-9


def test_the_ik_check_solves_a_point_every_few_mm_of_pen_travel():
    from quill_services.controller.writer import check_points

    pos = np.zeros((1000, 3))
    pos[200:700, 0] = np.linspace(0.0, 0.05, 500)  # 50 mm in x, then still
    pos[700:, 0] = 0.05
    idx = check_points(pos, 3e-3)
    assert idx[0] == 0 and idx[-1] == 999
    gaps = np.linalg.norm(np.diff(pos[idx], axis=0), axis=1)
    assert gaps.max() <= 3e-3 + 1e-4  # never more than the spacing (plus one row) apart
    assert 17 <= len(idx) <= 20  # 50 mm / 3 mm, and none while the pen is still


def test_the_first_ink_reaches_the_observer_the_step_the_pen_touches(writer, hovering, line_traj):
    """Observers see every 10th step and the steps an ink trace begins and ends (not up to
    9 ms later)."""
    w = hovering[0]
    seen = []
    out = w.write(line_traj, PLACE, "fixed", observer=lambda v: seen.append((v.t, v.inking)))
    first = out.sim.ink.strokes[0].t[0]
    inked = [t for t, inking in seen if inking]
    assert inked and inked[0] == first  # the very step, whatever its phase in the 10 ms grid
    force, dt = out.sim.log.force, out.plan.dt
    i0 = int(round(first / dt))
    lift = i0 + int(np.flatnonzero(force[i0:] <= w.config.ink_threshold_n)[0])  # the trace ends
    assert any(abs(t - lift * dt) < 1e-9 and not inking for t, inking in seen)
    off_grid = [t for t, _ in seen if round(t * 1000) % 10]
    assert len(off_grid) <= 2 * len(out.sim.ink.strokes)  # only where a trace began or ended
    assert len(seen) >= out.metrics.duration_s * 100 - 1  # and still every 10 ms


def test_a_letter_with_slack_is_moved_toward_the_pen_within_it(writer, circle_traj):
    """Placement.slack_mm: the letter may sit up to that far from where it was asked, so that
    it begins nearer to the pen; it is written there whole, and the result says where."""
    from quill_services.controller.writer import Writer, WriterConfig
    from quill_services.controller.writing_plan import letter_start_m

    w = Writer(writer.robot, writer.plane, WriterConfig(rest="hover"))
    exact = Placement(x_mm=60, y_mm=40)
    asked = Placement(x_mm=60, y_mm=40, slack_mm=5.0)
    assert w.plan(circle_traj, exact).placement == exact  # no slack: exactly there
    plan = w.plan(circle_traj, asked)
    moved = plan.placement
    shift = np.array([moved.x_mm - asked.x_mm, moved.y_mm - asked.y_mm])
    towards = w.pen_m[:2] * 1e3 - letter_start_m(circle_traj, asked)[:2] * 1e3
    assert np.linalg.norm(towards) > 10.0
    assert abs(np.linalg.norm(shift) - 5.0) < 1e-9  # the whole slack, toward the pen
    assert np.allclose(shift / 5.0, towards / np.linalg.norm(towards))
    first = plan.pos[np.flatnonzero(plan.stroke == 0)[0], :2] * 1e3
    assert np.allclose(first, letter_start_m(circle_traj, asked)[:2] * 1e3 + shift, atol=1e-6)
    out = w.write(circle_traj, asked, "fixed")
    assert out.ok, out.fault_detail
    result = out.to_message()
    assert result.placement == moved
    ink = out.sim.ink.strokes[0]
    assert np.hypot(ink.x[0] - first[0], ink.y[0] - first[1]) < 0.5  # the ink begins there
    assert out.metrics.ink_rms_mm < 0.5  # and follows the moved letter


def test_slack_never_takes_a_letter_off_the_sheet(writer, circle_traj):
    """Against the sheet's edge the letter moves only along it (or not at all)."""
    from quill_services.controller.writing_plan import Sheet, letter_box_m, moved_toward

    sheet = Sheet(writer.plane.width_mm, writer.plane.height_mm, 2.0)
    edge = Placement(x_mm=2.0, y_mm=40, slack_mm=8.0)  # the circle's left side on the margin
    pen = np.array([0.0, 0.08])  # left of the sheet and up: the letter would go off it
    moved = moved_toward(circle_traj, edge, pen, sheet)
    lo, _hi = letter_box_m(circle_traj, moved)
    assert moved.x_mm == 2.0 and lo[0] * 1e3 >= 2.0 - 1e-9
    assert 40.0 < moved.y_mm <= 48.0 + 1e-9  # up, along the edge, within the slack
    off = Placement(x_mm=0.0, y_mm=40, slack_mm=8.0)  # already over the margin: left alone
    assert moved_toward(circle_traj, off, pen, sheet) == off

"""`solve_ik_path` (the pre-move IK check's loop) gives solve_ik's answers, point by point."""

from __future__ import annotations

import numpy as np
import pinocchio as pin
from quill.messages.controller import Placement


def _one_by_one(writer, R, world, q, tol):
    """The check as it was: solve_ik at every point from the last solution plus J⁺ [Δp; 0]."""
    from quill_services.controller.ik import solve_ik

    qs, Js, dq = [], [], np.zeros_like(q)
    for k, p in enumerate(world):
        res = solve_ik(writer.robot, pin.SE3(R, p), q + dq, max_iter=50, tol=tol)
        if not res.success:
            return np.array(qs), np.array(Js), k
        q, J6 = res.q, res.jacobian
        qs.append(q)
        Js.append(J6[:3])
        if k + 1 < len(world):
            step = np.concatenate([world[k + 1] - p, np.zeros(3)])
            dq = J6.T @ np.linalg.solve(J6 @ J6.T, step)
    return np.array(qs), np.array(Js), None


def test_the_path_solver_gives_solve_ik_answers_along_a_plan(writer, circle_traj):
    from quill_services.controller.ik import solve_ik_path
    from quill_services.controller.writer import check_points

    plan = writer.plan(circle_traj, Placement(x_mm=60, y_mm=40))
    world = writer.plane.paper_to_world(plan.pos[check_points(plan.pos, 3e-3)])
    R = writer.plane.world_T_paper.rotation @ writer.check.paper_R_pen
    qs, Js, failed = _one_by_one(writer, R, world, writer.q_ready, 1e-4)
    path = solve_ik_path(writer.robot, R, world, writer.q_ready, max_iter=50, tol=1e-4)
    assert failed is None and path.failed is None
    assert len(world) > 30 and path.q.shape == (len(world), 7)
    assert np.abs(path.q - qs).max() < 1e-12
    assert np.abs(path.jacobian - Js).max() < 1e-12
    # and every solution puts the pen where it was asked, at the pen's orientation
    for q, p in zip(path.q[::10], world[::10], strict=False):
        pose = writer.robot.world_T_pen(q)
        assert np.linalg.norm(pose.translation - p) < 1e-4
        assert np.linalg.norm(pin.log3(pose.rotation.T @ R)) < 1e-4


def test_the_path_solver_stops_at_the_first_point_out_of_reach(writer, circle_traj):
    from quill_services.controller.ik import solve_ik_path

    plan = writer.plan(circle_traj, Placement(x_mm=60, y_mm=40))
    world = writer.plane.paper_to_world(plan.pos[::400])
    world[5] = world[4] + np.array([2.0, 0.0, 0.0])  # 2 m away: no arm reaches it
    R = writer.plane.world_T_paper.rotation @ writer.check.paper_R_pen
    qs, _Js, failed = _one_by_one(writer, R, world, writer.q_ready, 1e-4)
    path = solve_ik_path(writer.robot, R, world, writer.q_ready, max_iter=50, tol=1e-4)
    assert failed == path.failed == 5
    assert path.q.shape == (5, 7) and np.abs(path.q - qs).max() < 1e-12

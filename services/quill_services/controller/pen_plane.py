"""The paper: an analytic rectangle `world_T_paper`, and the start-up reachability check.

Paper frame: origin at the sheet's lower-left corner, x to the right, y up the page, z the
outward normal (towards the pen), all in metres; letters are placed on it in millimetres.
The default sheet is A5 landscape on a writing board in front of Baxter's right arm, with the
page's "up" pointing away from the robot. It sits 5 cm above the base frame (a board raised
~25 cm over a table at z ≈ −0.2 m): on the table itself the arm is well conditioned but
gravity alone takes up to 96 % of the shoulder's 50 N·m at the far corners (the URDF has no
counterbalance spring), leaving no torque to move; here gravity takes at most ~60 % and
cond(J_pos) ≤ 4. The start-up check enforces both (see PlaneLimits).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import pinocchio as pin
from quill.errors import QuillError

from quill_services.controller.ik import solve_ik
from quill_services.controller.robot_model import RobotModel

# Right-arm configuration with the pen down in front of the arm; seeds the IK.
Q_SEED = np.array([0.48, -0.75, 0.0, 1.62, 0.0, 0.70, 0.16])
DEFAULT_CENTRE = (0.55, -0.30, 0.05)  # m, base frame


class PlaneUnreachable(QuillError, ValueError):
    """The arm cannot write on this sheet; `code` is stable, the message says where and why."""

    code = "plane_unreachable"


@dataclass(frozen=True)
class PenPlane:
    """A sheet of `width_mm` x `height_mm` whose lower-left corner frame is `world_T_paper`."""

    world_T_paper: pin.SE3
    width_mm: float = 210.0
    height_mm: float = 148.0

    @property
    def normal(self) -> np.ndarray:
        """Outward unit normal n (world)."""
        return self.world_T_paper.rotation[:, 2].copy()

    def paper_to_world(self, p_paper_m: np.ndarray) -> np.ndarray:
        """world_p = world_R_paper · paper_p + world_o_paper, for (..., 3) points in metres."""
        R, o = self.world_T_paper.rotation, self.world_T_paper.translation
        return np.asarray(p_paper_m, float) @ R.T + o

    def contains_mm(self, x_mm: np.ndarray, y_mm: np.ndarray, margin_mm: float = 0.0) -> bool:
        """True if every (x, y) lies on the sheet, at least `margin_mm` from its edges."""
        x, y = np.asarray(x_mm), np.asarray(y_mm)
        return bool(
            np.all(x >= margin_mm)
            and np.all(x <= self.width_mm - margin_mm)
            and np.all(y >= margin_mm)
            and np.all(y <= self.height_mm - margin_mm)
        )


def default_plane() -> PenPlane:
    """A5 landscape, centre at DEFAULT_CENTRE in Baxter's base frame, horizontal; page up = +x."""
    R = np.array([[0.0, 1.0, 0.0], [-1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])  # columns x_p, y_p, z_p
    width, height = 210.0, 148.0
    centre = np.array(DEFAULT_CENTRE)
    origin = centre - R @ np.array([width / 2e3, height / 2e3, 0.0])
    return PenPlane(pin.SE3(R, origin), width, height)


@dataclass(frozen=True)
class PlaneLimits:
    """What a writable sheet must satisfy at every checked point."""

    min_joint_margin: float = 0.15  # rad to the nearest position limit
    max_position_cond: float = 12.0  # cond(J_pos), 3x7 linear block
    min_manipulability: float = 0.01  # sqrt(det(J Jᵀ)) of the 6x7 Jacobian
    max_gravity_share: float = 0.8  # max_i |g_i(q)| / τ_max,i: torque left to move and press
    check_heights_m: tuple[float, ...] = (0.0, 0.03)  # on the sheet and lifted


@dataclass(frozen=True)
class PlaneCheck:
    """Result of the start-up check: the pen orientation and rest posture it settled on."""

    paper_R_pen: np.ndarray  # pen z = −paper z ("perpendicular"), yaw chosen by the IK
    q_centre: np.ndarray  # pen touching the centre of the sheet
    points: list[dict] = field(default_factory=list)  # per checked point: where, cond, w, margin

    def world_T_pen(self, plane: PenPlane, x_mm: float, y_mm: float, z_m: float) -> pin.SE3:
        """Pen target at paper (x, y) mm, height z m above the sheet, held perpendicular."""
        p = plane.paper_to_world(np.array([x_mm / 1e3, y_mm / 1e3, z_m]))
        return pin.SE3(plane.world_T_paper.rotation @ self.paper_R_pen, p)


def check_plane(
    robot: RobotModel, plane: PenPlane, limits: PlaneLimits | None = None
) -> PlaneCheck:
    """IK to the centre and a 3x3 grid (corners, edge midpoints) at each check height.

    Raise PlaneUnreachable if any point fails IK, is within `min_joint_margin` of a joint limit,
    is badly conditioned (cond(J_pos) > max, or manipulability < min), or needs more than
    `max_gravity_share` of a joint's effort limit just to hold the arm up.
    """
    lim = limits or PlaneLimits()
    data = robot.data()
    w, h = plane.width_mm, plane.height_mm
    centre = plane.paper_to_world(np.array([w / 2e3, h / 2e3, 0.0]))
    down = plane.world_T_paper.rotation @ np.diag([1.0, -1.0, -1.0])  # pen z into the sheet
    first = solve_ik(robot, pin.SE3(down, centre), Q_SEED, free_yaw=True, data=data)
    if not first.success:
        raise PlaneUnreachable(
            f"the pen cannot reach the sheet's centre {np.round(centre, 3).tolist()} m "
            f"held perpendicular (IK error {first.error:.3g}); move the sheet closer to "
            f"the right arm, e.g. centre near {DEFAULT_CENTRE} m"
        )
    paper_R_pen = plane.world_T_paper.rotation.T @ robot.world_T_pen(first.q, data).rotation
    check = PlaneCheck(paper_R_pen=paper_R_pen, q_centre=first.q.copy())
    for z in lim.check_heights_m:
        for fy in (0.5, 0.0, 1.0):
            for fx in (0.5, 0.0, 1.0):
                target = check.world_T_pen(plane, fx * w, fy * h, z)
                res = solve_ik(robot, target, first.q, data=data)
                info = _point_quality(robot, res.q, data)
                info.update(x_mm=fx * w, y_mm=fy * h, z_m=z, ik_error=res.error)
                check.points.append(info)
                _refuse_if_bad(res.success, info, lim)
    return check


def _point_quality(robot: RobotModel, q: np.ndarray, data: pin.Data) -> dict:
    """cond(J_pos), sqrt(det(J Jᵀ)), the joint-limit margin and the gravity share at q."""
    J = robot.pen_jacobian(q, data)
    s_pos = np.linalg.svd(J[:3], compute_uv=False)
    g = pin.computeGeneralizedGravity(robot.model, data, q)
    return {
        "position_cond": float(s_pos[0] / s_pos[-1]),
        "manipulability": float(np.sqrt(max(np.linalg.det(J @ J.T), 0.0))),
        "joint_margin": robot.limits.position_margin(q),
        "gravity_share": float(np.max(np.abs(g) / robot.limits.tau_max)),
    }


def _refuse_if_bad(success: bool, info: dict, lim: PlaneLimits) -> None:
    where = f"paper ({info['x_mm']:.0f}, {info['y_mm']:.0f}) mm at height {info['z_m']:.3f} m"
    if not success:
        raise PlaneUnreachable(f"the pen cannot reach {where} (IK error {info['ik_error']:.3g})")
    if info["joint_margin"] < lim.min_joint_margin:
        raise PlaneUnreachable(
            f"{where} needs a joint within {info['joint_margin']:.3f} rad of its limit "
            f"(need {lim.min_joint_margin})"
        )
    if info["position_cond"] > lim.max_position_cond:
        raise PlaneUnreachable(
            f"{where} is badly conditioned: cond(J_pos) = {info['position_cond']:.1f} "
            f"> {lim.max_position_cond}"
        )
    if info["gravity_share"] > lim.max_gravity_share:
        raise PlaneUnreachable(
            f"{where}: gravity alone needs {100 * info['gravity_share']:.0f} % of a joint's "
            f"effort limit (allowed {100 * lim.max_gravity_share:.0f} %); bring the sheet "
            f"closer or higher"
        )
    if info["manipulability"] < lim.min_manipulability:
        raise PlaneUnreachable(
            f"{where} is near a singularity: manipulability {info['manipulability']:.4f} "
            f"< {lim.min_manipulability}"
        )

"""Inverse kinematics of the pen frame: damped least squares with joint-limit clipping.

Error e = [p* − p; R·log3(Rᵀ R*)] in world axes (LOCAL_WORLD_ALIGNED Jacobian); step
dq = Jᵀ(JJᵀ + λ²I)⁻¹ e, clipped to `max_step`, q kept inside the limits. With `free_yaw` the
rotation about the pen axis is left free: only the pen axis z is aligned, e_rot = z × z*
projected on the pen's x and y axes (5-D task).

`solve_ik_path` follows a path of positions at one pen orientation (the pre-move check of a
plan): each point is `solve_ik` from the last solution plus its first-order prediction
J⁺ [Δp; 0], in one loop with the same arithmetic and less Python around it (~4x faster;
tests/controller/test_ctrl_ik_path.py holds it to solve_ik's answers).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import pinocchio as pin

from quill_services.controller.robot_model import RobotModel


@dataclass(frozen=True)
class IKResult:
    """Solution `q`, whether it converged, the final error norm and iterations used; on
    success the pen's LOCAL_WORLD_ALIGNED Jacobian (6, 7) at `q` (computed anyway)."""

    q: np.ndarray
    success: bool
    error: float
    iterations: int
    jacobian: np.ndarray | None = None


def solve_ik(
    robot: RobotModel,
    world_T_target: pin.SE3,
    q0: np.ndarray,
    *,
    free_yaw: bool = False,
    tol: float = 1e-6,
    max_iter: int = 300,
    damping: float = 1e-3,
    max_step: float = 0.2,
    q_margin: float = 0.02,
    data: pin.Data | None = None,
) -> IKResult:
    """Solve world_T_pen(q) = world_T_target from q0 (position m, rotation rad)."""
    model, fid = robot.model, robot.pen_frame_id
    d = data if data is not None else robot.data()
    lo = robot.limits.q_min + q_margin
    hi = robot.limits.q_max - q_margin
    q = np.clip(np.asarray(q0, dtype=float).copy(), lo, hi)
    err = np.inf
    for it in range(1, max_iter + 1):
        pin.computeJointJacobians(model, d, q)
        pin.updateFramePlacement(model, d, fid)
        J = pin.getFrameJacobian(model, d, fid, pin.LOCAL_WORLD_ALIGNED)
        J6 = J
        e, J = _error(d.oMf[fid], world_T_target, J, free_yaw)
        err = float(np.linalg.norm(e))
        if err < tol:
            return IKResult(q, True, err, it, J6)
        dq = J.T @ np.linalg.solve(J @ J.T + damping**2 * np.eye(J.shape[0]), e)
        n = float(np.linalg.norm(dq))
        if n > max_step:
            dq *= max_step / n
        q = np.clip(q + dq, lo, hi)
    return IKResult(q, False, err, max_iter)


def _error(
    world_T_pen: pin.SE3, world_T_target: pin.SE3, J: np.ndarray, free_yaw: bool
) -> tuple[np.ndarray, np.ndarray]:
    """Task error and the matching Jacobian rows (6-D, or 5-D with the pen yaw free)."""
    R = world_T_pen.rotation
    e_pos = world_T_target.translation - world_T_pen.translation
    if not free_yaw:
        e_rot = R @ pin.log3(R.T @ world_T_target.rotation)
        return np.concatenate([e_pos, e_rot]), J
    axis = np.cross(R[:, 2], world_T_target.rotation[:, 2])
    xy = R[:, :2].T  # 2x3: the pen's x and y axes
    return np.concatenate([e_pos, xy @ axis]), np.vstack([J[:3], xy @ J[3:]])


try:  # the bare LAPACK gufunc: np.linalg.solve minus its argument checks (~5 µs a call)
    from numpy.linalg import _umath_linalg

    def _solve(a: np.ndarray, b: np.ndarray) -> np.ndarray:
        """a⁻¹ b for a square float64 matrix and a vector (NaN, not an exception, if singular)."""
        return _umath_linalg.solve1(a, b, signature="dd->d")

except ImportError:  # pragma: no cover - a NumPy without the private module
    _solve = np.linalg.solve


@dataclass(frozen=True)
class IKPath:
    """Joints `q` (k, 7) and position Jacobians `jacobian` (k, 3, 7) of the first k points
    solved; `failed`: the index of the point that did not converge (None: every point)."""

    q: np.ndarray
    jacobian: np.ndarray
    failed: int | None


def solve_ik_path(
    robot: RobotModel,
    rotation: np.ndarray,
    points: np.ndarray,
    q0: np.ndarray,
    *,
    tol: float = 1e-6,
    max_iter: int = 50,
    damping: float = 1e-3,
    max_step: float = 0.2,
    q_margin: float = 0.02,
    data: pin.Data | None = None,
) -> IKPath:
    """`solve_ik` at each of `points` (n, 3) (world m, the pen's orientation `rotation`) in
    turn, each from the last solution plus J⁺ [Δp; 0] (the first from q0); stops at the first
    point that does not converge (module docstring)."""
    model, fid = robot.model, robot.pen_frame_id
    d = data if data is not None else robot.data()
    lo = robot.limits.q_min + q_margin
    hi = robot.limits.q_max - q_margin
    Rt = np.asarray(rotation, dtype=float)
    lam = damping**2 * np.eye(6)
    e = np.zeros(6)
    step = np.zeros(6)
    n = len(points)
    qs, Js = np.zeros((n, robot.nq)), np.zeros((n, 3, robot.nq))
    q = np.clip(np.asarray(q0, dtype=float), lo, hi)
    for k in range(n):
        target = points[k]
        for _ in range(max_iter):
            pin.computeJointJacobians(model, d, q)
            pose = pin.updateFramePlacement(model, d, fid)
            J = pin.getFrameJacobian(model, d, fid, pin.LOCAL_WORLD_ALIGNED)
            R = pose.rotation
            e[:3] = target - pose.translation
            e[3:] = R @ pin.log3(R.T @ Rt)
            if math.sqrt(e.dot(e)) < tol:
                break
            dq = J.T @ _solve(J @ J.T + lam, e)
            norm = math.sqrt(dq.dot(dq))
            if norm > max_step:
                dq *= max_step / norm
            q = np.clip(q + dq, lo, hi)
        else:
            return IKPath(qs[:k], Js[:k], k)
        qs[k], Js[k] = q, J[:3]
        if k + 1 < n:  # the pen's orientation stays: [Δp; 0]
            step[:3] = points[k + 1] - target
            q = np.clip(q + J.T @ _solve(J @ J.T, step), lo, hi)
    return IKPath(qs, Js, None)

"""The Baxter right-arm model: URDF found, limits, forward kinematics, Jacobian, dynamics."""

from __future__ import annotations

import xml.etree.ElementTree as ET

import numpy as np
import pinocchio as pin
import pytest
from quill_services.controller.robot_model import (
    GRIPPER_FRAME,
    RIGHT_ARM_JOINTS,
    baxter_urdf_path,
    load_baxter_right_arm,
)


@pytest.fixture(scope="module")
def robot():
    return load_baxter_right_arm()


def _rpy(r: float, p: float, y: float) -> np.ndarray:
    """URDF convention: R = Rz(y) Ry(p) Rx(r)."""
    cr, sr, cp, sp, cy, sy = np.cos(r), np.sin(r), np.cos(p), np.sin(p), np.cos(y), np.sin(y)
    rx = np.array([[1, 0, 0], [0, cr, -sr], [0, sr, cr]])
    ry = np.array([[cp, 0, sp], [0, 1, 0], [-sp, 0, cp]])
    rz = np.array([[cy, -sy, 0], [sy, cy, 0], [0, 0, 1]])
    return rz @ ry @ rx


def _axis_angle(axis: np.ndarray, angle: float) -> np.ndarray:
    k = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    return np.eye(3) + np.sin(angle) * k + (1 - np.cos(angle)) * k @ k


def urdf_chain_pose(link: str, q: dict[str, float]) -> np.ndarray:
    """4x4 base_T_link from the URDF joint origins alone (independent of Pinocchio)."""
    root = ET.parse(baxter_urdf_path()).getroot()
    by_child = {j.find("child").get("link"): j for j in root.findall("joint")}
    chain = []
    while link in by_child:
        j = by_child[link]
        chain.append(j)
        link = j.find("parent").get("link")
    T = np.eye(4)
    for j in reversed(chain):
        o = j.find("origin")
        xyz = [float(v) for v in o.get("xyz", "0 0 0").split()]
        rpy = [float(v) for v in o.get("rpy", "0 0 0").split()]
        step = np.eye(4)
        step[:3, :3], step[:3, 3] = _rpy(*rpy), xyz
        if j.get("type") == "revolute":
            ax = j.find("axis")
            axis = np.array(
                [float(v) for v in (ax.get("xyz") if ax is not None else "1 0 0").split()]
            )
            rot = np.eye(4)
            rot[:3, :3] = _axis_angle(axis / np.linalg.norm(axis), q.get(j.get("name"), 0.0))
            step = step @ rot
        T = T @ step
    return T


def test_model_is_the_right_arm_with_urdf_limits(robot):
    assert baxter_urdf_path().name == "baxter.urdf"
    assert robot.joint_names == RIGHT_ARM_JOINTS and robot.nq == 7
    np.testing.assert_allclose(robot.limits.tau_max, [50, 50, 50, 50, 15, 15, 15])
    np.testing.assert_allclose(robot.limits.v_max, [1.5, 1.5, 1.5, 1.5, 4, 4, 4])
    np.testing.assert_allclose(robot.limits.q_min[1], -2.147)
    np.testing.assert_allclose(robot.limits.q_max[3], 2.618)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_forward_kinematics_matches_the_urdf_chain(robot, seed):
    rng = np.random.default_rng(seed)
    lim = robot.limits
    q = lim.q_min + (lim.q_max - lim.q_min) * rng.uniform(0.1, 0.9, 7)
    data = robot.data()
    pin.framesForwardKinematics(robot.model, data, q)
    qd = dict(zip(RIGHT_ARM_JOINTS, q, strict=True))
    for link in ("right_hand_link", GRIPPER_FRAME):
        ours = data.oMf[robot.model.getFrameId(link)].homogeneous
        np.testing.assert_allclose(ours, urdf_chain_pose(link, qd), atol=1e-9)
    # the pen tip is pen_length along the gripper's approach (z) axis
    grip = data.oMf[robot.model.getFrameId(GRIPPER_FRAME)]
    tip = data.oMf[robot.pen_frame_id]
    np.testing.assert_allclose(
        tip.translation, grip.translation + robot.pen_length_m * grip.rotation[:, 2], atol=1e-12
    )


def test_known_pose_at_zero_configuration(robot):
    # Baxter's right gripper at q = 0: arm stretched out along the mount's −45° yaw.
    T = urdf_chain_pose(GRIPPER_FRAME, {})
    np.testing.assert_allclose(T[:3, 3], [0.90897, -1.10398, 0.32098], atol=1e-4)
    np.testing.assert_allclose(
        robot.world_T_pen(np.zeros(7)).translation, T[:3, 3] + 0.12 * T[:3, 2], atol=1e-9
    )


def test_frame_jacobian_matches_finite_differences(robot):
    q = np.array([0.4, -0.7, 0.1, 1.5, -0.2, 0.8, 0.3])
    J = robot.pen_jacobian(q)
    h = 1e-6
    Jfd = np.zeros((6, 7))
    for i in range(7):
        dq = np.zeros(7)
        dq[i] = h
        a, b = robot.world_T_pen(q + dq), robot.world_T_pen(q - dq)
        Jfd[:3, i] = (a.translation - b.translation) / (2 * h)
        Jfd[3:, i] = pin.log3(a.rotation @ b.rotation.T) / (2 * h)
    np.testing.assert_allclose(J, Jfd, atol=1e-6)


def test_inertias_are_sane_for_aba(robot):
    model, data = robot.model, robot.data()
    assert all(model.inertias[i].mass > 0.1 for i in range(1, 8))
    assert np.all(model.armature > 0)
    q = np.array([0.48, -0.75, 0.0, 1.62, 0.0, 0.7, 0.16])
    M = pin.crba(model, data, q)
    M = np.triu(M) + np.triu(M, 1).T
    assert np.linalg.eigvalsh(M).min() > 1e-2  # armature lifts the smallest mode
    v, tau = np.full(7, 0.3), np.linspace(-2, 2, 7)
    a = pin.aba(model, data, q, v, tau)
    b = pin.nonLinearEffects(model, data, q, v)
    np.testing.assert_allclose(a, np.linalg.solve(M, tau - b), atol=1e-9)

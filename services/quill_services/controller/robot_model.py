"""Baxter's right arm as a Pinocchio model: URDF from example-robot-data, 7 joints, a pen frame.

The URDF is found through the installed `example-robot-data` distribution's file list (no
hard-coded venv path, no download). All joints but the seven right-arm ones are locked at the
neutral configuration with `buildReducedModel`, so the locked links (left arm, head, gripper
fingers) become fixed bodies whose inertia is merged into their parents.

Inertias: the arm links carry real CAD inertias (0.35-5.7 kg); only the massless helper links
(1e-4 kg) are tiny, and the locked finger bodies add 0.01 kg·m² each to the last link, so the
smallest eigenvalue of M(q) is ~3.5e-3 kg·m². That is stable for ABA at 1 kHz with the gains
used here, but a real Baxter joint also has reflected rotor inertia behind its gearbox, so we add
a modest armature (0.05 kg·m² shoulder/elbow, 0.01 kg·m² wrist) to the diagonal of M; this
lifts the fastest closed-loop modes well inside the semi-implicit Euler stability limit.
"""

from __future__ import annotations

import importlib.metadata
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pinocchio as pin
from quill.errors import QuillError

from quill_services.controller.limits import JointLimits

URDF_SUFFIX = "robots/baxter_description/urdf/baxter.urdf"
RIGHT_ARM_JOINTS = (
    "right_s0",
    "right_s1",
    "right_e0",
    "right_e1",
    "right_w0",
    "right_w1",
    "right_w2",
)
GRIPPER_FRAME = "right_gripper"  # the electric gripper's tool point (fingertips), z = approach
PEN_FRAME = "pen_tip"
DEFAULT_PEN_LENGTH_M = 0.12
DEFAULT_ARMATURE = (0.05, 0.05, 0.05, 0.05, 0.01, 0.01, 0.01)  # kg·m², reflected rotor inertia


class RobotModelError(QuillError, RuntimeError):
    """The robot description cannot be found or does not have the expected structure."""

    code = "robot_model"


def baxter_urdf_path() -> Path:
    """Path of baxter.urdf inside the installed example-robot-data distribution."""
    try:
        dist = importlib.metadata.distribution("example-robot-data")
    except importlib.metadata.PackageNotFoundError as exc:
        raise RobotModelError("the example-robot-data package is not installed") from exc
    for entry in dist.files or ():
        if str(entry).replace("\\", "/").endswith(URDF_SUFFIX):
            path = Path(str(dist.locate_file(entry)))
            if path.is_file():
                return path
    raise RobotModelError(
        f"example-robot-data {dist.version} has no {URDF_SUFFIX} in its file list"
    )


@dataclass(frozen=True)
class RobotModel:
    """The reduced arm model plus the pen frame id and the URDF limits."""

    model: pin.Model
    pen_frame_id: int
    pen_length_m: float
    limits: JointLimits
    joint_names: tuple[str, ...]
    viscous_damping: np.ndarray  # N·m·s/rad per joint, from the URDF <dynamics damping>

    @property
    def nq(self) -> int:
        return self.model.nq

    def data(self) -> pin.Data:
        """A fresh Pinocchio Data for this model (one per user: plant, controller, IK)."""
        return self.model.createData()

    def world_T_pen(self, q: np.ndarray, data: pin.Data | None = None) -> pin.SE3:
        """Forward kinematics of the pen tip: world_T_pen(q)."""
        d = data if data is not None else self.data()
        pin.framesForwardKinematics(self.model, d, q)
        return pin.SE3(d.oMf[self.pen_frame_id])

    def pen_jacobian(self, q: np.ndarray, data: pin.Data | None = None) -> np.ndarray:
        """6x7 Jacobian of the pen tip, LOCAL_WORLD_ALIGNED ([v; ω] in world axes)."""
        d = data if data is not None else self.data()
        return pin.computeFrameJacobian(
            self.model, d, q, self.pen_frame_id, pin.LOCAL_WORLD_ALIGNED
        ).copy()


def load_baxter_right_arm(
    pen_length_m: float = DEFAULT_PEN_LENGTH_M,
    armature: tuple[float, ...] | None = DEFAULT_ARMATURE,
) -> RobotModel:
    """Build the 7-DOF right-arm model with a pen tip `pen_length_m` beyond the gripper."""
    if not 0.0 <= pen_length_m <= 0.3:
        raise RobotModelError(f"pen length {pen_length_m} m is outside [0, 0.3] m")
    full = pin.buildModelFromUrdf(str(baxter_urdf_path()))
    missing = [n for n in RIGHT_ARM_JOINTS if not full.existJointName(n)]
    if missing:
        raise RobotModelError(f"URDF lacks joints {missing}")
    lock = [full.getJointId(n) for n in full.names[1:] if n not in RIGHT_ARM_JOINTS]
    model = pin.buildReducedModel(full, lock, pin.neutral(full))
    if tuple(model.names[1:]) != RIGHT_ARM_JOINTS:
        raise RobotModelError(f"unexpected joint order {list(model.names[1:])}")
    if armature is not None:
        model.armature = np.asarray(armature, dtype=float)
    pen_frame_id = _add_pen_frame(model, pen_length_m)
    limits = JointLimits(
        q_min=model.lowerPositionLimit.copy(),
        q_max=model.upperPositionLimit.copy(),
        v_max=model.velocityLimit.copy(),
        tau_max=model.effortLimit.copy(),
    )
    return RobotModel(
        model=model,
        pen_frame_id=pen_frame_id,
        pen_length_m=pen_length_m,
        limits=limits,
        joint_names=RIGHT_ARM_JOINTS,
        viscous_damping=model.damping.copy(),
    )


def _add_pen_frame(model: pin.Model, pen_length_m: float) -> int:
    """Add `pen_tip` = gripper_T_pen = translation(0, 0, pen_length) on the gripper frame."""
    if not model.existFrame(GRIPPER_FRAME):
        raise RobotModelError(f"URDF lacks frame {GRIPPER_FRAME!r}")
    gripper = model.frames[model.getFrameId(GRIPPER_FRAME)]
    gripper_T_pen = pin.SE3(np.eye(3), np.array([0.0, 0.0, pen_length_m]))
    frame = pin.Frame(
        PEN_FRAME,
        gripper.parentJoint,
        model.getFrameId(GRIPPER_FRAME),
        gripper.placement * gripper_T_pen,
        pin.FrameType.OP_FRAME,
    )
    return model.addFrame(frame)


def rebased(model: pin.Model, new_T_world: pin.SE3) -> pin.Model:
    """A copy of `model` whose world frame is `new` (e.g. the paper): same dynamics, new axes.

    The placements of the joints and frames hung on the universe are premultiplied by
    new_T_world and gravity is rotated into the new axes, so M(q), C(q, q̇) and g(q) are
    unchanged while every pose, Jacobian and acceleration comes out in the new frame.
    """
    out = pin.Model(model)
    for j in range(1, out.njoints):
        if out.parents[j] == 0:
            out.jointPlacements[j] = new_T_world * out.jointPlacements[j]
    for f in range(out.nframes):
        frame = out.frames[f]
        if frame.parentJoint == 0 and f > 0:
            frame.placement = new_T_world * frame.placement
            out.frames[f] = frame
    R = new_T_world.rotation
    out.gravity = pin.Motion(R @ model.gravity.linear, R @ model.gravity.angular)
    return out

"""The arm's link frames as parent-child poses (Pinocchio forward kinematics), for `LinkFrames`.

Every link of the URDF (Pinocchio BODY frames, plus the `pen_tip` frame) is posed relative to
its parent link in the URDF's tree (read from the URDF's joints: the reduced model's locked
joints no longer say), so a viewer that loads the URDF (Foxglove) finds each link where the
robot has it. `world` is Pinocchio's universe; `paper` hangs on it (world_T_paper).
The links behind the locked joints never move: `complete(q)` gives them all (first message
of a write), `moving(q)` only the ones behind a right-arm joint.
"""

from __future__ import annotations

import hashlib
from pathlib import Path
from xml.etree import ElementTree

import numpy as np
import pinocchio as pin
from quill.messages.controller import FramePose, RobotDescription

from quill_services.controller.pen_plane import PenPlane
from quill_services.controller.robot_model import (
    GRIPPER_FRAME,
    PEN_FRAME,
    RobotModel,
    baxter_urdf_path,
)

WORLD = "world"
PAPER = "paper"


def _pose(parent: str, child: str, placement: pin.SE3) -> FramePose:
    quat = pin.Quaternion(placement.rotation).coeffs()  # x, y, z, w
    xyz = placement.translation
    return FramePose(
        parent=parent,
        child=child,
        xyz=(float(xyz[0]), float(xyz[1]), float(xyz[2])),
        quat=(float(quat[0]), float(quat[1]), float(quat[2]), float(quat[3])),
    )


def robot_description(path: Path | None = None) -> RobotDescription:
    """The URDF (default: Baxter's) as the controller publishes it."""
    path = path or baxter_urdf_path()
    text = path.read_text(encoding="utf-8")
    digest = hashlib.sha256(text.encode()).hexdigest()
    return RobotDescription(name=path.stem, sha256=digest, urdf=text)


def urdf_parents(path: Path | None = None) -> dict[str, str]:
    """child link -> parent link, from the URDF's joints (default: Baxter's)."""
    root = ElementTree.parse(path or baxter_urdf_path()).getroot()
    out = {}
    for joint in root.iter("joint"):
        parent, child = joint.find("parent"), joint.find("child")
        if parent is not None and child is not None:
            out[child.get("link", "")] = parent.get("link", "")
    return out


class LinkFrameTree:
    """Which frames to publish and their parent links; poses from q (own Pinocchio Data)."""

    def __init__(self, robot: RobotModel, plane: PenPlane, urdf_path: Path | None = None) -> None:
        self.model = robot.model
        self.data = robot.model.createData()
        self.plane = plane
        frames = self.model.frames
        body = {f.name: i for i, f in enumerate(frames) if f.type == pin.FrameType.BODY}
        parents = {**urdf_parents(urdf_path), PEN_FRAME: GRIPPER_FRAME}
        keep = [*body.values(), robot.pen_frame_id]
        self.links: list[tuple[int, int]] = []  # (frame, parent link frame; 0 = world)
        for i in keep:
            self.links.append((i, body.get(parents.get(frames[i].name, ""), 0)))
        self.moves = np.array([frames[i].parentJoint > 0 for i, _ in self.links])

    def _name(self, frame: int) -> str:
        return WORLD if frame == 0 else self.model.frames[frame].name

    def _poses(self, q: np.ndarray, only_moving: bool) -> list[FramePose]:
        pin.framesForwardKinematics(self.model, self.data, q)
        o = self.data.oMf
        out = []
        for (i, parent), moves in zip(self.links, self.moves, strict=True):
            if only_moving and not moves:
                continue
            parent_T = o[i] if parent == 0 else o[parent].actInv(o[i])
            out.append(_pose(self._name(parent), self._name(i), parent_T))
        return out

    def complete(self, q: np.ndarray) -> list[FramePose]:
        """Every link, and world -> paper."""
        return [_pose(WORLD, PAPER, self.plane.world_T_paper), *self._poses(q, False)]

    def moving(self, q: np.ndarray) -> list[FramePose]:
        """The links behind a right-arm joint."""
        return self._poses(q, True)
